"""Perception core: ground-truth accuracy on the simulated tank, bad inputs, stages, config, files, CLI."""

from __future__ import annotations

import argparse
import colorsys
import json
import re
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst
from hypothesis.extra import numpy as hnp

from agents.camera import Frame, camera_cloud_message, render_scenario
from agents.scene import SCENARIOS, Label, camera_pose
from schemas.geometry import Pose, Vector3
from schemas.messages import CameraCloud
from services.perception import stages as st
from services.perception.cloud_io import load_cloud_file, save_cloud_file
from services.perception.config import PLANE_ONLY, ColourConfig, PerceptionConfig, PlanesConfig, load_config
from services.perception.errors import CloudFileError, MalformedCloudError, PerceptionConfigError
from services.perception.pipeline import SelectionMemo, perceive_clouds, precision_recall, segment


@cache
def frame(name: str, seed: int = 0, resolution: str = "640x480") -> Frame:
    return render_scenario(name, resolution, seed=seed)


def flat(f: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return f.xyz.reshape(-1, 3), f.rgb.reshape(-1, 3), f.label.reshape(-1)


def evaluate(name: str, config: PerceptionConfig | None = None, seed: int = 0) -> tuple[float, float, bool]:
    f = frame(name, seed)
    label = f.label.reshape(-1)
    r = segment(f.xyz, f.rgb, config)  # organised (H, W, 3): thinned on the image grid
    p, rc = precision_recall(r.indices, label == Label.PIPE)
    return p, rc, r.found


# ------------------------------------------------------------------------------------ accuracy (ground truth)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["clean", "turbid", "marine_snow", "occluded", "clutter"])
@pytest.mark.parametrize("colour", [True, False], ids=["rgb", "xyz"])
def test_pipe_precision_and_recall_targets(name: str, colour: bool):
    f = frame(name, 1)
    r = segment(f.xyz, f.rgb if colour else None)
    p, rc = precision_recall(r.indices, f.label.reshape(-1) == Label.PIPE)
    assert r.found
    assert p >= 0.99, f"{name}: precision {p:.4f}"
    assert rc >= 0.95, f"{name}: recall {rc:.4f}"


def test_clusters_that_cannot_outscore_the_pipe_are_left_unjudged():
    # a cluster's score is at most its points x its colour factor: once the pipe scores above every bound
    # left, the smaller clusters are not fitted (each fit costs ~30 ms), and the note says how many
    f = frame("clean")
    r = segment(f.xyz, f.rgb)
    p, rc = precision_recall(r.indices, f.label.reshape(-1) == Label.PIPE)
    assert r.found and p >= 0.99 and rc >= 0.95
    shape = next(s for s in r.stages if s.name == "shape")
    clusters = int(next(s for s in r.stages if s.name == "cluster").note.split()[0])
    skipped = re.search(r"; (\d+) smaller not judged \(score at most (\d+)\)", shape.note)
    score = float(re.search(r"^pipe #\d+ \([^)]*\): score (\d+)", shape.note).group(1))
    assert skipped is not None and 0 < int(skipped.group(1)) < clusters
    assert float(skipped.group(2)) <= score


@pytest.mark.slow
def test_far_pipe_is_found():
    p, _, found = evaluate("far", seed=1)
    assert found and p >= 0.99, f"far: precision {p:.4f}"


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known weak: at 4 m (depth sigma ~3 cm) the pipe splits into pieces")
def test_far_pipe_recall():
    _, r, _ = evaluate("far", seed=1)
    assert r >= 0.9, f"far: recall {r:.4f}"


@pytest.mark.slow
def test_same_pipe_with_and_without_colour():
    f = frame("clutter", 0)
    a, b = segment(f.xyz, f.rgb), segment(f.xyz, None)
    assert a.found and b.found
    overlap = np.intersect1d(a.indices, b.indices).size / max(a.indices.size, b.indices.size)
    assert overlap > 0.98


@pytest.mark.slow
def test_occluded_pipe_pieces_are_merged():
    f = frame("occluded")
    r = segment(f.xyz, f.rgb)
    shape = next(s for s in r.stages if s.name == "shape")
    assert "from 2 piece(s)" in shape.note
    along = r.points @ np.linalg.svd(r.points - r.points.mean(0), full_matrices=False)[2][0]
    assert np.ptp(along) > 2.0  # both sides of the post, not just one piece


@pytest.mark.slow
def test_without_the_pipe_the_red_clutter_pipe_is_the_only_cylinder():
    """Colour lowers the red pipe's score but cannot refuse a cylinder of the expected size on its own."""
    f = frame("no_pipe")
    r = segment(f.xyz, f.rgb)
    labels = f.label.reshape(-1)[r.indices]
    assert r.found and (labels == Label.OTHER_PIPE).mean() > 0.95
    shape = next(s for s in r.stages if s.name == "shape")
    assert "box" in shape.note or "sphere" in shape.note or "plane" in shape.note  # the box and float: refused


def test_nothing_of_the_expected_size_is_not_found_with_the_numbers():
    from dataclasses import replace

    sc = replace(SCENARIOS["no_pipe"], name="empty", clutter=False, pipe=None)
    f = render_scenario(sc)
    r = segment(f.xyz, f.rgb)
    assert not r.found and r.indices.size == 0
    assert "radius" in r.reason and "mm" in r.reason  # the bar and ropes: too thin, with their radii


def test_thesis_rgb_box_matches_none_of_the_attenuated_yellow_and_geometry_still_finds_it():
    f = frame("clean")
    r = segment(f.xyz, f.rgb, PerceptionConfig(colour=ColourConfig(mode="rgb")))
    colour = next(s for s in r.stages if s.name == "colour")
    assert colour.note.startswith("rgb: 0 of ")
    assert r.found


def test_plane_only_pipeline_keeps_the_background():
    """Thesis 4.2.1: plane segmentation alone fails under water (several planes, water particles)."""
    f = frame("marine_snow")
    label = f.label.reshape(-1)
    r = segment(f.xyz, None, PLANE_ONLY)
    p, _ = precision_recall(r.indices, label == Label.PIPE)
    kept = np.bincount(label[r.indices], minlength=11)
    assert p < 0.3
    assert kept[Label.WALL] + kept[Label.FLOOR] + kept[Label.SURFACE] > 0 and kept[Label.SNOW] > 0


def test_shape_only_path_finds_the_pipe_without_colours():
    """No rgb: background planes removed (RANSAC), clusters, the cylinder of the expected size, off its bar."""
    f = frame("clean")
    r = segment(f.xyz, None)
    p, rc = precision_recall(r.indices, f.label.reshape(-1) == Label.PIPE)
    assert r.found and p >= 0.99 and rc >= 0.95
    assert any("judged by shape alone" in w for w in r.warnings)
    assert [s.name for s in r.stages][2:4] == ["voxel", "planes"]


# ------------------------------------------------------------------------------------------------ bad input


def good() -> tuple[np.ndarray, np.ndarray]:
    xyz, rgb, _ = flat(frame("clean"))
    return xyz, rgb


def test_empty_cloud():
    r = segment(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    assert not r.found and "empty" in r.reason
    assert segment(*good()).found  # a good frame after a bad one


def test_all_nan_cloud():
    xyz = np.full((307200, 3), np.nan, np.float32)
    r = segment(xyz, np.zeros((307200, 3), np.uint8))
    assert not r.found and r.reason == "0 of 307200 points are finite (the cloud is all NaN/inf)"
    assert segment(*good()).found


@pytest.mark.parametrize(
    ("xyz", "rgb", "match"),
    [
        (np.zeros((10, 2)), None, r"\(N, 3\)"),
        (np.zeros((10, 3, 2)), None, r"\(N, 3\)"),
        (np.zeros((10, 3)), np.zeros((9, 3), np.uint8), r"rgb must be \(10, 3\)"),
        (np.zeros((10, 3)), np.zeros((10, 4), np.uint8), r"rgb must be \(10, 3\)"),
        (np.array([["a", "b", "c"]]), None, "numeric"),
    ],
)
def test_malformed_arrays_raise(xyz, rgb, match):
    with pytest.raises(MalformedCloudError, match=match):
        segment(xyz, rgb)
    assert segment(*good()).found


@pytest.mark.slow
def test_huge_cloud_is_subsampled_with_a_warning():
    xyz, rgb = good()
    big_xyz, big_rgb = np.tile(xyz, (33, 1)), np.tile(rgb, (33, 1))  # 10.1 M points
    r = segment(big_xyz, big_rgb)
    assert r.found
    assert any("exceed guard.max_points 2000000" in w for w in r.warnings)
    assert r.indices.max() < big_xyz.shape[0]
    refuse = PerceptionConfig.model_validate({"guard": {"oversize": "reject"}})
    r = segment(big_xyz, big_rgb, refuse)
    assert not r.found and "refused" in r.reason
    assert segment(xyz, rgb, refuse).found


def test_cloud_in_millimetres_is_named():
    xyz, rgb = good()
    r = segment(xyz * 1000.0, rgb)
    assert not r.found and "millimetres" in r.reason and r.warnings
    assert segment(xyz, rgb).found


def test_float_colours_in_unit_range_are_accepted():
    xyz, rgb = good()
    r = segment(xyz, rgb.astype(np.float64) / 255.0)
    assert r.found and r.colors is not None and r.colors.dtype == np.uint8


# ------------------------------------------------------------------------------------------ fusion (messages)


def cloud(name: str, vehicle: str, T: np.ndarray | None = None, stamp: int = 1) -> CameraCloud:
    f = render_scenario(name, seed=2, T_world_camera=T)
    return camera_cloud_message(f, vehicle, f.T_world_camera, f.intrinsics, stamp=stamp, seq=0)


@pytest.mark.slow
def test_two_vehicle_clouds_fuse_in_world():
    beta_pose = camera_pose((2.0, -2.3, 1.0), yaw=np.pi / 2, pitch=np.deg2rad(20))  # from the west, looking east
    clouds = [cloud("clean", "alpha", stamp=5), cloud("clean", "beta", beta_pose, stamp=7)]
    pc = perceive_clouds(clouds)
    assert pc.found and pc.sources == ("alpha", "beta") and pc.source_stamps == (5, 7) and pc.stamp == 7
    p = pc.points.xyz()
    pipe = SCENARIOS["clean"].pipe
    radial = np.linalg.norm((p - np.asarray(pipe.center))[:, [0, 2]], axis=1)
    assert abs(np.median(radial) - pipe.outer_diameter / 2) < 0.01
    alone = perceive_clouds(clouds[:1]).points.count
    assert p.shape[0] > alone * 1.1
    assert {"alpha:range", "beta:range", "colour", "shape"} <= {s.name for s in pc.stages}
    origins = pc.ray_origins()
    assert origins is not None
    seen = np.unique(np.round(origins, 3), axis=0)
    assert np.allclose(seen, [[0.0, 0.0, 1.0], [2.0, -2.3, 1.0]])


@pytest.mark.slow
def test_a_remembered_cloud_is_not_filtered_again_and_gives_the_same_pipe():
    beta_pose = camera_pose((2.0, -2.3, 1.0), yaw=np.pi / 2, pitch=np.deg2rad(20))
    alpha, beta = cloud("clean", "alpha", stamp=5), cloud("clean", "beta", beta_pose, stamp=7)
    memo = SelectionMemo()
    detect = PerceptionConfig.model_validate({"shape": {"redetect_seconds": 0}})  # no tracking: same work
    first = perceive_clouds([alpha, beta], detect, memo=memo)
    beta_next = beta.model_copy(update={"stamp": 9, "seq": 1})  # a new frame of beta, alpha's is unchanged
    again = perceive_clouds([alpha, beta_next], detect, memo=memo)
    cold = perceive_clouds([alpha, beta_next], detect)
    assert memo.reused == 1
    assert np.array_equal(again.points.xyz(), cold.points.xyz()) and again.points.count == first.points.count
    reused = [s for s in again.stages if s.name.startswith("alpha:")]
    assert reused and all(s.seconds == 0.0 and "reused" in s.note for s in reused)
    assert all("reused" not in s.note for s in again.stages if s.name.startswith("beta:"))
    moved = alpha.model_copy(update={"T_world_camera": Pose.of_matrix(beta_pose)})  # same stamp, other pose
    perceive_clouds([moved, beta_next], detect, memo=memo)
    assert memo.reused == 2  # beta_next reused, the moved alpha filtered again


@pytest.mark.slow
def test_a_stream_tracks_the_pipe_and_detects_again_when_it_is_gone():
    from dataclasses import replace

    memo = SelectionMemo()
    first = perceive_clouds([cloud("clean", "alpha", stamp=1)], memo=memo)
    f2 = frame("clean", 7)
    tracked = perceive_clouds([camera_cloud_message(f2, "alpha", f2.T_world_camera, f2.intrinsics, 2, 1)], memo=memo)
    cold = perceive_clouds([camera_cloud_message(f2, "alpha", f2.T_world_camera, f2.intrinsics, 2, 1)])
    assert first.found and tracked.found and memo.tracked == 1
    assert any(s.name == "track" and s.note.startswith("tracked") for s in tracked.stages)
    a, b = tracked.points.xyz(), cold.points.xyz()
    common = np.intersect1d(a.view([("", a.dtype)] * 3), b.view([("", b.dtype)] * 3)).size
    assert common >= 0.98 * max(a.shape[0], b.shape[0])
    empty = render_scenario(replace(SCENARIOS["no_pipe"], name="empty", clutter=False, pipe=None))
    gone = perceive_clouds([camera_cloud_message(empty, "alpha", empty.T_world_camera, empty.intrinsics, 3, 2)],
                           memo=memo)  # fmt: skip
    assert not gone.found and memo.track is None
    assert any(s.name == "track" and s.note.startswith("lost") for s in gone.stages)


@pytest.mark.slow
def test_a_stream_keeps_tracking_when_one_of_the_detecting_vehicles_falls_silent():
    """Detected in alpha's and beta's clouds: a frame that holds only one of them (the other's cloud went
    stale) is tracked, not detected again in full; a vehicle that was not in the detection is detected."""
    beta_pose = camera_pose((2.0, -2.3, 1.0), yaw=np.pi / 2, pitch=np.deg2rad(20))
    memo = SelectionMemo()
    both = perceive_clouds([cloud("clean", "alpha", stamp=1), cloud("clean", "beta", beta_pose, stamp=2)], memo=memo)
    assert both.found and memo.track_sources == ("alpha", "beta")
    alone = perceive_clouds([cloud("clean", "alpha", stamp=3)], memo=memo)
    assert alone.found and memo.tracked == 1 and any(s.name == "track" for s in alone.stages)
    assert alone.sources == ("alpha",)
    beta_alone = perceive_clouds([cloud("clean", "beta", beta_pose, stamp=4)], memo=memo)
    assert beta_alone.found and memo.tracked == 2
    gamma = perceive_clouds([cloud("clean", "gamma", beta_pose, stamp=5)], memo=memo)
    assert gamma.found and memo.tracked == 2 and not any(s.name == "track" for s in gamma.stages)


@pytest.mark.slow
def test_a_cloud_fused_again_while_tracking_reuses_its_points_near_the_pipe():
    """Alpha's new frame fused with beta's unchanged one: beta's points near the pipe are taken from its last
    frame, and the pipe is the one a fresh tracker finds from the same clouds."""
    beta_pose = camera_pose((2.0, -2.3, 1.0), yaw=np.pi / 2, pitch=np.deg2rad(20))
    beta = cloud("clean", "beta", beta_pose, stamp=2)
    memo = SelectionMemo()
    perceive_clouds([cloud("clean", "alpha", stamp=1), beta], memo=memo)
    f2, f3 = frame("clean", 7), frame("clean", 8)
    alpha2 = camera_cloud_message(f2, "alpha", f2.T_world_camera, f2.intrinsics, 3, 1)
    alpha3 = camera_cloud_message(f3, "alpha", f3.T_world_camera, f3.intrinsics, 4, 2)
    perceive_clouds([alpha2, beta], memo=memo)  # the first tracked frame takes each cloud's box points
    second = perceive_clouds([alpha3, beta], memo=memo)
    box = next(s for s in second.stages if s.name == "track box")
    assert "1 cloud(s) as in their last frame" in box.note and memo.tracked == 2
    fresh = SelectionMemo()
    perceive_clouds([cloud("clean", "alpha", stamp=1), beta], memo=fresh)
    perceive_clouds([alpha2, beta], memo=fresh)
    fresh.near.pop("beta")  # beta's box points taken afresh
    again = perceive_clouds([alpha3, beta], memo=fresh)
    assert fresh.tracked == 2 and np.array_equal(again.points.xyz(), second.points.xyz())


@pytest.mark.slow
def test_a_tracked_pipe_grows_to_the_band_it_finds_past_its_ends():
    """A pipe known shorter than what is in view (it came into view since the detection) is followed: its
    extent grows to the band's points past its ends, 0.3 m per frame at most (the track box)."""
    memo = SelectionMemo()
    perceive_clouds([cloud("clean", "alpha", stamp=1)], memo=memo)
    assert memo.track is not None
    full = memo.track.ends
    c, d = memo.track.axis_point.to_numpy(), memo.track.axis_direction.to_numpy()
    t0, t1 = sorted(float((e.to_numpy() - c) @ d) for e in full)
    short = (Vector3.of(c + (t0 + 0.2) * d), Vector3.of(c + (t1 - 0.2) * d))
    memo.track = memo.track.model_copy(update={"ends": short})
    f2 = frame("clean", 7)
    perceive_clouds([camera_cloud_message(f2, "alpha", f2.T_world_camera, f2.intrinsics, 2, 1)], memo=memo)
    assert memo.tracked == 1
    c2, d2 = memo.track.axis_point.to_numpy(), memo.track.axis_direction.to_numpy()
    u0, u1 = sorted(float((e.to_numpy() - c2) @ d2) for e in memo.track.ends)
    assert (u1 - u0) > (t1 - t0) - 0.4 + 0.3  # grew by most of the 0.4 m cut
    assert (u1 - u0) < (t1 - t0) + 0.05  # and not past what is there


@pytest.mark.slow
def test_a_stream_detects_again_when_its_stamps_pass_the_period():
    """Tracking lasts ``redetect_seconds`` of the clouds' own stamps (so a replay decides as the mission did);
    a later frame, or one stamped before the detection (a new stream), is detected in full."""
    memo = SelectionMemo()
    cfg = PerceptionConfig.model_validate({"shape": {"redetect_seconds": 3.0}})
    s = 10**9
    perceive_clouds([cloud("clean", "alpha", stamp=100 * s)], cfg, memo)
    perceive_clouds([cloud("clean", "alpha", stamp=102 * s)], cfg, memo)
    assert memo.tracked == 1
    late = perceive_clouds([cloud("clean", "alpha", stamp=104 * s)], cfg, memo)
    assert memo.tracked == 1 and late.found and not any(st.name == "track" for st in late.stages)
    assert memo.detected_stamp == 104 * s
    earlier = perceive_clouds([cloud("clean", "alpha", stamp=50 * s)], cfg, memo)
    assert memo.tracked == 1 and earlier.found and memo.detected_stamp == 50 * s


@pytest.mark.slow
def test_bad_cloud_next_to_a_good_one_is_reported_not_fatal():
    good_msg = cloud("clean", "alpha")
    n = good_msg.intrinsics.width * good_msg.intrinsics.height
    from schemas.arrays import PackedPoints

    nan_msg = good_msg.model_copy(
        update={
            "vehicle": "beta",
            "points": PackedPoints.from_xyz_rgb(np.full((n, 3), np.nan), np.zeros((n, 3))),
        }
    )
    pc = perceive_clouds([nan_msg, good_msg])
    assert pc.found and any("beta: 0 of 307200 points are finite" in w for w in pc.warnings)
    pc = perceive_clouds([nan_msg])
    assert not pc.found and "beta: 0 of 307200" in pc.reason


def test_no_clouds_and_wrong_types():
    pc = perceive_clouds([])
    assert not pc.found and pc.reason == "no camera clouds to fuse" and pc.points.count == 0
    with pytest.raises(MalformedCloudError, match="CameraCloud"):
        perceive_clouds([np.zeros((3, 3))])  # type: ignore[list-item]


def test_no_pipe_cloud_message():
    from dataclasses import replace

    sc = replace(SCENARIOS["no_pipe"], name="empty", clutter=False, pipe=None)
    f = render_scenario(sc)
    msg = camera_cloud_message(f, "alpha", f.T_world_camera, f.intrinsics, stamp=1, seq=0)
    pc = perceive_clouds([msg])
    assert not pc.found and "none is the pipe" in pc.reason


# ---------------------------------------------------------------------------------------------------- stages


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.uint8, (64, 3)))
def test_hsv_matches_colorsys(rgb):
    hue, sat, val = st.hsv(rgb)
    for i, (r, g, b) in enumerate(rgb.astype(float) / 255.0):
        h, s, v = colorsys.rgb_to_hsv(r, g, b)
        assert val[i] == pytest.approx(v, abs=1e-6) and sat[i] == pytest.approx(s, abs=1e-5)
        if s > 0:
            assert min(abs(hue[i] - 360 * h), 360 - abs(hue[i] - 360 * h)) < 1e-3


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(np.uint8, (300, 3)),
    hst.floats(0, 360),
    hst.floats(0, 360),
    hst.floats(0, 1),
    hst.floats(0, 1),
)
def test_hsv_mask_with_its_channel_pretest_equals_the_plain_window(rgb, h0, h1, s0, v0):
    cfg = ColourConfig(hue_min=h0, hue_max=h1, sat_min=s0, val_min=v0)
    hue, sat, val = st.hsv(rgb)
    inside = (hue >= h0) & (hue <= h1) if h0 <= h1 else (hue >= h0) | (hue <= h1)
    expect = inside & (sat >= s0) & (sat > 0) & (val >= v0)
    assert np.array_equal(st.colour_mask(rgb, cfg), expect)
    where = np.arange(300) % 3 == 0
    assert np.array_equal(st.colour_mask(rgb, cfg, where=where), expect & where)


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.uint8, (200, 3)))
def test_rgb_box_mask_is_the_thesis_inequality(rgb):
    m = st.colour_mask(rgb, ColourConfig(mode="rgb"))
    expect = np.all((rgb >= [192, 192, 0]) & (rgb <= [255, 255, 64]), axis=1)
    assert np.array_equal(m, expect)


@settings(max_examples=30, deadline=None)
@given(
    hnp.arrays(np.float64, (300, 3), elements=hst.floats(-5, 5)),
    hst.floats(0.01, 1.0),
)
def test_voxel_grid_centroids_lie_in_their_voxels(xyz, size):
    g = st.voxel_grid(xyz, size)
    assert g.counts.sum() == xyz.shape[0]
    keys = np.floor(xyz / size)
    ckeys = np.floor(g.centroids / size)
    assert np.array_equal(ckeys[g.inverse], keys) or np.allclose(g.centroids[g.inverse], xyz, atol=size * 1.0001)
    for v in range(0, g.centroids.shape[0], max(1, g.centroids.shape[0] // 10)):
        assert np.allclose(xyz[g.inverse == v].mean(0), g.centroids[v])


def test_voxel_grid_survives_a_huge_extent():
    pts = np.array([[0.0, 0, 0], [1e6, 1e6, 1e6], [0.001, 0, 0], [1e6, 1e6, 1e6 + 0.001]])
    g = st.voxel_grid(pts, 0.01)  # 1e8 voxels per axis: more than one int64 key can hold
    assert g.counts.tolist() == [2, 2] and g.inverse.tolist() == [0, 1, 0, 1]


def test_ransac_recovers_a_noisy_plane():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-1, 1, (3000, 2))
    n = np.array([0.2, -0.3, 0.93])
    n /= np.linalg.norm(n)
    a = np.cross(n, [1, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    pts = uv[:, :1] * a + uv[:, 1:] * b + n * (0.5 + rng.normal(0, 0.005, (3000, 1)))
    pts = np.vstack([pts, rng.uniform(-1, 1, (1000, 3))])
    plane = st.ransac_plane(pts, PlanesConfig(distance=0.02), rng)
    assert plane is not None and abs(abs(plane.normal @ n) - 1) < 1e-3
    assert abs(abs(plane.d) - 0.5) < 0.01 and plane.inliers.size >= 2900 and min(plane.extents) > 1.5


def test_clusters_are_split_by_the_tolerance():
    rng = np.random.default_rng(0)
    blob = rng.normal(0, 0.01, (200, 3))
    pts = np.vstack([blob, blob + np.array([1.0, 0, 0]), blob[:50] + np.array([0, 2.0, 0])])
    labels = st.euclidean_clusters(pts, 0.05)
    assert np.bincount(labels).tolist() == [200, 200, 50]


# ------------------------------------------------------------------------------------------- config and files


def test_config_defaults_and_files(tmp_path):
    cfg = PerceptionConfig()
    assert cfg.colour.mode == "hsv" and cfg.colour.rgb_min == (192, 192, 0)
    with pytest.raises(ValueError, match="frozen"):
        cfg.seed = 3  # type: ignore[misc]
    (tmp_path / "p.toml").write_text('[colour]\nmode = "rgb"\n[voxel]\nsize = 0.01\n')
    assert load_config(tmp_path / "p.toml").colour.mode == "rgb"
    (tmp_path / "p.json").write_text(json.dumps(cfg.model_dump()))
    assert load_config(tmp_path / "p.json") == cfg
    (tmp_path / "bad.toml").write_text("[colour]\nmodee = 'rgb'\n")
    with pytest.raises(PerceptionConfigError, match="modee"):
        load_config(tmp_path / "bad.toml")
    with pytest.raises(PerceptionConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_cad_mesh_is_poisson_sampled_and_found(tmp_path):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=0.0375, height=2.5, resolution=64)
    mesh.compute_triangle_normals()  # the STL writer needs them
    o3d.io.write_triangle_mesh(str(tmp_path / "pipe.stl"), mesh)
    xyz, rgb = load_cloud_file(tmp_path / "pipe.stl", mesh_points=4000)
    assert xyz.shape == (4000, 3) and rgb is None
    side = np.abs(xyz[:, 2]) < 1.2
    np.testing.assert_allclose(np.linalg.norm(xyz[side, :2], axis=1), 0.0375, atol=2e-3)
    cfg = PerceptionConfig.model_validate({"range": {"enabled": False}})
    assert segment(xyz, None, cfg).found


def test_cloud_files_round_trip_and_errors(tmp_path):
    xyz, rgb = good()
    save_cloud_file(tmp_path / "f.ply", np.nan_to_num(xyz[:1000]), rgb[:1000])
    back, back_rgb = load_cloud_file(tmp_path / "f.ply")
    np.testing.assert_allclose(back, np.nan_to_num(xyz[:1000]), atol=1e-6)
    assert back_rgb is not None and np.array_equal(back_rgb, rgb[:1000])
    with pytest.raises(CloudFileError, match="no such file"):
        load_cloud_file(tmp_path / "nope.pcd")
    (tmp_path / "x.las").write_text("")
    with pytest.raises(CloudFileError, match="unknown suffix"):
        load_cloud_file(tmp_path / "x.las")


@pytest.mark.slow
def test_perceive_cli_on_a_simulated_frame(tmp_path, capsys):
    from agents import simulate_cli
    from services.perception import cli

    sim = argparse.ArgumentParser()
    simulate_cli.add_arguments(sim)
    assert simulate_cli.run(sim.parse_args(["occluded", "--out", str(tmp_path / "f.pcd")])) == 0
    per = argparse.ArgumentParser()
    cli.add_arguments(per)
    capsys.readouterr()
    rc = cli.run(per.parse_args([str(tmp_path / "f.pcd"), "--json", "--out", str(tmp_path / "pipe.pcd")]))
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and doc["found"] and doc["pipe_points"] > 5000 and (tmp_path / "pipe.pcd").is_file()
    assert [s["name"] for s in doc["stages"]][:3] == ["finite", "range", "colour"]
    assert simulate_cli.run(sim.parse_args(["no_pipe", "--out", str(tmp_path / "n.pcd")])) == 0
    assert cli.run(per.parse_args([str(tmp_path / "n.pcd"), "--expect-radius", "0.2:0.3"])) == 1
    assert "no pipe: " in capsys.readouterr().out
    assert cli.run(per.parse_args([str(tmp_path / "missing.pcd")])) == 2


def test_an_organised_pcd_keeps_its_image_size_and_an_unorganised_one_has_none(tmp_path):
    """The header's WIDTH x HEIGHT reaches segment() as the image it is (the thinning on its pixel grid, as for
    a camera on the bus); a cloud of valid points only, or one whose rows do not fill the image, has none."""
    from agents.simulate_cli import write_pcd
    from services.perception.cloud_io import load_scan, pcd_image_size

    xyz = np.random.default_rng(0).uniform(0.5, 1.5, (12, 3)).astype(np.float32)
    rgb = np.zeros((12, 3), np.uint8)
    write_pcd(tmp_path / "image.pcd", xyz, rgb, 4, 3)
    write_pcd(tmp_path / "flat.pcd", xyz, rgb, 12, 1)
    assert pcd_image_size(tmp_path / "image.pcd") == (3, 4)
    assert pcd_image_size(tmp_path / "flat.pcd") is None
    scan = load_scan(tmp_path / "image.pcd")
    assert scan.organised == (3, 4) and "organised 4x3" in scan.notes
    assert load_scan(tmp_path / "flat.pcd").organised is None


@pytest.mark.slow
def test_an_unorganised_camera_cloud_is_laid_out_as_its_image_again(tmp_path):
    """A rendered frame written with its holes dropped (one row of valid points, as many exporters write a
    camera's cloud) is read back as the image it came from, each point at its pixel (up to the first row and
    column with a point); a cloud whose rays are on no pixel grid (random, or turned into a map frame) is not."""
    from agents import simulate_cli
    from agents.camera import render_scenario
    from services.perception.cloud_io import camera_image, load_scan

    sim = argparse.ArgumentParser()
    simulate_cli.add_arguments(sim)
    assert simulate_cli.run(sim.parse_args(["clean", "--out", str(tmp_path / "f.pcd"), "--drop-nan"])) == 0
    scan = load_scan(tmp_path / "f.pcd")
    f = render_scenario("clean", "640x480", seed=0)
    valid = np.flatnonzero(f.valid.reshape(-1))
    rows, cols = np.divmod(valid, 640)
    h, w = int(rows.max() - rows.min()) + 1, int(cols.max() - cols.min()) + 1
    assert scan.organised == (h, w), scan.notes
    assert any("laid out as that" in n for n in scan.notes)
    at = (rows - rows.min()) * w + (cols - cols.min())
    np.testing.assert_array_equal(scan.xyz[at], f.xyz.reshape(-1, 3)[valid])
    assert int(np.isfinite(scan.xyz[:, 2]).sum()) == valid.size

    rng = np.random.default_rng(0)
    assert camera_image(rng.uniform(0.5, 2.0, (5000, 3))) is None
    turned = f.xyz.reshape(-1, 3)[valid] @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T
    assert camera_image(turned + np.array([0.0, 0.0, 3.0])) is None


def test_a_colour_matched_planar_patch_is_refused_with_its_numbers():
    """A yellow board 4 cm above a beige table: the colour matches, the geometry says plane."""
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.6, 0.6, 60000), rng.uniform(-0.4, 0.4, 60000), np.full(60000, 1.0)]
    strip = np.c_[rng.uniform(-0.4, 0.4, 8000), rng.uniform(-0.06, 0.06, 8000), np.full(8000, 0.96)]
    xyz = np.vstack([table, strip]) + rng.normal(0, 0.001, (68000, 3))
    rgb = np.vstack([np.tile([200, 180, 120], (60000, 1)), np.tile([230, 200, 30], (8000, 1))]).astype(np.uint8)
    r = segment(xyz, rgb, PerceptionConfig().with_priors(radius=(0.02, 0.06), length=(0.2, 2.0)))
    assert not r.found
    assert "plane" in r.reason or "arc" in r.reason or "narrower" in r.reason, r.reason


def test_without_sensor_positions_a_planes_band_is_measured_where_it_lies():
    """A table thin at one end and noisy at the other, in a frame with no sensor to scale its band by range: the
    band is the thin end's there and the noisy end's there, not one figure for both."""
    from services.perception.detect import _background

    rng = np.random.default_rng(0)
    n = 20_000
    x, y = rng.uniform(0.0, 3.0, n), rng.uniform(0.0, 1.5, n)
    z = rng.normal(0.0, np.where(x < 1.0, 0.002, 0.03))
    p = np.column_stack([x, y, z])
    bg = _background(np.array([0.0, 0.0, 1.0]), 0.0, z, None, p, PerceptionConfig())
    near, far = bg.band(np.array([[0.3, 0.7, 0.0]]), None)[0], bg.band(np.array([[2.7, 0.7, 0.0]]), None)[0]
    assert near < 0.012 < 0.06 < far  # 3 sigma of each end's own noise: 6 mm and 90 mm
    assert bg.width > near  # the whole plane's one figure, which the near end would have taken


def test_a_stereo_baseline_is_refused_when_not_positive_or_without_the_sensor_at_the_origin():
    xyz = np.random.default_rng(0).uniform(0.5, 1.5, (100, 3))
    with pytest.raises(MalformedCloudError, match="must be positive"):
        segment(xyz, None, sensor_frame=True, stereo_baseline=0.0)
    with pytest.raises(MalformedCloudError, match="needs the cloud in its camera's frame"):
        segment(xyz, None, sensor_frame=False, stereo_baseline=0.12)
