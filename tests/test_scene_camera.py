"""The simulated tank and camera: frame conventions, determinism, water effects, message packing, the CLI."""

from __future__ import annotations

import argparse
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst

from agents.camera import INTRINSICS, Frame, camera_cloud_message, intrinsics_for, render, render_scenario
from agents.scene import SCENARIOS, Label, Water, build_tank, camera_pose


@cache
def frame(name: str, seed: int = 0) -> Frame:
    return render_scenario(name, "640x480", seed=seed)


def to_world(f: Frame) -> np.ndarray:
    """(N, 3) world points of the valid pixels."""
    xyz = f.xyz[f.valid]
    T = f.T_world_camera
    return xyz @ T[:3, :3].T + T[:3, 3]


def test_presets_exist_with_documented_pipe():
    assert {"clean", "turbid", "marine_snow", "occluded", "clutter", "far", "no_pipe"} <= set(SCENARIOS)
    pipe = SCENARIOS["clean"].pipe
    assert pipe is not None
    assert pipe.length == 2.5 and pipe.outer_diameter == 0.075 and pipe.axis == (0.0, 1.0, 0.0)
    cam_z = SCENARIOS["clean"].camera_position[2]
    assert pipe.center[2] - cam_z == pytest.approx(1.0)  # 1 m below the camera height (NED, z down)
    assert SCENARIOS["no_pipe"].pipe is None


def test_camera_pose_optical_axes_in_ned():
    T = camera_pose((1.0, 2.0, 3.0), yaw=0.0, pitch=np.deg2rad(30))
    R = T[:3, :3]
    np.testing.assert_allclose(R[:, 2], [np.cos(np.deg2rad(30)), 0.0, np.sin(np.deg2rad(30))], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0.0, 1.0, 0.0], atol=1e-12)  # image right = east
    assert R[2, 1] > 0  # image down has a downward (+z) component
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 3.0])


@settings(max_examples=30, deadline=None)
@given(hst.floats(-np.pi, np.pi), hst.floats(-1.4, 1.4))
def test_camera_pose_is_a_rotation_with_forward_heading(yaw: float, pitch: float):
    R = camera_pose((0.0, 0.0, 0.0), yaw, pitch)[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    f = R[:, 2]
    assert f[2] == pytest.approx(np.sin(pitch))  # positive pitch looks down (+z in NED)
    assert np.arctan2(f[1], f[0]) == pytest.approx(yaw, abs=1e-9) or abs(np.cos(pitch)) < 1e-9


def test_frame_layout_and_nan_where_no_point():
    f = frame("clean")
    assert f.xyz.shape == (480, 640, 3) and f.xyz.dtype == np.float32
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.label.shape == (480, 640)
    assert np.array_equal(~f.valid, f.label == Label.NONE)
    assert np.all(np.isnan(f.xyz[~f.valid]))
    assert np.all(f.xyz[f.valid][:, 2] > 0)  # camera frame: z forward
    labels = set(np.unique(f.label).tolist())
    assert {Label.PIPE, Label.WALL, Label.FLOOR, Label.SURFACE, Label.BAR} <= labels


@pytest.mark.slow
def test_render_is_deterministic_per_seed():
    a, b, c = frame("marine_snow", 0), render_scenario("marine_snow", seed=0), frame("marine_snow", 1)
    assert np.array_equal(a.label, b.label) and np.array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    assert not np.array_equal(a.rgb, c.rgb)


def test_pipe_points_lie_on_the_pipe_surface_in_world():
    sc = SCENARIOS["clean"]
    quiet = replace(sc.water, depth_noise_k=0.0)
    f = render(build_tank(sc), sc.T_world_camera(), INTRINSICS["640x480"], quiet, seed=0)
    p = to_world(f)[f.label[f.valid] == Label.PIPE]
    assert p.shape[0] > 1000
    c = np.asarray(sc.pipe.center)
    q = p - c
    radial = np.linalg.norm(q[:, [0, 2]], axis=1)  # axis along world y
    np.testing.assert_allclose(radial, sc.pipe.outer_diameter / 2, atol=2e-3)
    assert np.all(np.abs(q[:, 1]) <= sc.pipe.length / 2 + 1e-3)
    normal = q * [1.0, 0.0, 1.0]  # outward normal of the side wall at each point
    to_camera = np.asarray(sc.camera_position) - p
    assert np.all((normal * to_camera).sum(1) > 0)  # only the side facing the camera is seen


@pytest.mark.slow
def test_depth_noise_grows_with_range():
    sc = SCENARIOS["clean"]
    tank, intr = build_tank(sc), INTRINSICS["640x480"]
    quiet = render(tank, sc.T_world_camera(), intr, replace(sc.water, depth_noise_k=0.0), seed=0)
    noisy = render(tank, sc.T_world_camera(), intr, sc.water, seed=0)
    both = quiet.valid & noisy.valid & (quiet.label == noisy.label)
    err = (noisy.xyz[..., 2] - quiet.xyz[..., 2])[both]
    z = quiet.xyz[..., 2][both]
    near, far = err[z < 2.5], err[z > 5.0]
    assert np.std(far) > 3 * np.std(near)
    k = sc.water.depth_noise_k
    assert np.std(near) == pytest.approx(k * np.mean(z[z < 2.5] ** 2), rel=0.3)


def test_colour_is_attenuated_red_first_with_range():
    near, far = frame("clean"), frame("far")
    ratio = [np.median(f.rgb[f.label == Label.PIPE][:, 0] / f.rgb[f.label == Label.PIPE][:, 1]) for f in (near, far)]
    assert ratio[1] < ratio[0] < 235 / 205  # red falls behind green, more at 4 m than at 2.2 m


@pytest.mark.slow
def test_turbid_water_hazes_and_limits_visibility():
    clean, turbid = frame("clean"), frame("turbid")

    def contrast(f: Frame) -> float:  # pipe against the wall behind it
        pipe, wall = f.rgb[f.label == Label.PIPE], f.rgb[f.label == Label.WALL]
        return float(np.linalg.norm(np.median(pipe, axis=0) - np.median(wall, axis=0)))

    assert contrast(turbid) < 0.8 * contrast(clean)
    w = Water(min_contrast=0.7)  # exp(-0.107 r) >= 0.7: visibility ~3.3 m, the walls are further
    sc = SCENARIOS["clean"]
    f = render(build_tank(sc), sc.T_world_camera(), INTRINSICS["640x480"], w, seed=0)
    assert (f.label == Label.WALL).sum() < 0.2 * (clean.label == Label.WALL).sum()


def test_marine_snow_is_bright_and_in_front_of_the_scene():
    snowy, clean = frame("marine_snow"), frame("clean")
    snow = snowy.label == Label.SNOW
    assert 1000 < snow.sum() < 0.2 * snow.size
    behind = snow & clean.valid
    assert np.median(snowy.xyz[..., 2][behind]) < np.median(clean.xyz[..., 2][behind])
    assert np.median(snowy.rgb[snow].astype(int).sum(-1)) > np.median(clean.rgb[clean.valid].astype(int).sum(-1))


@pytest.mark.slow
def test_flying_pixels_sit_between_the_surfaces_of_a_depth_edge():
    sc = SCENARIOS["clean"]
    tank, intr = build_tank(sc), INTRINSICS["640x480"]
    quiet = replace(sc.water, depth_noise_k=0.0)
    off = render(tank, sc.T_world_camera(), intr, replace(quiet, flying_pixels=0.0), seed=0)
    on = render(tank, sc.T_world_camera(), intr, quiet, seed=0)
    assert not (off.label == Label.EDGE).any()
    edge = on.label == Label.EDGE
    assert 100 < edge.sum() < 0.02 * edge.size
    # each flying pixel is nearer than the surface it replaced (it moved towards the foreground)
    assert np.all(on.xyz[..., 2][edge] <= off.xyz[..., 2][edge] + 1e-4)
    assert np.array_equal(on.label[~edge], off.label[~edge])


def test_grazing_surfaces_drop_out():
    f = frame("clean")
    # the water surface is seen at grazing angles from 1 m depth: many of its pixels drop out
    top = f.label[:40]
    assert (top == Label.NONE).mean() > 0.2


@pytest.mark.slow
def test_scenarios_differ_as_documented():
    pipe_px = {n: int((frame(n).label == Label.PIPE).sum()) for n in ("clean", "occluded", "far", "no_pipe")}
    assert pipe_px["no_pipe"] == 0
    assert pipe_px["occluded"] < 0.95 * pipe_px["clean"]
    assert pipe_px["far"] < 0.5 * pipe_px["clean"]
    assert {Label.OTHER_PIPE, Label.BOX, Label.FLOAT} <= set(np.unique(frame("clutter").label).tolist())


def test_intrinsics_presets():
    hd = intrinsics_for("1280x720")
    assert (hd.width, hd.height) == (1280, 720)
    with pytest.raises(ValueError, match="1280x720"):
        intrinsics_for("800x600")


def test_camera_cloud_message_round_trip_keeps_nan_and_order():
    f = frame("clean")
    msg = camera_cloud_message(f, "alpha", f.T_world_camera, f.intrinsics, stamp=123, seq=4)
    assert msg.points.count == 640 * 480 and msg.frame_id == "alpha/camera" and msg.seq == 4
    np.testing.assert_array_equal(msg.points.xyz().reshape(480, 640, 3).astype(np.float32), f.xyz)
    np.testing.assert_array_equal(msg.points.rgb().reshape(480, 640, 3), f.rgb)
    np.testing.assert_allclose(msg.T_world_camera.to_matrix(), f.T_world_camera, atol=1e-9)


def test_simulate_cli_writes_organised_pcd_and_labels(tmp_path):
    import open3d as o3d

    from agents import simulate_cli

    parser = argparse.ArgumentParser()
    simulate_cli.add_arguments(parser)
    out, lab = tmp_path / "f.pcd", tmp_path / "l.npy"
    args = parser.parse_args(["clean", "--out", str(out), "--labels", str(lab), "--frame", "world"])
    assert simulate_cli.run(args) == 0
    pcd = o3d.io.read_point_cloud(str(out), remove_nan_points=False)
    xyz, rgb = np.asarray(pcd.points), np.asarray(pcd.colors)
    labels = np.load(lab)
    assert xyz.shape == (640 * 480, 3) and labels.shape == (480, 640)
    f = frame("clean")
    np.testing.assert_array_equal(np.isnan(xyz[:, 0]), ~f.valid.reshape(-1))
    np.testing.assert_allclose(xyz[f.valid.reshape(-1)], to_world(f), atol=1e-4)
    np.testing.assert_allclose(rgb[f.valid.reshape(-1)] * 255, f.rgb[f.valid], atol=0.5)
    assert "WIDTH 640" in out.read_bytes()[:400].decode("ascii", errors="replace")
