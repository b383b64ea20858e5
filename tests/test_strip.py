"""A strip the depth calls a plane: its curvature across the lines of sight on the data's own noise scale, and
its outline against the priors (services/planner/strip.py, the outline rule of services/planner/fit.py)."""

from __future__ import annotations

import numpy as np
import pytest
from stereo_frames import plan_clean_stereo_frame

from services.planner import PlannerConfig
from services.planner.strip import disparity_per_metre, strip_evidence

R = 0.0375


def _strip(n: int, relief: float, sigma: float, correlated: float = 0.0, width: float = R, seed: int = 0):
    """(points, origins) of a 2 m long strip along x, 2 m in front of a camera at the origin looking along +z,
    pixels evenly across its ``width`` (half), depth profile ``relief`` x a cylinder's of that radius (1: a
    pipe, 0: a plane strip), white range noise ``sigma`` and a range error smooth across the strip and
    different from one 10 cm stretch to the next (a matcher's window-wide errors): each stretch's profile bent
    by ``correlated`` x N(0, 1) at the edges."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, n)
    y = rng.uniform(-width, width, n)
    z = 2.0 - relief * np.sqrt(np.maximum(width * width - y * y, 0.0))
    p = np.column_stack([x, y, z])
    u = p / np.linalg.norm(p, axis=1)[:, None]
    bend = rng.normal(0.0, correlated, 20)[np.floor((x + 1.0) / 0.1).astype(int).clip(0, 19)] * (y / width) ** 2
    return p + u * (rng.normal(0.0, sigma, n) + bend)[:, None], np.zeros((n, 3))


def test_a_pipe_curves_by_what_its_silhouette_predicts():
    p, o = _strip(3000, 1.0, 0.002)
    ev = strip_evidence(p, o)
    assert ev is not None and ev.profile == "curved", ev.text()
    assert abs(ev.curvature - ev.expected) < 0.15 * ev.expected and abs(ev.radius - R) < 0.002, ev.text()


def test_a_plane_strip_is_flat_when_the_noise_can_show_a_curvature():
    p, o = _strip(3000, 0.0, 0.004)
    ev = strip_evidence(p, o)
    assert ev is not None and ev.profile == "flat", ev.text()


def test_window_wide_errors_as_large_as_the_relief_leave_it_unresolved():
    """Per point the noise is 2 mm, but each 10 cm stretch is bent by about 10 cm (a matcher's window-wide errors):
    the cells cannot show a 37.5 mm relief, and the verdict says so instead of calling the strip flat."""
    p, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    ev = strip_evidence(p, o)
    assert ev is not None and ev.profile == "unresolved", ev.text()


def test_a_strip_is_flat_only_when_the_cylinder_s_curvature_is_ruled_out():
    """Window-wide errors of 3 cm and 70 % of a pipe's relief: the cells show +15.9 +- 5.6 /m where a cylinder of
    its silhouette shows 19.5, neither 3 standard errors above 0 nor below the cylinder's. The rule's own words
    ('flat': the cylinder would have shown beyond 3 standard errors above what the data show) make that
    unresolved; it was called flat because the data were not curved beyond 3 sigma (the fast camera at 4 m in
    marine snow, seed 8: +7.1 +- 6.0 /m for 21.8, its pipe refused as a plane)."""
    p, o = _strip(3000, 0.7, 0.004, correlated=0.03, seed=3)
    ev = strip_evidence(p, o)
    assert ev is not None
    assert ev.curvature < 3 * ev.error and ev.expected - ev.curvature < 3 * ev.error, ev.text()
    assert ev.profile == "unresolved", ev.text()


def test_the_outline_decides_only_where_the_depth_cannot_and_the_priors_agree():
    """Unresolved depth: a strip as wide as the expected pipe is one (the cylinder of its silhouette, fitted
    along the rays); a wider one (a 12 cm strip of table) is not, with its numbers; nor is a strip of the
    pipe's width whose flatness the depth shows."""
    from services.planner.fit import _pipe_by_outline
    from services.planner.noise import NoiseModel

    cfg, noise = PlannerConfig(), NoiseModel(0.004, 2.0, "test")
    p, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    cyl, why = _pipe_by_outline(p, o, noise, cfg, None)
    assert cyl is not None and abs(cyl.r - R) < 0.003 and "unresolved" in why, why
    assert abs(abs(cyl.d[0]) - 1.0) < 1e-3 and abs(cyl.c[2] - 2.0) < 0.05  # behind the strip, along it
    wide, o = _strip(3000, 0.0, 0.002, correlated=0.1, width=0.06)
    cyl, why = _pipe_by_outline(wide, o, noise, cfg, None)
    assert cyl is None and "outside the expected 22-50 mm" in why, why
    flat, o = _strip(3000, 0.0, 0.004)
    cyl, why = _pipe_by_outline(flat, o, noise, cfg, None)
    assert cyl is None and "flat strip" in why, why
    short, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    keep = np.abs(short[:, 0]) < 0.12
    cyl, why = _pipe_by_outline(short[keep], o[keep], noise, cfg, None)
    assert cyl is None, why
    # a 0.45 m strip (measured in shorter cells) whose depth cannot tell is not promoted; one that curves is
    unresolved = np.abs(short[:, 0]) <= 0.225
    cyl, why = _pipe_by_outline(short[unresolved], o[unresolved], noise, cfg, None)
    assert cyl is None and "strip whose depth does not show it curve" in why, why
    pipe, o = _strip(3000, 1.0, 0.002)
    curved = np.abs(pipe[:, 0]) <= 0.225
    cyl, why = _pipe_by_outline(pipe[curved], o[curved], noise, cfg, None)
    assert cyl is not None and abs(cyl.r - R) < 0.003 and "curve" in why, why


def test_a_depth_axis_tilted_across_the_strip_does_not_widen_its_outline():
    """A depth fit that found no cylinder may have tilted its axis too: a few points of a bar beside the pipe did,
    and about that axis the silhouette of a 37.5 mm pipe came out wider than the priors allow. The strip's own
    main axis gives the narrower silhouette, the object's: the pipe by its outline, along x."""
    from services.planner.fit import _pipe_by_outline
    from services.planner.noise import NoiseModel

    cfg, noise = PlannerConfig(), NoiseModel(0.004, 2.0, "test")
    p, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    tilt = np.radians(3.0)
    tilted = np.array([np.cos(tilt), np.sin(tilt), 0.0])  # 3 deg across the line of sight: +-52 mm over the 2 m
    ev = strip_evidence(p, o, tilted)
    assert ev is not None and ev.radius > cfg.expect_radius[1] * (1 + cfg.radius_tolerance)  # about it: too wide
    cyl, why = _pipe_by_outline(p, o, noise, cfg, tilted)
    assert cyl is not None and abs(cyl.r - R) < 0.003, why
    assert abs(cyl.d[0]) > np.cos(np.radians(1.0)), cyl.d  # along the strip, not the tilted axis
    # an axis whose outline the priors take is kept: 1 deg off widens it by 2 mm, and the strip's own is not asked
    one = np.array([np.cos(np.radians(1.0)), np.sin(np.radians(1.0)), 0.0])
    cyl, why = _pipe_by_outline(p, o, noise, cfg, one)
    assert cyl is not None and abs(float(cyl.d @ one)) > np.cos(np.radians(0.5)), cyl.d


def _pixel_strip(z: float, fx: float = 460.0, width: float = R, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points, origins) of a flat strip 1.2 m long along x and ``width`` (half) across, ``z`` in front of a
    camera at the origin, one point per pixel of a pinhole of focal length ``fx`` [px], 1 mm range noise."""
    cols = np.arange(-0.6 * fx / z, 0.6 * fx / z)
    rows = np.arange(-width * fx / z, width * fx / z)
    u, v = np.meshgrid(cols, rows)
    rays = np.column_stack([u.ravel() / fx, v.ravel() / fx, np.ones(u.size)])
    p = rays * z + np.random.default_rng(seed).normal(0.0, 0.001, (u.size, 1)) * rays
    return p, np.zeros_like(p)


@pytest.mark.parametrize(("z", "baseline", "profile"), [(2.0, None, "flat"), (2.0, 0.12, "unresolved"),
                                                       (1.0, 0.12, "flat"), (2.0, 0.5, "flat")])  # fmt: skip
def test_a_stereo_strip_is_flat_only_where_its_matcher_could_show_the_relief(z, baseline, profile):
    """The same flat strip of pixels: without a baseline its flatness is shown (1 mm noise). A matcher's on a
    0.12 m rig at 2 m: a 37.5 mm pipe's relief would span 0.12 x 0.0375 / (4 x 1/460) = 0.52 px of disparity, less
    than the pixel a matcher resolves, so the strip's flatness says nothing; at 1 m (2.1 px), or on a 0.5 m rig
    (2.2 px), it does."""
    p, o = _pixel_strip(z)
    b = None if baseline is None else np.full(p.shape[0], baseline)
    per_metre = disparity_per_metre(p, o, b)
    ev = strip_evidence(p, o, relief_per_metre=per_metre, resolvable=PlannerConfig().stereo_resolvable_relief)
    assert ev is not None and ev.profile == profile, ev.text()
    if baseline is not None:
        assert ev.relief_px is not None
        rng = float(np.median(np.linalg.norm(p - o, axis=1)))  # the relief is taken at the points' median range
        expected = baseline * ev.radius * 460.0 / (rng * rng)
        assert abs(ev.relief_px - expected) < 0.03 * expected, ev.text()  # the focal length read off the rays
        assert "px of stereo disparity" in ev.text()


def test_a_stereo_frame_at_two_metres_plans_by_its_outline():
    """The simulator's stereo camera (SGBM) at 2 m, end to end (render -> perception -> plan): the matcher pulls
    the pipe's half-pixel relief towards whole pixels, so that its depth alone is a plane strip, flat by up to 3
    sigma (with the 80-disparity search: +4.9 +- 1.7 /m where its silhouette predicts 17 /m). Perception
    refused it as flat until the strip rule weighed the relief a matcher can show (0.5 px of disparity here,
    stereo_resolvable_relief 1 px): the outline now decides."""
    sc, res = plan_clean_stereo_frame(2.0)
    assert res.candidates, res.note
    p = res.pipe
    assert abs(p.radius - sc.pipe.outer_diameter / 2) < 0.005, 1000 * p.radius
    d = np.asarray(sc.pipe.axis) / np.linalg.norm(sc.pipe.axis)
    assert abs(float(p.axis_direction.to_numpy() @ d)) > np.cos(np.radians(0.5))


def test_a_stereo_frame_at_two_and_a_half_metres_is_judged_by_its_outline_not_by_an_arc_the_depth_made_up():
    """At 2.5 m a 37.5 mm pipe spans 0.4 px of disparity: the ray fit through the matcher's flattened, noisy depth
    wrapped the pipe's cluster in 310 deg of arc, and perception refused the pipe as noise ('points all round
    where its camera can see at most 220 deg'). Where the relief is below what the matcher shows, the depth's
    cylinder is no better evidence than its plane: the outline decides, and the pipe is planned."""
    sc, res = plan_clean_stereo_frame(2.5)
    assert res.candidates, res.pipe.note
    p = res.pipe
    assert "a pipe by its outline" in p.note and "px of stereo disparity" in p.note, p.note
    assert abs(p.radius - sc.pipe.outer_diameter / 2) <= p.radius_doubt, (1000 * p.radius, 1000 * p.radius_doubt)
    d = np.asarray(sc.pipe.axis) / np.linalg.norm(sc.pipe.axis)
    assert abs(float(p.axis_direction.to_numpy() @ d)) > np.cos(np.radians(0.5))


@pytest.mark.parametrize(("scenario", "distance", "seed"), [("occluded", 2.5, 8), ("turbid", 2.0, 1)])
def test_a_stereo_frame_whose_depth_axis_widened_its_outline_plans_within_two_millimetres(scenario, distance, seed):
    """Refused before (the simulator's stereo camera, 640x480, single): about the depth fit's axis the outline came
    out wider than the priors; about the strip's own main axis it is the pipe's, planned within 2 mm."""
    from agents import camera as cam
    from agents.scene import SCENARIOS, build_tank, camera_pose
    from services.perception.pipeline import perceive_clouds
    from services.planner.planning import plan

    sc = SCENARIOS[scenario]
    assert sc.pipe is not None
    forward = sc.T_world_camera()[:3, 2]
    T = camera_pose(tuple(np.asarray(sc.pipe.center) - distance * forward), sc.camera_yaw, sc.camera_pitch)
    f = cam.render(build_tank(sc), T, cam.intrinsics_for("640x480"), sc.water, seed, camera="stereo")
    pc = perceive_clouds([cam.camera_cloud_message(f, "alpha", T, f.intrinsics, stamp=1, seq=0)])
    assert pc.found, pc.reason
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
    assert res.candidates, res.note
    assert abs(res.pipe.radius - sc.pipe.outer_diameter / 2) < 0.002, 1000 * res.pipe.radius


def test_a_short_strip_is_measured_in_shorter_cells():
    """A 0.45 m piece of the pipe (a stereo frame at 1 m in marine snow or turbid water leaves such pieces): in
    cells of four radii it filled fewer than four and showed no evidence at all, so the outline rule never
    judged it; in cells down to two radii it shows its curvature. Such a short strip is taken for a pipe only
    when it is seen to curve (unrestricted, at 3-4 m strips of other things 0.8-1.8 m off were planned)."""
    p, o = _strip(3000, 1.0, 0.002)
    short = np.abs(p[:, 0]) <= 0.225
    ev = strip_evidence(p[short], o[short])
    assert ev is not None and ev.cells >= 4 and ev.profile == "curved", None if ev is None else ev.text()
    assert ev.short and abs(ev.radius - R) < 0.003, ev.text()
    assert not strip_evidence(p, o).short  # the whole 2 m strip: the usual cells
    tiny = np.abs(p[:, 0]) <= 0.06  # shorter than four cells of two radii: still no evidence
    assert strip_evidence(p[tiny], o[tiny]) is None
