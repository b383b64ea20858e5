"""The simulator's stereo camera (agents/stereo.py) against its fast noise model, on the same scenarios.

The stereo cloud must carry stereo's own artefacts: more holes than the fast model (the band no right pixel
matches, the textureless water surface, haze), depth error growing with range, disparities on SGBM's 1/16 px
grid with its sub-pixel bias, foreground fattened over the background at the pipe's silhouette; and it must
stay the product's Frame (left camera frame, NaN holes, raycast labels), deterministic per seed.
"""

from __future__ import annotations

import argparse
import json
from functools import cache

import numpy as np
import pytest

from agents.camera import Frame, intrinsics_for, render, render_scenario
from agents.camera_stats import CloudStats, Truth, cloud_stats, disparity_quantisation, pipe_depth_error, truth
from agents.scene import SCENARIOS, Label, Scenario, build_tank, pipe_range, scenario_at_range
from agents.stereo import StereoFrame, StereoRig, render_stereo
from agents.texture import Texture, textured_albedo

INTR = intrinsics_for("640x480")
FB = INTR.fx * StereoRig().baseline  # [px m]


def _scenario(name: str, r: float | None) -> Scenario:
    return SCENARIOS[name] if r is None else scenario_at_range(name, r)


@cache
def pair(name: str, r: float | None = None, seed: int = 0) -> tuple[StereoFrame, Frame, Truth]:
    """The stereo and the fast frame of one scenario (pipe moved to range r if given) and its ground truth."""
    sc = _scenario(name, r)
    tank = build_tank(sc)
    T = sc.T_world_camera()
    return render_stereo(tank, T, INTR, sc.water, seed), render(tank, T, INTR, sc.water, seed), truth(tank, T, INTR)


def stats(name: str, r: float | None = None) -> tuple[CloudStats, CloudStats]:
    s, f, gt = pair(name, r)
    return cloud_stats(s.frame, gt, s.label_true == Label.SNOW), cloud_stats(f, gt, f.label == Label.SNOW)


@pytest.mark.slow
def test_stereo_frame_is_the_products_frame_in_the_left_camera():
    s, _, gt = pair("clean")
    f = s.frame
    assert f.xyz.shape == (480, 640, 3) and f.xyz.dtype == np.float32
    assert f.rgb.dtype == np.uint8 and f.label.dtype == np.int32 and f.intrinsics == INTR
    np.testing.assert_array_equal(f.T_world_camera, SCENARIOS["clean"].T_world_camera())  # the left camera
    assert np.array_equal(~f.valid, f.label == Label.NONE)
    assert np.all(np.isnan(f.xyz[~f.valid])) and np.all(f.rgb[~f.valid] == 0)
    np.testing.assert_array_equal(f.rgb[f.valid], s.left[f.valid])  # colours from the left image
    # labels from the left raycast, except the points moved to another surface's depth at an edge
    same = f.valid & (f.label != Label.EDGE)
    np.testing.assert_array_equal(f.label[same], gt.label[same])
    # pipe points, back in world, lie on the pipe: the points are in the left camera's optical frame
    pipe = SCENARIOS["clean"].pipe
    assert pipe is not None
    p = f.xyz[f.label == Label.PIPE].astype(float)
    T = f.T_world_camera
    q = p @ T[:3, :3].T + T[:3, 3] - np.asarray(pipe.center)
    radial = np.linalg.norm(q[:, [0, 2]], axis=1)  # the pipe's axis is world y
    assert p.shape[0] > 3000
    assert abs(np.median(radial) - pipe.outer_diameter / 2) < 0.02


@pytest.mark.slow
def test_render_switch_and_determinism():
    a = render_scenario("clean", seed=0, camera="stereo")
    b, _, _ = pair("clean")
    np.testing.assert_array_equal(a.xyz, b.frame.xyz)
    assert np.array_equal(a.label, b.frame.label) and np.array_equal(a.rgb, b.frame.rgb)
    c = render_scenario("clean", seed=1, camera="stereo")
    assert not np.array_equal(a.rgb, c.rgb)
    with pytest.raises(ValueError, match="camera model"):
        render_scenario("clean", camera="lidar")  # type: ignore[arg-type]


@pytest.mark.slow
def test_stereo_has_more_holes_than_the_fast_model():
    st, fa = stats("clean")
    assert fa.valid_share > 0.9
    assert 1 - st.valid_share > 2 * (1 - fa.valid_share)  # hole share
    s, f, gt = pair("clean")
    nd = s.rig.num_disparities(INTR.fx)
    assert s.frame.valid[:, :nd].mean() < 0.01  # no right-image pixel for the left band
    assert f.valid[:, :nd].mean() > 0.8
    surface = gt.label == Label.SURFACE  # bright and nearly featureless
    assert (s.frame.valid & surface).sum() < 0.6 * (f.valid & surface).sum()
    # haze takes the contrast that matching needs: turbid water loses more than clear water
    st_turbid, fa_turbid = stats("turbid")
    assert st_turbid.valid_share < st.valid_share - 0.05
    assert fa_turbid.valid_share == pytest.approx(fa.valid_share, abs=0.02)


@pytest.mark.slow
def test_depth_error_grows_with_range_faster_than_the_noise_model():
    med = {}
    for r in (1.0, 2.5, 4.0):
        s, f, gt = pair("clean", r)
        med[r] = (pipe_depth_error(s.frame, gt)[0], pipe_depth_error(f, gt)[0])
    stereo = [med[r][0] for r in (1.0, 2.5, 4.0)]
    assert stereo[0] < stereo[1] < stereo[2]
    assert stereo[2] > 5 * stereo[0]
    assert med[4.0][0] > 2 * med[4.0][1]  # at 4 m stereo is worse than the fast model's k z**2
    assert stereo[0] < 0.012  # but still usable near: about half a pixel of disparity at most


@pytest.mark.slow
def test_disparity_is_quantised_with_sub_pixel_bias():
    s, f, _ = pair("clean")
    on_grid, mid = disparity_quantisation(s.frame, FB)
    assert on_grid > 0.99 and mid < 0.4  # 1/16 px steps, pulled towards whole pixels
    on_grid_f, mid_f = disparity_quantisation(f, FB)
    assert on_grid_f < 0.2 and 0.4 < mid_f < 0.6
    # the depth steps at the pipe's range: few distinct depths on thousands of pipe points
    z = s.frame.xyz[..., 2][s.frame.label == Label.PIPE]
    assert np.unique(z).size < 0.1 * z.size


@pytest.mark.slow
def test_a_pipe_nearer_than_the_search_reaches_has_no_depth_rather_than_one_flat_depth():
    """Found by the campaign (seed 0, mission 72: a vehicle 0.85-0.97 m from the pipe): SGBM's best match on the
    search's last disparity cannot be interpolated, so every pixel nearer than the rig's min_range came out at
    that one disparity, the pipe a plane at the search's nearest depth (0.86 m then) that the planner refused.
    Those pixels have no depth now (but for the matcher's scattered wrong matches, as on a real rig)."""
    rig = StereoRig()
    last = rig.num_disparities(INTR.fx) - 1
    assert FB / last > 0.6  # the search reaches 0.70 m: the pipe's centre at 0.55 m is nearer
    sc = scenario_at_range("clean", 0.55)
    s = render_stereo(build_tank(sc), sc.T_world_camera(), INTR, sc.water, 0, rig=rig)
    d = s.disparity[np.isfinite(s.disparity)]
    assert d.size > 0 and d.max() < last, (d.max(), last)
    near = (s.label_true == Label.PIPE) & (s.z_true < FB / last)
    z = s.frame.xyz[..., 2][near]
    assert near.sum() > 1000 and np.isfinite(z).mean() < 0.5  # what is left are the matcher's scattered misses
    edge = s.disparity[near] >= last - 0.5
    assert edge.sum() < 0.01 * near.sum(), edge.sum()  # no plane of them at the search's last disparity


@pytest.mark.slow
def test_depth_edges_fatten_and_thin_the_pipe_at_its_silhouette_only():
    """Background pixels just outside the pipe's silhouette take the pipe's depth (fattening), pipe pixels at the
    silhouette take the background's (thinning); inside the pipe neither happens. Both are labelled EDGE."""
    import cv2

    s, _, gt = pair("clean")
    pipe = (gt.label == Label.PIPE).astype(np.uint8)
    ring = cv2.dilate(pipe, np.ones((9, 9), np.uint8)).astype(bool) & ~pipe.astype(bool)
    core = cv2.erode(pipe, np.ones((7, 7), np.uint8)).astype(bool)  # 3 px inside the silhouette
    z = s.frame.xyz[..., 2]
    z_pipe = float(np.median(gt.z[pipe.astype(bool)]))
    with np.errstate(invalid="ignore"):
        fattened = ring & (np.abs(z - z_pipe) < 0.1 * z_pipe) & (gt.z > 1.2 * z_pipe)
        thinned = pipe.astype(bool) & (z > 1.2 * gt.z)
    assert fattened.sum() > 0.03 * pipe.sum() and thinned.sum() > 0.01 * pipe.sum()
    assert (thinned & core).sum() < 0.05 * thinned.sum()
    assert (s.frame.label[fattened] == Label.EDGE).mean() > 0.9
    assert (s.frame.label[thinned] == Label.EDGE).mean() > 0.9


@pytest.mark.slow
def test_pipe_coverage_falls_with_range_and_stays_usable_at_2_5_m():
    cov = {r: stats("clean", r)[0].pipe_coverage for r in (1.0, 2.5, 4.0)}
    assert cov[2.5] > 0.6 and cov[4.0] < cov[2.5]
    assert stats("clean", 4.0)[1].pipe_coverage > 0.9  # the fast model barely loses any


@pytest.mark.slow
def test_marine_snow_in_both_views():
    s, _, _ = pair("marine_snow")
    clean, _, _ = pair("clean")

    def bright(img: np.ndarray) -> int:
        return int((img[..., 0] > 160).sum())  # strong red: white particles, not the blue water or the pipe

    assert bright(s.left) > 800 and bright(s.right) > 800
    assert bright(s.right) == pytest.approx(bright(s.left), rel=0.25)
    assert bright(clean.left) < 0.05 * bright(s.left) and bright(clean.right) < 0.05 * bright(s.right)
    assert (s.label_true == Label.SNOW).sum() > 1000


@pytest.mark.slow
def test_scenario_at_range_moves_the_pipe_along_the_line_of_sight():
    sc = scenario_at_range("occluded", 3.0)
    base = SCENARIOS["occluded"]
    assert pipe_range(sc) == pytest.approx(3.0) and sc.name == "occluded@3m"
    assert sc.pipe is not None and base.pipe is not None
    cam = np.asarray(base.camera_position)
    u0 = np.subtract(base.pipe.center, cam)
    u1 = np.subtract(sc.pipe.center, cam)
    np.testing.assert_allclose(u1 / np.linalg.norm(u1), u0 / np.linalg.norm(u0), atol=1e-12)
    hung, post = sc.bars
    np.testing.assert_allclose(np.subtract(hung.a, base.bars[0].a), np.subtract(sc.pipe.center, base.pipe.center))
    assert cam[0] < post.a[0] < sc.pipe.center[0]  # the post stays in front of the pipe
    _, _, gt = pair("clean", 4.0)
    assert (gt.label == Label.PIPE).sum() > 1000  # still in view
    with pytest.raises(ValueError, match="no pipe"):
        scenario_at_range("no_pipe", 2.0)
    with pytest.raises(ValueError, match="outside the tank"):
        scenario_at_range("clean", 9.0)


def test_textures_are_deterministic_and_bounded():
    rng = np.random.default_rng(0)
    p = rng.uniform(-3, 6, (5000, 3))
    n = np.tile([1.0, 0.0, 0.0], (5000, 1))
    albedo = np.array([0.2, 0.5, 0.8])
    for tex in (Texture("mottle", 0.03, 0.12), Texture("concrete", 0.04, 0.35), Texture("tiles", 0.25, 0.25)):
        a = textured_albedo(albedo, tex, p, n, seed=3)
        np.testing.assert_array_equal(a, textured_albedo(albedo, tex, p, n, seed=3))
        assert a.min() >= 0 and a.max() <= 1 and a.std(axis=0).min() > 0.003
        assert not np.array_equal(a, textured_albedo(albedo, tex, p, n, seed=4))
    np.testing.assert_array_equal(textured_albedo(albedo, Texture("plain"), p, n, 0), np.tile(albedo, (5000, 1)))


@pytest.mark.slow
def test_simulate_cli_stereo_at_range(tmp_path, capsys):
    import open3d as o3d

    from agents import simulate_cli

    parser = argparse.ArgumentParser()
    simulate_cli.add_arguments(parser)
    out = tmp_path / "f.pcd"
    args = parser.parse_args(["clean", "--out", str(out), "--camera", "stereo", "--range", "2.5", "--seed", "2"])
    assert simulate_cli.run(args) == 0
    assert "clean@2.5m (stereo camera)" in capsys.readouterr().out
    xyz = np.asarray(o3d.io.read_point_cloud(str(out), remove_nan_points=False).points)
    f = render_scenario(scenario_at_range("clean", 2.5), seed=2, camera="stereo")
    np.testing.assert_array_equal(np.isnan(xyz[:, 0]), ~f.valid.reshape(-1))
    bad = parser.parse_args(["no_pipe", "--out", str(out), "--range", "2"])
    assert simulate_cli.run(bad) == 2
    assert "no pipe" in capsys.readouterr().err


@pytest.mark.service
@pytest.mark.slow
def test_bench_camera_quick_prints_both_tables():
    from benchrun import quick

    lines = quick("camera", timeout=600).splitlines()
    timing = {ln.split()[0] + " " + ln.split()[-4] for ln in lines if ln.startswith(("fast 640", "stereo 640"))}
    assert timing == {"fast 640x480", "stereo 640x480"}
    rows = [ln.split() for ln in lines if ln.startswith(("clean 2.2m", "clean@1m", "clean@4m"))]
    assert len(rows) == 6 and {r[-13] for r in rows} == {"fast", "stereo"}  # 6 bins, 6 numbers, the camera

    def pipe_median(scenario: str) -> float:
        return float(next(r for r in rows if r[0] == scenario and r[-13] == "stereo")[-10])

    assert pipe_median("clean@4m") > pipe_median("clean@1m")


@pytest.mark.slow
def test_a_stereo_frame_from_a_file_is_planned_with_its_baseline(tmp_path, capsys):
    """The rendered-frame flow of a user (simulate, then plan the file): with --stereo-baseline the file's
    organised stereo cloud is judged as the service judges a stereo camera's, by its outline where the depth
    relief is under a pixel of disparity; without a baseline the depth fit through stereo's flat relief made
    the 37.5 mm pipe 77-128 mm wide (three seeds, 21 Dec 2026), and no plan came out."""
    from agents import simulate_cli
    from services.planner import cli as plan_cli

    sim = argparse.ArgumentParser()
    simulate_cli.add_arguments(sim)
    planner = argparse.ArgumentParser()
    plan_cli.add_arguments(planner)
    out = tmp_path / "f.pcd"
    assert simulate_cli.run(sim.parse_args(["clean", "--out", str(out), "--camera", "stereo", "--range", "2"])) == 0
    assert "give --stereo-baseline 0.12 to perceive and plan" in capsys.readouterr().out
    assert plan_cli.run(planner.parse_args([str(out), "--segment", "--stereo-baseline", "0.12", "--json"])) == 0
    doc = json.loads(capsys.readouterr().out)
    assert "organised 640x480" in doc["segment"]["input_notes"]
    assert doc["pipe"]["shape"] == "cylinder" and doc["candidates"]
    assert abs(doc["pipe"]["radius"] - 0.0375) < 0.006, doc["pipe"]["radius"]

    assert plan_cli.run(planner.parse_args([str(out), "--segment", "--stereo-baseline", "0"])) == 2
    assert "--stereo-baseline must be positive" in capsys.readouterr().err
    assert plan_cli.run(planner.parse_args([str(out), "--segment", "--stereo-baseline", "0.12", "--frame", "map"])) == 2
    assert "needs the cloud in its left camera's frame" in capsys.readouterr().err
