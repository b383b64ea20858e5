"""A stereo matcher's depth edges and the fitted radius: render (SGBM) -> perception -> fit, at 2 m.

Block matching gives pixels beside a foreground object the object's depth on one side of it (its window holds
the object's texture) and drops pixels of the object on the other (the background there is hidden from the
second camera): on the simulator's rig (block_size 5, fx 460 px, 4.3 mm per pixel at 2 m) the clean tank's pipe
shows a tail of such points up to ~5 px beyond one limb and loses ~2 px inside the other. Its outline, and the
radius the fit takes from it, come out wrong by a few millimetres either way, and the points beyond the limb put
arc where no camera can see."""

from __future__ import annotations

import re

import numpy as np
import pytest
from stereo_frames import perceive_clean_stereo_frame

from schemas.messages import PipeCloud
from services.planner import PlannerConfig
from services.planner.planning import plan


@pytest.mark.parametrize("radius", [0.0375, 0.0417])
def test_a_stereo_frame_at_two_metres_gives_the_radius_within_two_millimetres(radius: float):
    """Both were known defects (strict xfails) until the matcher's unresolvable relief was weighed: the 75 mm pipe's
    fit came out 3.6 mm wide, and the 83.4 mm pipe's cluster was refused by perception (its silhouette, measured
    on every point of the cluster, the matcher's fattened edges with them, wider than the prior)."""
    _, pc = perceive_clean_stereo_frame(2.0, radius=radius)
    assert pc.found, pc.reason[:300]
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
    assert res.candidates, res.pipe.note
    assert abs(res.pipe.radius - radius) <= 0.002, f"{1000 * res.pipe.radius:.1f} mm for {1000 * radius:.1f} mm"


def test_a_stereo_cloud_says_its_baseline_and_the_pipe_cloud_carries_it_per_point():
    """CameraCloud.stereo_baseline survives both wire formats and is absent from the JSON when unknown (the clouds
    recorded before it encode as they were); PipeCloud.baselines gives each point its camera's, 0 for a sensor that
    is not a stereo matcher."""
    from factories import camera_cloud

    from schemas import codec
    from schemas.geometry import Vector3
    from schemas.messages import CameraCloud, PipeCloud
    from services.perception.points import pack

    plain = camera_cloud(0, 8, 4)
    stereo = plain.model_copy(update={"stereo_baseline": 0.12})
    assert b"stereo_baseline" not in codec.encode(plain)
    for wire in (codec.encode, codec.encode_wire):
        assert codec.decode(wire(stereo), CameraCloud).stereo_baseline == 0.12
        assert codec.decode(wire(plain), CameraCloud).stereo_baseline is None
    xyz = np.zeros((5, 3))
    source = np.array([0, 1, 1, 0, 1], dtype=np.uint8)
    views = (Vector3.of(np.zeros(3)), Vector3.of(np.ones(3)))
    fields = dict(sources=("alpha", "beta"), source_stamps=(1, 2), found=True, points=pack(xyz, None, source))
    pc = PipeCloud(stamp=2, viewpoints=views, baselines=(0.12, 0.0), stages=(), **fields)
    np.testing.assert_array_equal(pc.ray_baselines(), [0.12, 0.0, 0.0, 0.12, 0.0])
    assert PipeCloud(stamp=2, viewpoints=views, stages=(), **fields).ray_baselines() is None
    with pytest.raises(ValueError, match="1 baselines for 2 viewpoints"):
        PipeCloud(stamp=2, viewpoints=views, baselines=(0.12,), stages=(), **fields)


def test_stereo_depth_beyond_its_baseline_s_range_takes_the_silhouette_radius():
    """A depth relief at 80 % of the pipe's (a matcher pulling a half-pixel relief towards whole pixels) makes the
    ray fit ~3 mm wide, inside the silhouette check's tolerance: without the sensor's word the fit stays; as a
    0.12 m stereo rig's points at 2 m (its relief surer than its outline only within 0.48 m) the radius is the
    silhouette's; a 1 m rig's relief at 2 m is the surer and keeps the depth fit."""
    from test_silhouette import R, _seen

    from services.planner import fit_pipe

    p, cam = _seen(6000, depth_sigma=0.002, flatten=0.8)
    plain = fit_pipe(p, PlannerConfig(), origins=cam)
    stereo = fit_pipe(p, PlannerConfig(), origins=cam, baselines=0.12)
    wide = fit_pipe(p, PlannerConfig(), origins=cam, baselines=np.full(p.shape[0], 1.0))
    assert plain.radius > R + 0.0025 and plain.note == "", (1000 * plain.radius, plain.note)
    assert abs(stereo.radius - R) < 0.001 and "0.12 m baseline" in stereo.note, (1000 * stereo.radius, stereo.note)
    assert wide.radius == plain.radius and wide.note == ""
    neither = PlannerConfig(stereo_relief_error=None, outline_when_flattened=False)
    off = fit_pipe(p, neither, origins=cam, baselines=0.12)
    assert off.radius == plain.radius
    # its relief, 0.55 px of disparity, is below what a matcher shows: by default the outline decides the shape too
    assert "a pipe by its outline" in stereo.note and "(unresolved)" in stereo.note, stereo.note


@pytest.mark.slow
def test_a_campaign_stereo_mission_s_radius_comes_from_its_outline():
    """The campaign's seed 1 mission 3 (a 56.6 mm pipe, two stereo cameras ~1.1 m away): the ray fit made it
    8.4 mm too wide, inside the silhouette check's tolerance; with the clouds' baselines the radius is the
    silhouette's, within 3 mm (+2.5 mm: the matcher's edges, not yet corrected)."""
    from services.app.campaign.distribution import draw, mission_seed
    from services.app.campaign.runner import render_clouds
    from services.app.campaign.truth import truth_of
    from services.perception.pipeline import perceive_clouds

    mission, _ = draw(mission_seed(1, 3), name="campaign-1-3")
    truth = truth_of(mission)
    assert mission.camera == "stereo" and truth.pipe is not None
    pc = perceive_clouds(render_clouds(mission, truth, 1))
    assert pc.found and pc.baselines == (0.12, 0.12), pc.reason[:200]
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
    assert abs(res.pipe.radius - truth.pipe.radius) <= 0.003, (1000 * res.pipe.radius, 1000 * truth.pipe.radius)
    assert "silhouette" in res.pipe.note


def _chosen_arc(pc: PipeCloud) -> float:
    """The visible arc [deg] of the cluster perception took for the pipe, from its shape stage's note."""
    note = next(s.note for s in pc.stages if s.name == "shape")
    m = re.match(r"pipe #\d+ \(\d+ pts, cylinder r [\d.]+ mm, [\d.]+ m, arc (\d+) deg", note)
    assert m, note[:200]
    return float(m.group(1))


@pytest.mark.slow
def test_a_stereo_pipe_s_points_past_its_silhouettes_are_range_noise_not_a_cloud_of_noise():
    """The campaign's seed 1 mission 60 (a 52 mm pipe), vehicle alpha's stereo camera 1.1 m from its axis: the
    matcher's ranges at the limbs err by about the fit's band (22 mm on a 29.5 mm fitted radius), and along the
    grazing rays there that turns points round the axis past the silhouette while they stay in the band. The
    arc's 10 deg bins count 240 deg where one camera sees at most 220; but only ~1 % of the points lie beyond
    the silhouette by more than atan(band / r), so it is a surface. With max_hidden_share 0 it is refused as the
    old rule (every arc over the bound noise) refused it."""
    from stereo_frames import campaign_clouds

    from services.perception.config import PerceptionConfig
    from services.perception.pipeline import perceive_clouds

    mission, truth, clouds = campaign_clouds(1, 60, first_only=True)
    assert mission.camera == "stereo" and truth.pipe is not None
    pc = perceive_clouds(clouds)
    assert pc.found, pc.reason[:300]
    assert _chosen_arc(pc) > 220.0
    xyz = pc.points.xyz()
    w = xyz - truth.pipe.centre
    off = np.linalg.norm(w - np.outer(w @ truth.pipe.axis, truth.pipe.axis), axis=1)
    assert np.median(np.abs(off - truth.pipe.radius)) < 0.01  # the points are the true pipe's
    old = PerceptionConfig.model_validate({"shape": {"max_hidden_share": 0.0}})
    refused = perceive_clouds(clouds, old)
    assert not refused.found and "noise, not a surface" in refused.reason, refused.reason[:300]


def test_a_ring_of_noise_all_round_the_axis_is_still_refused():
    """Points filling a 16 mm thick ring round an axis 1.1 m from the camera, all round it (no surface seen from one
    side): the fit finds a cylinder in the prior with a band under its radius, and about a quarter of the points
    lie where the camera cannot see them even allowing for that noise; refused as noise."""
    from services.perception import objects
    from services.perception.config import PerceptionConfig

    cfg = PerceptionConfig()
    for seed in range(3):
        rng = np.random.default_rng(seed)
        n = 1500
        phi, t = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.3, 0.3, n)
        rad = 0.04 + rng.uniform(-0.008, 0.008, n)
        p = np.c_[t, rad * np.cos(phi), rad * np.sin(phi)] + np.array([0.0, 0.0, 1.1])
        o = np.zeros((n, 3))
        v = objects.judge(0, p, o, None, cfg, objects.fit_config(cfg), np.random.default_rng(0))
        assert v.model is not None and v.model.inlier_band < v.model.radius, v.describe()
        assert "noise, not a surface" in v.why, v.describe()
        assert objects.hidden_share(v.model, p, o) > 2 * cfg.shape.max_hidden_share


@pytest.mark.slow
@pytest.mark.parametrize(("index", "seen"), [(10, "far piece 1.0009 m past the best"), (57, "axis 1.85 deg off")])
def test_the_pieces_two_stereo_vehicles_see_of_one_pipe_join_and_the_planner_keeps_them(index: int, seen: str):
    """The campaign's seed 1 missions 10 and 57: each vehicle sees one end of the pipe (0.6 m of 2.12 m, of 1.59 m).
    In 10 the far piece lies on the best piece's cylinder (88 % of it in the band) but starts 1.0009 m beyond it,
    past merge_gap: a piece on the cylinder joins across any gap the length prior allows. In 57 the best piece's
    axis is 1.85 deg off, so 0.4-0.9 m further only 10 % of the other vehicle's piece lies in its band; the refit
    on that part alone fell to a 4 mm band and kept one piece: the refit now takes the partly-on piece whole
    (0.24 deg off the true axis). Both give the whole pipe, and the planner's fit keeps all of it."""
    from stereo_frames import campaign_clouds

    from services.perception.pipeline import perceive_clouds

    mission, truth, clouds = campaign_clouds(1, index)
    assert mission.camera == "stereo" and truth.pipe is not None
    pc = perceive_clouds(clouds)
    assert pc.found, pc.reason[:300]
    note = next(s.note for s in pc.stages if s.name == "shape")
    assert "from 2 piece(s)" in note, (seen, note[:300])
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
    assert abs(res.pipe.length - truth.pipe.length) < 0.1, (seen, res.pipe.length, truth.pipe.length)
    axis = res.pipe.axis_direction.to_numpy()
    assert abs(float(axis @ truth.pipe.axis)) > np.cos(np.radians(1.0)), seen


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "index"), [(0, 57), (0, 87), (1, 5), (1, 56)])
def test_wide_stereo_pipes_near_the_jaw_s_limit_are_grasped(seed: int, index: int):
    """The campaigns' 80-84 mm pipes seen by stereo at ~1 m: the matcher widens the outline (radius +0.7 to +3.6
    mm), which put the fitted diameter over the 85 mm that the 90 mm jaw takes with its 5 mm clearance, and, once
    planned, put the axis 5-8 mm off along the approach, where the wrist (0.05 m behind the tool point) met the
    true pipe. Refused only when even the narrowest diameter within the fit's radius doubt is too wide, and with the
    tool point short of the axis so that palm and finger tips have equal room, each mission is grasped."""
    from services.app.campaign.campaign import one_mission

    run = one_mission(seed, index, keep_clouds=False)
    assert run.mission.camera == "stereo" and run.truth.pipe is not None
    assert run.truth.pipe.radius > 0.040
    assert run.outcome == "grasped", run.reason
    fitted = run.steps.candidates[-1].pipe
    assert fitted.radius_doubt > 0 and abs(fitted.radius - run.truth.pipe.radius) <= fitted.radius_doubt


@pytest.mark.slow
def test_a_pipe_little_longer_than_two_grasps_separation_uses_its_whole_extent():
    """The campaign's seed 0 mission 10: a 1.26 m pipe seen 1.27 m long by stereo. The 5 cm station lattice
    stopped 3.5 cm short of the end margin at one end, so the candidates spanned 1.00 m where two arms need the
    1.00 m separation + 0.03 m margin; with a station at the margin at each end they span 1.07 m and it is
    grasped."""
    from services.app.campaign.campaign import one_mission

    run = one_mission(0, 10, keep_clouds=False)
    assert run.mission.camera == "stereo" and run.truth.pipe is not None and run.truth.pipe.length < 1.3
    assert run.outcome == "grasped", run.reason
    axial = run.steps.candidates[-1].arrays().axial
    assert axial.max() - axial.min() >= run.steps.candidates[-1].pipe.length - 2 * PlannerConfig().end_margin - 0.002


def test_perception_weighs_a_stereo_cluster_s_radius_by_its_outline_as_the_planner_does():
    """The clean tank's stereo frame 1 m from the pipe (seed 9): the ray fit of the pipe's cluster is 58.8 mm for the
    true 37.5 (the matcher's flattened relief), outside the 22-50 mm prior, and perception refused it and took a
    strip of the bar (no plan). Beyond the range where a matcher's relief says more than its outline (0.48 m on
    the 12 cm rig), perception now checks the centred silhouette's radius against the prior, as the planner takes
    it; the pipe is found and planned within its doubt."""
    sc, pc = perceive_clean_stereo_frame(1.0, seed=9)
    assert pc.found, pc.reason[:300]
    note = next(s.note for s in pc.stages if s.name == "shape")
    m = re.match(r"pipe #\d+ \(\d+ pts, cylinder r ([\d.]+) mm", note)
    assert m and float(m.group(1)) > 50.0, note[:200]  # its depth radius alone is outside the prior
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
    assert res.candidates, res.pipe.note
    assert abs(res.pipe.radius - sc.pipe.outer_diameter / 2) <= res.pipe.radius_doubt, 1000 * res.pipe.radius
