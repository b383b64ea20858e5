"""Grasp candidates: pose conventions, surface accuracy against ground truth, reach window, jaw limit, ids,
the plan() contract on bad input, and the ``plan`` CLI (including ``--segment`` on a simulated table scan)."""

from __future__ import annotations

import argparse
import json
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from schemas.candidates import Candidate, CandidateArrays, PackedCandidates
from schemas.codec import decode, encode
from schemas.messages import GraspCandidates, ShapeKind
from services.planner import PlannerConfig, PointArrayError, candidate_set, fit_pipe, generate_candidates, plan
from services.planner import cli as plan_cli
from services.planner.candidates import (
    END_OFFSET,
    ID_OFFSET,
    contact_points,
    grasp_depth,
    reference_frame,
    surface_projection,
)
from services.planner.fit import fit_detailed
from services.testing.scans import half_visible_pipe, table_scan, visible_box, write_organised_pcd

CONFIG = PlannerConfig()


def views(cands: GraspCandidates | CandidateArrays) -> list[Candidate]:
    a = cands.arrays() if isinstance(cands, GraspCandidates) else cands
    return [a.at(i) for i in range(len(a))]

WIDE_JAW = PlannerConfig(jaw_max_opening=0.2)  # lets the larger radii through to check their geometry


@pytest.fixture(scope="module")
def pipe_plan():
    truth = half_visible_pipe(0.04, 2.0, n_points=20000, seed=21)
    return truth, plan(truth.points, CONFIG, viewpoint=truth.camera)


def test_grasp_frame_follows_the_documented_convention(pipe_plan) -> None:
    _, res = pipe_plan
    d = res.pipe.axis_direction.to_numpy()
    c0 = res.pipe.ends[0].to_numpy()
    assert len(res.candidates) >= 200
    for cand in views(res):
        T = cand.T_frame_grasp.to_matrix()
        R, o = T[:3, :3], T[:3, 3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.allclose(R[:, 0], d, atol=1e-9)  # x parallel to the axis
        assert np.allclose(cand.approach, R[:, 2]) and np.allclose(cand.closing, R[:, 1])  # the view's columns
        w = o + grasp_depth(res.pipe, CONFIG) * R[:, 2] - c0  # the axis ahead of the origin, at ``axial``
        assert np.linalg.norm(w - (w @ d) * d) < 1e-9 and w @ d == pytest.approx(cand.axial)
        P = cand.T_frame_pregrasp.to_matrix()
        assert np.allclose(P[:3, 3], o - CONFIG.standoff * R[:, 2], atol=1e-9)
        assert np.allclose(P[:3, :3], R, atol=1e-9)
        assert cand.width == pytest.approx(2 * res.pipe.radius + CONFIG.jaw_clearance)
        for v in cand.scores().values():
            assert 0.0 <= v <= 1.0
        assert cand.support >= CONFIG.min_support


def test_stations_are_on_the_axial_lattice_and_clear_of_the_ends(pipe_plan) -> None:
    """Lattice stations every axial_spacing, plus one at end_margin from each end where the lattice stops short
    of it (on a millimetre lattice of its own): the stations use the whole extent, to the millimetre."""
    _, res = pipe_plan
    n_bins = round(360 / CONFIG.angle_step_deg)
    slot = res.arrays().ids // n_bins
    axial = res.arrays().axial
    lattice = slot <= 2 * ID_OFFSET  # end stations' slots lie above the lattice's
    on = np.unique(np.round(axial[lattice], 9))
    assert np.allclose(np.diff(on), CONFIG.axial_spacing)
    assert axial.min() >= CONFIG.end_margin - 1e-9 and axial.max() <= res.pipe.length - CONFIG.end_margin + 1e-9
    assert axial.min() < CONFIG.end_margin + 0.001 and axial.max() > res.pipe.length - CONFIG.end_margin - 0.001
    d = res.pipe.axis_direction.to_numpy()
    x0 = res.pipe.ends[0].to_numpy() @ d
    k = (on + x0) / CONFIG.axial_spacing  # lattice index of each station
    assert np.allclose(k, np.round(k), atol=1e-6)
    assert 1 <= np.unique(slot[~lattice]).size <= 2  # this pipe's lattice stops short at one end or both
    for c in views(res):  # the id names the station and the angle bin
        if c.id // n_bins <= 2 * ID_OFFSET:
            k_c = (c.axial + x0) / CONFIG.axial_spacing
            assert c.id // n_bins - ID_OFFSET == round(k_c)
            want = round(k_c) * CONFIG.axial_spacing
        else:
            mm = (c.axial + x0) / 0.001
            assert c.id // n_bins - END_OFFSET == round(mm) and abs(mm - round(mm)) < 1e-6
            want = round(mm) * 0.001
        assert np.allclose(c.T_frame_grasp.position.to_numpy() @ d, want, atol=1e-6)
    angles = np.unique(np.round(np.degrees(res.arrays().angle), 6))
    assert np.allclose(np.diff(angles) % CONFIG.angle_step_deg, 0, atol=1e-6)


def test_approaches_come_from_the_viewpoint_half_space(pipe_plan) -> None:
    truth, res = pipe_plan
    d = res.pipe.axis_direction.to_numpy()
    v = truth.camera - res.pipe.axis_point.to_numpy()
    v -= (v @ d) * d
    v /= np.linalg.norm(v)
    sides = -res.arrays().approach()
    assert (sides @ v >= -1e-9).all()  # gripper never on the far side
    assert (sides @ v).max() > 0.99  # and the window is centred on the camera side


def test_narrow_reach_window_and_up_default() -> None:
    truth = half_visible_pipe(0.035, 1.5, n_points=8000, seed=5, axis_direction=np.array([1.0, 0.2, 0.0]))
    cfg = PlannerConfig(reach_window_deg=60.0, min_support=0.0)
    pipe = fit_pipe(truth.points, cfg)
    cands = generate_candidates(truth.points, pipe, cfg)  # no viewpoint: the window faces 'up'
    up = np.array(cfg.up)
    sides = -cands.approach()
    d = pipe.axis_direction.to_numpy()
    up_perp = (up - (up @ d) * d) / np.linalg.norm(up - (up @ d) * d)
    assert (sides @ up_perp >= np.cos(np.radians(30)) - 1e-9).all()
    assert len({round(c, 9) for c in cands.angle.tolist()}) == 5  # -30, -15, 0, 15, 30 deg


@pytest.mark.parametrize("radius", [0.03, 0.04, 0.05, 0.06])
@pytest.mark.parametrize("length", [1.0, 3.0])
def test_every_candidate_touches_the_true_surface(radius: float, length: float) -> None:
    """Within 5 mm, defined as: for every candidate, its palm point (origin - R_fit z) and both finger contacts
    (origin +- R_fit y) lie within 5 mm of the true cylinder surface, the origin lies between the true ends,
    and the thesis' 30-NN projected surface point under the jaw lies within 5 mm of the true surface."""
    truth = half_visible_pipe(radius, length, n_points=20000, noise_sigma=0.003, outlier_share=0.05, seed=9)
    pipe, detail = fit_detailed(truth.points, WIDE_JAW)
    cands, note = candidate_set(truth.points, pipe, WIDE_JAW, truth.camera, detail)
    assert len(cands), note
    cp = contact_points(cands, pipe.radius, grasp_depth(pipe, WIDE_JAW))
    assert truth.surface_distance(cp.reshape(-1, 3)).max() <= 0.005
    origins = np.array(cands.grasp_xyz)
    s = (origins - truth.ends[0]) @ truth.axis_direction
    assert (s > 0).all() and (s < length).all()
    sides = -cands.approach()
    assert detail is not None
    on_axis = origins - grasp_depth(pipe, WIDE_JAW) * sides  # the tool points lie short of the axis
    projected, *_ = surface_projection(detail.tree, detail.pool, pipe, on_axis, sides, 30, 0.01)
    assert truth.surface_distance(projected).max() <= 0.005


def test_pipe_wider_than_the_jaw_gets_no_candidates_and_a_note() -> None:
    truth = half_visible_pipe(0.05, 1.5, n_points=8000, seed=3)
    res = plan(truth.points, CONFIG)
    assert res.pipe.shape == ShapeKind.CYLINDER
    assert res.candidates == PackedCandidates.empty()
    assert "exceeds the jaw's maximum opening 90.0 mm" in res.note
    m = re.search(r"pipe diameter ([0-9.]+) mm", res.note)
    assert m is not None and float(m.group(1)) == pytest.approx(100.0, abs=2.0)


def test_a_pipe_measured_over_the_jaw_s_limit_within_its_radius_doubt_is_planned_with_a_warning() -> None:
    """An 87 mm fit (+5 mm clearance = 92 mm, over the 90 mm jaw): with a 3 mm radius doubt it may be 81 mm, so it
    is planned, the note says why to watch it, and the width asked of the jaw is its widest; with 0.5 mm of doubt
    even 86 mm is too wide, and it is refused with the doubt named."""
    truth = half_visible_pipe(0.0435, 1.5, n_points=8000, seed=3)
    pipe, detail = fit_detailed(truth.points, CONFIG)
    assert pipe.shape == ShapeKind.CYLINDER and pipe.radius_doubt == 0.0  # no camera positions: not assessed
    assert 2 * pipe.radius + CONFIG.jaw_clearance > CONFIG.jaw_max_opening
    doubtful = pipe.model_copy(update={"radius_doubt": 0.003})
    cands, note = candidate_set(truth.points, doubtful, CONFIG, truth.camera, detail)
    assert len(cands) > 0 and "the jaw may not take this pipe" in note and "radius doubt (3.0 mm)" in note
    assert np.allclose(cands.width, CONFIG.jaw_max_opening)
    sure = pipe.model_copy(update={"radius_doubt": 0.0005})
    cands, note = candidate_set(truth.points, sure, CONFIG, truth.camera, detail)
    assert len(cands) == 0 and "radius doubt 0.5 mm taken off" in note and "exceeds the jaw's maximum opening" in note
    # measured wider than the open jaw itself, no doubt makes it a plan (a fit that unsure is no plan)
    wide = pipe.model_copy(update={"radius": 0.047, "radius_doubt": 0.02})
    cands, note = candidate_set(truth.points, wide, CONFIG, truth.camera, detail)
    assert len(cands) == 0 and "pipe diameter 94.0 mm exceeds the jaw's maximum opening 90.0 mm" in note


@pytest.mark.parametrize("radius", [0.02, 0.03, 0.042])
def test_the_tool_point_sits_where_palm_and_finger_tips_have_equal_room(radius: float) -> None:
    """The axis may sit from palm_distance - r behind the tool point (the pipe at the palm) to finger_reach ahead
    of it (the tips): on a pipe wide enough that the palm is nearer than the tips' reach the tool point stops
    short of the axis by half the difference, else it is on the axis; every candidate's origin is that far
    from the fitted axis, straight back along its approach."""
    truth = half_visible_pipe(radius, 1.5, n_points=8000, seed=4)
    pipe, detail = fit_detailed(truth.points, WIDE_JAW)
    cands, note = candidate_set(truth.points, pipe, WIDE_JAW, truth.camera, detail)
    assert len(cands), note
    depth = grasp_depth(pipe, WIDE_JAW)
    palm_room = WIDE_JAW.palm_distance - pipe.radius + depth  # the axis may come this much nearer
    tip_room = WIDE_JAW.finger_reach - depth  # or go this much further
    if WIDE_JAW.palm_distance - pipe.radius < WIDE_JAW.finger_reach:
        assert depth > 0 and palm_room == pytest.approx(tip_room)
    else:
        assert depth == 0.0 and palm_room >= tip_room
    c, d = pipe.axis_point.to_numpy(), pipe.axis_direction.to_numpy()
    w = cands.grasp_xyz - c
    off = w - np.outer(w @ d, d)
    assert np.allclose(np.linalg.norm(off, axis=1), depth, atol=1e-9)
    assert np.allclose(off + depth * cands.approach(), 0.0, atol=1e-9)


def test_ids_are_stable_across_scans_of_the_same_pipe() -> None:
    """Two scans (different noise, outliers, a slightly different visible extent) give the same id to the
    same station and angle."""
    a = half_visible_pipe(0.04, 2.0, n_points=15000, seed=30)
    b = half_visible_pipe(
        0.04, 2.0, n_points=15000, seed=31, axis_direction=a.axis_direction, axis_point=a.axis_point,
        camera=a.camera,
    )  # fmt: skip
    cfg = PlannerConfig(up=(0.0, 0.0, 1.0))
    ra, rb = plan(a.points, cfg, viewpoint=a.camera), plan(b.points, cfg, viewpoint=a.camera)
    ids_a = {c.id: c for c in views(ra)}
    common = [c for c in views(rb) if c.id in ids_a]
    assert len(common) >= 0.8 * min(len(ra.candidates), len(rb.candidates))
    for cb in common:
        ca = ids_a[cb.id]
        pa, pb = ca.T_frame_grasp.position.to_numpy(), cb.T_frame_grasp.position.to_numpy()
        assert np.linalg.norm(pa - pb) < 0.005 and ca.angle == pytest.approx(cb.angle)  # the axis noise only
    assert len(set(ra.arrays().ids.tolist())) == len(ra.candidates)


def test_scores_prefer_the_centre_and_the_camera_side(pipe_plan) -> None:
    _, res = pipe_plan
    by_axial = sorted(views(res), key=lambda c: abs(c.axial - res.pipe.length / 2))
    assert by_axial[0].com > 0.95 and by_axial[-1].com < 0.15
    facing = max(views(res), key=lambda c: c.normal)
    grazing = min(views(res), key=lambda c: c.normal)
    assert facing.normal > grazing.normal + 0.2


def test_reference_frame_is_right_handed_even_for_a_vertical_axis() -> None:
    truth = half_visible_pipe(0.04, 1.0, n_points=6000, seed=2, axis_direction=np.array([0.0, 0.0, 1.0]))
    pipe = fit_pipe(truth.points, CONFIG)
    d, e_ref, e2 = reference_frame(pipe, CONFIG)
    assert np.allclose(np.cross(d, e_ref), e2) and abs(d @ e_ref) < 1e-9
    assert plan(truth.points, CONFIG, viewpoint=truth.camera).candidates


# ------------------------------------------------------------------------------------- plan() on bad input


@pytest.mark.parametrize(
    ("points", "words"),
    [
        (np.zeros((0, 3)), "empty cloud"),
        (np.random.default_rng(0).normal(size=(10, 3)), "too few points"),
        (np.outer(np.linspace(0, 1, 300), [1.0, 1.0, 0.0]), "collinear"),
        (np.full((500, 3), np.nan), "NaN/inf"),
        (visible_box((0.3, 0.2, 0.15), seed=1), "box"),
    ],
)
def test_plan_answers_bad_clouds_with_a_note(points: np.ndarray, words: str) -> None:
    res = plan(points, CONFIG, frame_id="alpha/camera", stamp=5, seq=2, pipe_stamp=4)
    assert isinstance(res, GraspCandidates) and res.candidates == PackedCandidates.empty()
    assert res.note.startswith("not a pipe") and words in res.note
    assert (res.frame_id, res.stamp, res.seq, res.pipe_stamp) == ("alpha/camera", 5, 2, 4)
    assert decode(encode(res), GraspCandidates) == res  # it travels like any other message


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    st.integers(0, 300).flatmap(
        lambda n: hnp.arrays(
            np.float64,
            (n, 3),
            elements=st.one_of(
                st.floats(-2.0, 2.0),
                st.sampled_from([np.nan, np.inf, -np.inf, 1e300, 0.0]),
            ),
        )
    )
)
def test_plan_never_raises_on_any_finite_shaped_cloud(points: np.ndarray) -> None:
    res = plan(points, CONFIG)
    assert isinstance(res, GraspCandidates)
    assert res.candidates == PackedCandidates.empty() or res.pipe.shape == ShapeKind.CYLINDER
    if not res.candidates:
        assert res.note


def test_plan_round_trips_through_the_codec(pipe_plan) -> None:
    _, res = pipe_plan
    assert decode(encode(res), GraspCandidates) == res


def test_plan_raises_only_for_malformed_arrays() -> None:
    with pytest.raises(PointArrayError):
        plan(np.zeros((5, 4)), CONFIG)


# ------------------------------------------------------------------------------------------------------ CLI


def _run_cli(argv: list[str], capsys) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    plan_cli.add_arguments(parser)
    code = plan_cli.run(parser.parse_args(argv))
    return code, capsys.readouterr().out


def test_cli_plans_a_pipe_cloud_file_as_json(tmp_path, capsys) -> None:
    truth = half_visible_pipe(0.04, 1.5, n_points=8000, seed=12)
    path = tmp_path / "pipe.pcd"
    write_organised_pcd(str(path), truth.points.reshape(1, -1, 3))
    code, out = _run_cli([str(path), "--json", "--viewpoint", *map(str, truth.camera)], capsys)
    assert code == 0
    doc = json.loads(out)
    pipe = doc["pipe"]
    for key in ("axis_point", "axis_direction", "radius", "length", "ends", "residual", "shape", "visible_arc"):
        assert key in pipe
    assert pipe["radius"] == pytest.approx(0.04, abs=0.002)
    c = doc["candidates"][0]
    for key in ("id", "position", "orientation_xyzw", "approach", "pregrasp_position", "width", "score"):
        assert key in c
    assert len(c["position"]) == 3 and len(c["orientation_xyzw"]) == 4
    code, text = _run_cli([str(path), "--method", "pca"], capsys)
    assert code == 0 and "(pca)" in text and "candidates" in text


def test_cli_bad_input_exit_codes(tmp_path, capsys) -> None:
    assert _run_cli([str(tmp_path / "missing.pcd")], capsys)[0] == 2
    bad_cfg = tmp_path / "planner.toml"
    bad_cfg.write_text("standoff = -3\n")
    assert _run_cli([str(tmp_path / "missing.pcd"), "--planner-config", str(bad_cfg)], capsys)[0] == 2
    box = tmp_path / "box.pcd"
    write_organised_pcd(str(box), visible_box((0.3, 0.2, 0.15), seed=2).reshape(1, -1, 3))
    code, out = _run_cli([str(box)], capsys)
    assert code == 1 and "box" in out


def test_cli_segment_on_a_simulated_organised_table_scan(tmp_path, capsys) -> None:
    """SIMULATED data (no real scan was found in a package): a 0.5 m pipe section (R 40 mm) standing on a
    table, a floor below; 640x480 organised stereo-like scan without colour, range-dependent depth noise,
    dropouts."""
    scan = table_scan(seed=3)
    path = tmp_path / "table_scan.pcd"
    write_organised_pcd(str(path), scan.xyz)
    code, out = _run_cli([str(path), "--segment", "--json"], capsys)
    assert code == 0, out
    doc = json.loads(out)
    assert doc["segment"]["found"] and not doc["segment"]["has_colour"]
    assert {s["name"] for s in doc["segment"]["stages"]} >= {"planes", "cluster"}
    pipe = doc["pipe"]
    d = np.array(pipe["axis_direction"])
    assert np.degrees(np.arccos(abs(d @ scan.axis_direction))) < 1.0
    w = np.array(pipe["axis_point"]) - scan.axis_point
    assert np.linalg.norm(w - (w @ scan.axis_direction) * scan.axis_direction) < 0.003
    assert pipe["radius"] == pytest.approx(scan.radius, abs=0.002)
    top = max((np.array(e) - scan.ends[1]) @ scan.axis_direction for e in pipe["ends"])
    assert abs(top) < 0.02  # the top end is seen; the bottom goes with the table plane
    assert len(doc["candidates"]) > 20
    to_camera = -np.array(pipe["axis_point"])  # the viewpoint defaults to the sensor origin with --segment
    to_camera -= (to_camera @ d) * d
    sides = -np.array([c["approach"] for c in doc["candidates"]])
    assert (sides @ to_camera >= -1e-9).all()


def test_cli_segment_without_a_pipe_in_view_exits_1(tmp_path, capsys) -> None:
    scan = table_scan(height=0.08, seed=4)  # a short stub: no pipe-like cluster
    path = tmp_path / "stub.pcd"
    write_organised_pcd(str(path), scan.xyz)
    code, out = _run_cli([str(path), "--segment", "--json"], capsys)
    doc = json.loads(out)
    assert code == 1 and doc["pipe"] is None and doc["candidates"] == []
    assert not doc["segment"]["found"] and doc["segment"]["reason"]


def test_cli_summary_shows_the_radius_doubt_and_the_jaw_warning() -> None:
    """A pipe planned within its radius doubt although its measured diameter needs more than the jaw opens: the
    text summary gives the doubt with the radius and the warning above the candidates."""
    truth = half_visible_pipe(0.0435, 1.5, n_points=8000, seed=3)
    pipe, detail = fit_detailed(truth.points, CONFIG)
    pipe = pipe.model_copy(update={"radius_doubt": 0.003})
    cands, note = candidate_set(truth.points, pipe, CONFIG, truth.camera, detail)
    text = plan_cli._summary(GraspCandidates(pipe=pipe, candidates=PackedCandidates.of(cands), note=note), "")
    assert "(doubt 3.0 mm)" in text and "warning: the jaw may not take this pipe" in text, text
    assert text.index("warning:") < text.index("candidates in")
