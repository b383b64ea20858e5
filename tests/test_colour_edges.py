"""A stereo camera's pipe edges placed by its colours (services.perception.edges).

The defect: in turbid water the simulator's stereo frames at 1-2 m gave the 37.5 mm pipe a radius of 46-52 mm
(the matcher carried the pipe's depth up to 20 px over the textureless wall below it), and the jaw refused it: 35
of the 46 stereo frames without a plan at 1-2.5 m were turbid. End to end here (render -> SGBM -> perception ->
planner), and the refinement's logic on images made by hand."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.geometry import Pose, Quaternion, Vector3
from schemas.messages import CameraCloud, CameraIntrinsics
from services.perception.config import PerceptionConfig
from services.perception.edges import refine_edges, refine_view
from services.planner import PlannerConfig
from services.planner.planning import plan

_FX = 500.0
_H, _W = 120, 160
_PIPE_ROWS = (40, 60)  # the pipe's true rows [start, stop)
_YELLOW, _BLUE = (200, 190, 40), (30, 110, 170)


def _scene(shift: int = 4, fatten: int = 0, background: tuple[int, int, int] = _BLUE):
    """An organised cloud of a yellow band (the pipe, 1 m away) across a blue wall 3 m away, as a matcher would
    give it: the pipe's depth moved ``shift`` rows down (its top rows get the wall's depth, the rows below it the
    pipe's) and ``fatten`` more rows of wall below it at the pipe's depth. Returns xyz, rgb and the pixels the
    selection would give (every pixel at the pipe's depth)."""
    v, u = np.mgrid[0:_H, 0:_W]
    rgb = np.zeros((_H, _W, 3), np.uint8)
    rgb[:] = background
    top, stop = _PIPE_ROWS
    rgb[top:stop] = _YELLOW
    z = np.full((_H, _W), 3.0)
    z[top + shift : stop + shift + fatten] = 1.0
    xyz = np.dstack([(u - _W / 2) / _FX * z, (v - _H / 2) / _FX * z, z]).astype(np.float32)
    return xyz, rgb, z == 1.0


def _points(xyz: np.ndarray, selected: np.ndarray) -> np.ndarray:
    return xyz[selected].astype(np.float64)


def _view(xyz: np.ndarray, rgb: np.ndarray, selected: np.ndarray, model=None):
    rows, cols = np.nonzero(selected)
    return refine_view(xyz, rgb, rows, cols, 0.05, model)


def _rows(points: np.ndarray) -> np.ndarray:
    return np.unique(np.rint(points[:, 1] / points[:, 2] * _FX + _H / 2).astype(int))


def test_the_band_the_matcher_moved_is_given_back_to_the_pipe_and_the_wall_s_band_dropped():
    xyz, rgb, selected = _scene(shift=4, fatten=2)
    view = _view(xyz, rgb, selected)
    kept = _rows(_points(xyz, selected)[view.keep])
    assert kept.min() == 44 and kept.max() == 59, kept  # the six wall rows at the pipe's depth are gone
    added = _rows(view.added_camera)
    assert added.tolist() == [40, 41, 42, 43], added  # the pipe's own top rows, which had the wall's depth
    assert np.allclose(view.added_camera[:, 2], 1.0)  # placed at their neighbours' depth, not the wall's
    assert (view.added_rgb == _YELLOW).all()
    assert view.note.startswith(f"{6 * _W} of {22 * _W} pixels dropped") and f"added: {4 * _W} whose" in view.note


def test_a_pipe_model_places_the_given_band_where_its_rays_meet_the_cylinder():
    """With the cylinder that found the pipe, a moved pixel's depth is its ray's first meeting with it."""
    xyz, rgb, selected = _scene(shift=4)
    c = np.array([0.0, 0.0, 1.0 + 0.0375])  # a horizontal pipe, its near side 1 m away on the optical axis
    model = (c, np.array([1.0, 0.0, 0.0]), 0.0375)
    view = _view(xyz, rgb, selected, model)
    p = view.added_camera
    assert p.shape[0] == 4 * _W
    radial = np.hypot(p[:, 1] - c[1], p[:, 2] - c[2])
    hits = np.abs(p[:, 1]) < 0.0375
    assert np.allclose(radial[hits], 0.0375, atol=1e-6)


def test_colours_that_do_not_stand_out_leave_the_view_as_it_is():
    xyz, rgb, selected = _scene(shift=4, fatten=6, background=_YELLOW)
    view = _view(xyz, rgb, selected)
    assert view.keep.all() and view.added_camera.shape[0] == 0
    assert "do not stand out" in view.note


def test_a_bright_speck_beside_the_pipe_is_not_taken_for_it():
    """Marine snow is bright: on the line from the wall's colour to the pipe's it projects past the midpoint, but
    it lies far off that line."""
    xyz, rgb, selected = _scene(shift=0)
    rgb[36:40, 70:74] = (240, 240, 240)  # a speck just above the pipe, at the wall's depth
    view = _view(xyz, rgb, selected)
    assert view.added_camera.shape[0] == 0, view.note


def test_only_stereo_clouds_with_colours_are_refined():
    xyz, rgb, selected = _scene(shift=4, fatten=2)

    def cloud(baseline: float | None) -> CameraCloud:
        from schemas.arrays import PackedPoints

        return CameraCloud(
            stamp=1, seq=0, vehicle="alpha", frame_id="alpha/camera",
            intrinsics=CameraIntrinsics(width=_W, height=_H, fx=_FX, fy=_FX, cx=_W / 2, cy=_H / 2),
            T_world_camera=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion.identity()),
            points=PackedPoints.from_xyz_rgb(xyz.reshape(-1, 3), rgb.reshape(-1, 3)), stereo_baseline=baseline,
        )  # fmt: skip

    p = _points(xyz, selected)
    colours, source = rgb[selected], np.zeros(p.shape[0], np.uint8)
    out, _, _, notes = refine_edges(p, colours, source, [cloud(0.12)], 0.05)
    assert len(notes) == 1 and out.shape[0] == p.shape[0] - 6 * _W + 4 * _W
    same, _, _, none = refine_edges(p, colours, source, [cloud(None)], 0.05)
    assert none == [] and same.shape == p.shape


@pytest.mark.parametrize("seed", [5, 6])
def test_a_turbid_stereo_frame_at_one_metre_is_planned_within_three_millimetres_of_its_radius(seed: int):
    """Failed before (seeds 5 and 6: 50.3 and 51.2 mm, 'pipe diameter exceeds the jaw's maximum opening'); the
    same frames with the refinement off still fail, so the test can tell."""
    from agents import camera as cam
    from agents.scene import SCENARIOS, build_tank, camera_pose
    from services.perception.pipeline import perceive_clouds

    sc = SCENARIOS["turbid"]
    assert sc.pipe is not None
    forward = sc.T_world_camera()[:3, 2]
    T = camera_pose(tuple(np.asarray(sc.pipe.center) - 1.0 * forward), sc.camera_yaw, sc.camera_pitch)
    f = cam.render(build_tank(sc), T, cam.intrinsics_for("640x480"), sc.water, seed, camera="stereo")
    clouds = [cam.camera_cloud_message(f, "alpha", T, f.intrinsics, stamp=1, seq=0)]
    radius = sc.pipe.outer_diameter / 2
    results = {}
    for on in (True, False):
        pc = perceive_clouds(clouds, PerceptionConfig(stereo_edges=on))
        assert pc.found, pc.reason[:300]
        results[on] = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
        assert any(s.name == "stereo edges" for s in pc.stages) == on
    done = results[True]
    assert done.candidates, done.note
    assert abs(done.pipe.radius - radius) <= 0.003, f"{1000 * done.pipe.radius:.1f} mm"
    assert not results[False].candidates and results[False].pipe.radius - radius > 0.005


def test_a_turbid_stereo_file_is_refined_as_the_service_refines_its_camera(tmp_path, capsys):
    """The user's file flow (simulate, then plan --segment with the baseline) takes the same stage, and a
    perception config turns it off. On this frame (turbid at 1 m, seed 5, the simulate command's pose) the stage
    makes the radius worse, not better: 34.1 mm with it, 37.9 mm without (22 Dec 2026); both are planned."""
    import argparse
    import json

    from agents import simulate_cli
    from services.planner import cli as plan_cli

    sim, planner = argparse.ArgumentParser(), argparse.ArgumentParser()
    simulate_cli.add_arguments(sim)
    plan_cli.add_arguments(planner)
    out = tmp_path / "turbid.pcd"
    argv = ["turbid", "--out", str(out), "--camera", "stereo", "--range", "1", "--seed", "5"]
    assert simulate_cli.run(sim.parse_args(argv)) == 0
    capsys.readouterr()
    assert plan_cli.run(planner.parse_args([str(out), "--segment", "--stereo-baseline", "0.12", "--json"])) == 0
    doc = json.loads(capsys.readouterr().out)
    stages = {s["name"]: s for s in doc["segment"]["stages"]}
    assert "pipe-coloured pixels added" in stages["stereo edges"]["note"]
    assert doc["candidates"] and abs(doc["pipe"]["radius"] - 0.0375) <= 0.004, doc["pipe"]["radius"]

    off = tmp_path / "off.toml"
    off.write_text("stereo_edges = false\n")
    argv = [str(out), "--segment", "--stereo-baseline", "0.12", "--perception-config", str(off), "--json"]
    assert plan_cli.run(planner.parse_args(argv)) == 0
    doc = json.loads(capsys.readouterr().out)
    assert "stereo edges" not in {s["name"] for s in doc["segment"]["stages"]}
