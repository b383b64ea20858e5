"""The assignment MILP against the exhaustive oracle, independent plan checks, loads, and why-infeasible."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas.arrays import PackedPoints
from schemas.candidates import PackedCandidates
from schemas.messages import AssignmentStatus, GraspAssignment, GraspCandidates, ReachReport
from services.assignment import AssignmentConfigError
from services.assignment.clearance import CapsuleArray, min_distance
from services.assignment.config import AssignmentConfig, config_from_mapping, load_config
from services.assignment.loads import ideal_support_fractions, load_shares, peak_bending
from services.assignment.problem import build_problem
from services.assignment.solver import solve
from services.testing.assignment_instances import make_instance
from services.testing.assignment_oracle import exhaustive

LAYOUTS = {2: [(1, 1), (2,)], 3: [(1, 1, 1), (2, 1)], 4: [(2, 2), (1, 1, 1, 1)]}


def check_plan(cands: GraspCandidates, reports: list[ReachReport], cfg: AssignmentConfig, plan: GraspAssignment):
    """Every constraint of a returned plan, recomputed from the raw messages."""
    assert plan.status == AssignmentStatus.OPTIMAL
    arms = [(r.vehicle, a.arm) for r in reports for a in r.arms]
    assert sorted((a.vehicle, a.arm) for a in plan.arms) == sorted(arms)
    table = cands.arrays()
    by_id = {int(cid): table.at(i) for i, cid in enumerate(table.ids)}
    ids = [a.candidate_id for a in plan.arms]
    assert len(set(ids)) == len(ids), "two arms on one candidate"
    for x, a in enumerate(plan.arms):
        for b in plan.arms[x + 1 :]:
            gap = abs(by_id[a.candidate_id].axial - by_id[b.candidate_id].axial)
            assert gap >= cfg.planned_separation - 1e-9
    reach = {(r.vehicle, a.arm): {c.candidate_id: c for c in a.results} for r in reports for a in r.arms}
    arm_reach = {(r.vehicle, a.arm): a for r in reports for a in r.arms}
    body: dict[str, CapsuleArray] = {r.vehicle: CapsuleArray.of(r.hull) for r in reports}
    for a in plan.arms:
        res = reach[(a.vehicle, a.arm)][a.candidate_id]
        assert res.reachable and res.position_error <= cfg.max_position_error
        assert a.grasp_joints == res.grasp_joints and a.pregrasp_joints == res.pregrasp_joints
        assert a.T_world_grasp == by_id[a.candidate_id].T_frame_grasp
        assert a.T_world_pregrasp == by_id[a.candidate_id].T_frame_pregrasp
        at_grasp, at_pregrasp = arm_reach[(a.vehicle, a.arm)].capsules(a.candidate_id)
        assert at_grasp and at_pregrasp
        body[a.vehicle] = body[a.vehicle].concat(CapsuleArray.of(at_grasp + at_pregrasp))
    names = list(body)
    for x, v in enumerate(names):
        for w in names[x + 1 :]:
            assert min_distance(body[v], body[w]) >= cfg.min_clearance - 1e-9, (v, w)
    assert sum(a.load_share for a in plan.arms) == pytest.approx(1.0)
    assert all(m.slack >= -1e-9 for m in plan.margins), [m for m in plan.margins if m.slack < -1e-9]
    t = plan.objective
    assert t is not None
    assert t.total == pytest.approx(t.quality + t.manipulability + t.load_sharing + t.bending)


@st.composite
def instances(draw, k: int):
    layout = draw(st.sampled_from(LAYOUTS[k]))
    seed = draw(st.integers(0, 10_000))
    n = draw(st.integers(4, 11) if k < 4 else st.integers(7, 11))
    clearance = draw(st.floats(0.05, 0.4))
    spacing = 1.0 + clearance + draw(st.floats(0.0, 0.8))  # the hull envelope is about 1.0 m wide
    cfg = AssignmentConfig(
        min_grasp_separation=draw(st.floats(0.2, 0.8 if k < 4 else 0.5)),
        min_clearance=clearance,
        require_com_between_supports=draw(st.booleans()),
        presolve=draw(st.booleans()),
        weights={
            "quality": draw(st.floats(0.0, 2.0)),
            "manipulability": draw(st.floats(0.0, 1.0)),
            "load_sharing": draw(st.floats(0.0, 4.0)),
            "bending": draw(st.floats(0.0, 2.0)),
        },
    )
    cands, reports = make_instance(
        seed,
        n,
        layout,
        length=draw(st.floats(2.5, 4.5)) + (len(layout) - 2) * spacing,
        spacing=spacing,
        link_radius=draw(st.floats(0.04, 0.2)),
    )
    return cands, reports, cfg


def _agrees_with_oracle(cands, reports, cfg):
    oracle = exhaustive(build_problem(cands, reports, cfg))
    plan = solve(cands, reports, cfg)
    assert plan.status != AssignmentStatus.ERROR, plan.reasons
    assert (plan.status == AssignmentStatus.OPTIMAL) == oracle.feasible, (plan.status, plan.reasons)
    if oracle.feasible:
        assert plan.objective is not None
        assert plan.objective.total == pytest.approx(oracle.objective, rel=1e-6, abs=1e-9)
        check_plan(cands, reports, cfg, plan)
    else:
        assert plan.reasons and not plan.arms
    return oracle.feasible


@pytest.mark.slow
@pytest.mark.parametrize("k", [2, 3, 4])
def test_solver_matches_exhaustive_oracle(k):
    seen = []

    # 60 examples: about one instance in five is feasible, and at least five feasible ones must be compared
    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
    @given(instances(k))
    def run(inst):
        seen.append(_agrees_with_oracle(*inst))

    run()
    assert sum(seen) >= 5, f"only {sum(seen)} feasible instances of {len(seen)}: the property was barely exercised"


@pytest.mark.slow
def test_clearance_constraint_binds_and_is_respected():
    """Instances where the clearance-free optimum collides: the solver must pay to keep the vehicles apart."""
    binding = 0
    for seed in range(60):
        cands, reports = make_instance(seed, 10, (1, 1), length=3.0, spacing=1.3, link_radius=0.2)
        cfg = AssignmentConfig(min_grasp_separation=0.3, min_clearance=0.25)
        free = exhaustive(build_problem(cands, reports, cfg.model_copy(update={"min_clearance": 0.0})))
        feasible = _agrees_with_oracle(cands, reports, cfg)
        # one lazy round only: the all-rows fallback must give the same optimum
        _agrees_with_oracle(cands, reports, cfg.model_copy(update={"max_clearance_rounds": 1, "presolve": False}))
        if free.feasible and feasible:
            plan = solve(cands, reports, cfg)
            assert plan.objective is not None
            if plan.objective.total < free.objective - 1e-9:
                binding += 1
    assert binding >= 3


@pytest.mark.slow
def test_large_instance_plan_is_valid_k2_and_k4():
    for layout, length in (((1, 1), 3.0), ((2, 2), 4.5)):
        cands, reports = make_instance(7, 300, layout, length=length, spacing=2.2)
        cfg = AssignmentConfig(min_grasp_separation=0.5)
        plan = solve(cands, reports, cfg)
        check_plan(cands, reports, cfg, plan)
        slow = solve(cands, reports, cfg.model_copy(update={"presolve": False}))
        assert slow.objective is not None and plan.objective is not None
        assert slow.objective.total == pytest.approx(plan.objective.total, rel=1e-6)


# ------------------------------------------------------------------------------------------------ loads


def test_lever_rule_and_spring_model_balance():
    x1, xc, x2 = 0.4, 1.5, 2.6
    f = load_shares(np.array([x1 - xc, x2 - xc]))
    assert f == pytest.approx([(x2 - xc) / (x2 - x1), (xc - x1) / (x2 - x1)])
    d = np.array([-1.2, 0.3, 0.7, 1.1])
    f = load_shares(d)
    assert f.sum() == pytest.approx(1.0) and f @ d == pytest.approx(0.0, abs=1e-12)
    assert load_shares(np.array([-1.0, -0.2, 0.2, 1.0])) == pytest.approx([0.25] * 4)


def test_ideal_supports():
    assert ideal_support_fractions(2)[0] == pytest.approx((math.sqrt(2) - 1) / 2, abs=1e-6)
    for k in (3, 4):
        p = np.array(ideal_support_fractions(k))
        best = peak_bending(p, np.full(k, 1 / k))
        rng = np.random.default_rng(k)
        for _ in range(200):  # no nearby symmetric layout bends less
            q = np.clip(p + rng.normal(scale=0.01, size=k), 0, 1)
            q = np.sort((q + (1 - q[::-1])) / 2)
            assert peak_bending(q, np.full(k, 1 / k)) >= best - 1e-9


# ------------------------------------------------------------------------------------------- infeasible


def _only(plan: GraspAssignment, status=AssignmentStatus.INFEASIBLE) -> str:
    assert plan.status == status, (plan.status, plan.reasons)
    assert not plan.arms
    return " | ".join(plan.reasons)


def test_missing_expected_vehicle_is_named():
    cands, reports = make_instance(0, 40, (1, 1))
    cfg = AssignmentConfig(expected_vehicles=("alpha", "beta"))
    plan = solve(cands, reports[:1], cfg)
    assert "expected vehicle beta sent no reach report" in _only(plan)
    assert plan.missing == ("beta",)


def test_one_arm_is_not_a_cooperative_plan():
    cands, reports = make_instance(0, 40, (1, 1))
    assert "only 1 arm (alpha/bravo)" in _only(solve(cands, reports[:1], AssignmentConfig()))
    plan = solve(cands, reports[:1], AssignmentConfig(min_arms=1))
    assert plan.status == AssignmentStatus.OPTIMAL and len(plan.arms) == 1


def test_pipe_shorter_than_separation():
    cands, reports = make_instance(0, 20, (1, 1), length=0.8, spacing=1.6)
    why = _only(solve(cands, reports, AssignmentConfig()))
    assert "pipe visible length 0.80 m is shorter than min_grasp_separation 1.00 m" in why


def test_no_candidates():
    cands, reports = make_instance(0, 20, (1, 1))
    empty = cands.model_copy(update={"candidates": PackedCandidates.empty(), "note": "no yellow points"})
    assert "no grasp candidates" in _only(solve(empty, reports, AssignmentConfig()))


def test_vehicle_that_reaches_nothing():
    cands, reports = make_instance(0, 30, (1, 1))
    from services.testing.assignment_instances import make_report

    far = make_report("beta", (2.0, -2.5, 1.0), cands)
    shoulder = far.arms[0].shoulder.to_numpy()
    nearest = float(np.linalg.norm(cands.arrays().grasp_xyz - shoulder, axis=1).min())
    why = _only(solve(cands, [reports[0], far], AssignmentConfig()))
    assert f"vehicle beta arm bravo reaches no candidate: nearest is {nearest:.2f} m from its shoulder" in why
    assert "reach 0.88 m" in why


def test_no_pair_far_enough_apart():
    cands, reports = make_instance(1, 30, (1, 1), length=3.0, spacing=1.4, dropout=0.0)
    cfg = AssignmentConfig(min_grasp_separation=2.5, require_com_between_supports=False)
    p = build_problem(cands, reports, cfg)
    s0, s1 = p.axial[p.feasible[0]], p.axial[p.feasible[1]]
    best = float(np.abs(s0[:, None] - s1[None, :]).max())
    assert best < 2.5
    why = _only(solve(cands, reports, cfg))
    assert (
        "no pair of reachable grasps of alpha/bravo and beta/bravo is >= 2.53 m apart "
        f"(min_grasp_separation 2.50 m + margin 0.03 m): best {best:.2f} m"
    ) in why


def test_clearance_best_achievable_is_reported():
    # a short pipe between two vehicles 2 m apart: both arms must reach in towards each other
    cands, reports = make_instance(1, 14, (1, 1), length=1.0, spacing=2.0, link_radius=0.2, dropout=0.0)
    cfg = AssignmentConfig(min_grasp_separation=0.2, min_clearance=0.5, require_com_between_supports=False)
    p = build_problem(cands, reports, cfg)
    # independent best: over separated reachable pairs, vehicle-to-vehicle distance from the raw capsules
    ra, rb = reports[0].arms[0], reports[1].arms[0]
    hull_a, hull_b = CapsuleArray.of(reports[0].hull), CapsuleArray.of(reports[1].hull)
    best = -np.inf
    for x in ra.results:
        for y in rb.results:
            both = x.reachable and y.reachable and x.candidate_id != y.candidate_id
            if both and abs(p.axial[x.candidate_id] - p.axial[y.candidate_id]) >= 0.2:
                A = hull_a.concat(CapsuleArray.of(sum(ra.capsules(x.candidate_id), ())))
                B = hull_b.concat(CapsuleArray.of(sum(rb.capsules(y.candidate_id), ())))
                best = max(best, min_distance(A, B))
    assert 0.0 < best < 0.5 and p.hull_hull[0, 1] > 0.5, best
    why = _only(solve(cands, reports, cfg))
    assert f"clearance: best achievable {best:.2f} m < 0.50 m between alpha and beta" in why


def test_hulls_too_close():
    cands, reports = make_instance(0, 20, (1, 1), spacing=1.1)
    d = min_distance(CapsuleArray.of(reports[0].hull), CapsuleArray.of(reports[1].hull))
    why = _only(solve(cands, reports, AssignmentConfig()))
    assert f"clearance: hulls of alpha and beta are {d:.2f} m apart < 0.30 m" in why


def test_centre_of_mass_outside_reachable_span():
    # vehicles over the middle of a 6 m pipe (x = 2.3 and 3.7 m); a CoM at the far end (6 m) is out of reach
    cands, reports = make_instance(0, 40, (1, 1), length=6.0, spacing=1.4)
    pipe = cands.pipe.model_copy(update={"center_of_mass": cands.pipe.ends[1]})
    cands = cands.model_copy(update={"pipe": pipe})
    why = _only(solve(cands, reports, AssignmentConfig(min_grasp_separation=0.5)))
    assert "centre of mass at 6.00 m along the pipe cannot lie between the grasps" in why
    relaxed = AssignmentConfig(min_grasp_separation=0.5, require_com_between_supports=False)
    assert solve(cands, reports, relaxed).status == AssignmentStatus.OPTIMAL


def test_bad_inputs_are_errors_not_crashes():
    cands, reports = make_instance(0, 20, (1, 1))
    other = cands.model_copy(update={"frame_id": "alpha/camera"})
    assert "'alpha/camera'" in _only(solve(other, reports, AssignmentConfig()), AssignmentStatus.ERROR)
    rec = cands.arrays().records()
    rec["axial"][3] = np.nan  # past validation, as a model_construct or a copy with an update would be
    bad = PackedCandidates.model_construct(**dict(PackedPoints.of_records(rec)))
    nan = cands.model_copy(update={"candidates": bad})
    why = _only(solve(nan, reports, AssignmentConfig()), AssignmentStatus.ERROR)
    assert "axial: candidate 3 (id 3) is not finite" in why
    stale = [reports[0], reports[1].model_copy(update={"candidates_seq": 99})]
    assert "answers candidates seq 99" in _only(solve(cands, stale, AssignmentConfig()), AssignmentStatus.ERROR)
    twice = [reports[0], reports[0]]
    assert "more than one reach report" in _only(solve(cands, twice, AssignmentConfig()), AssignmentStatus.ERROR)
    assert "no vehicle" in _only(solve(cands, [], AssignmentConfig()))


# --------------------------------------------------------------------------------------------- config


def test_config_loads_from_toml_and_json(tmp_path):
    (tmp_path / "a.toml").write_text(
        '[assignment]\nmin_grasp_separation = 1.2\nexpected_vehicles = ["alpha", "beta"]\n'
        "[assignment.weights]\nbending = 0.5\n"
    )
    cfg = load_config(tmp_path / "a.toml")
    assert cfg.min_grasp_separation == 1.2 and cfg.weights.bending == 0.5
    assert cfg.expected_vehicles == ("alpha", "beta")
    (tmp_path / "b.json").write_text('{"min_clearance": 0.5}')
    assert load_config(tmp_path / "b.json").min_clearance == 0.5
    with pytest.raises(AssignmentConfigError, match="min_clerance"):
        config_from_mapping({"min_clerance": 0.5})
    with pytest.raises(AssignmentConfigError, match="min_grasp_separation"):
        config_from_mapping({"min_grasp_separation": -1})


# ------------------------------------------------------------------- real vehicle models (agents/), the CLI


@pytest.fixture(scope="module")
def default_scene():
    """The default two-vehicle scene and candidates along its pipe, with reach reports from the arm models."""
    pytest.importorskip("agents.reach")
    from helpers_candidates import pipe_candidates

    from agents.reach import reach_report
    from agents.vehicle import default_vehicles

    cands = pipe_candidates(n_axial=13, angles=(0.0, -0.5, 0.5))
    vehicles = default_vehicles()
    return cands, vehicles, [reach_report(v, cands) for v in vehicles]


def test_returned_joints_reach_the_grasps_by_forward_kinematics(default_scene):
    from agents.kinematics import from_reported

    cands, vehicles, reports = default_scene
    cfg = AssignmentConfig()
    plan = solve(cands, reports, cfg)
    check_plan(cands, reports, cfg, plan)
    for a in plan.arms:
        vehicle = next(v for v in vehicles if v.name == a.vehicle)
        arm = next(x for x in vehicle.arms if x.name == a.arm)
        kin = arm.kinematics()
        for q, target in ((a.grasp_joints, a.T_world_grasp), (a.pregrasp_joints, a.T_world_pregrasp)):
            q_urdf = from_reported(np.array(q), np.array(arm.zero_offsets), kin)
            T = vehicle.T_world_vehicle @ arm.mount.matrix() @ kin.fk(q_urdf)
            G = target.to_matrix()
            assert np.linalg.norm(T[:3, 3] - G[:3, 3]) < 0.01  # Bravo 7 accuracy, < 1 cm
            assert T[:3, 2] @ G[:3, 2] > np.cos(np.radians(1.0))  # same approach
            assert abs(T[:3, 0] @ G[:3, 0]) > np.cos(np.radians(1.0))  # jaw along the pipe (either way round)


def test_cli_assigns_from_files(default_scene, tmp_path, capsys):
    import argparse

    from schemas.codec import decode, encode
    from services.app import assign as cli

    cands, _, reports = default_scene
    (tmp_path / "c.json").write_bytes(encode(cands))
    (tmp_path / "a.toml").write_text("[assignment]\nmin_grasp_separation = 1.0\n")
    from agents.vehicle import DEFAULT_VEHICLES_FILE

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(
        [
            str(tmp_path / "c.json"),
            str(DEFAULT_VEHICLES_FILE),
            "--assignment-config",
            str(tmp_path / "a.toml"),
            "--json",
        ]
    )
    assert cli.run(args) == 0
    plan = decode(capsys.readouterr().out.strip().encode(), GraspAssignment)
    assert plan.status == AssignmentStatus.OPTIMAL
    same = solve(cands, reports, AssignmentConfig())
    assert [a.candidate_id for a in plan.arms] == [a.candidate_id for a in same.arms]
    # too wide a separation for a 2.5 m pipe: infeasible, exit code 1, reason printed
    (tmp_path / "b.toml").write_text("min_grasp_separation = 3.0\n")
    args = parser.parse_args(
        [str(tmp_path / "c.json"), str(DEFAULT_VEHICLES_FILE), "--assignment-config", str(tmp_path / "b.toml")]
    )
    assert cli.run(args) == 1
    assert "pipe visible length 2.50 m is shorter than min_grasp_separation 3.00 m" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text("{not json")
    args = parser.parse_args([str(tmp_path / "bad.json"), str(DEFAULT_VEHICLES_FILE)])
    assert cli.run(args) == 2
    assert "not UTF-8 JSON" in capsys.readouterr().err


def test_the_plan_keeps_its_separation_margin_beyond_the_minimum() -> None:
    # A campaign plan chose two grasps exactly min_grasp_separation apart; the fit's error and the arms' IK
    # residual then left them 0.994 m apart on the true pipe. The plan keeps separation_margin beyond it.
    cands, reports = make_instance(7, 120, length=2.4, spacing=1.5)
    cfg = AssignmentConfig(min_grasp_separation=1.6)  # binds: the ideal supports of 2.4 m are 1.33 m apart
    assert cfg.separation_margin > 0
    plan = solve(cands, reports, cfg)
    check_plan(cands, reports, cfg, plan)
    table = cands.arrays()
    axial = {int(c): table.at(i).axial for i, c in enumerate(table.ids)}
    a, b = plan.arms
    assert abs(axial[a.candidate_id] - axial[b.candidate_id]) >= 1.6 + cfg.separation_margin - 1e-9
