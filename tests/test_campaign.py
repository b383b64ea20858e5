"""The mission campaign: its distribution, the judge at the true geometry, the truth's feasibility, the outputs,
and the same outcomes in-process and through the real bus."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agents.missions import BarTable, MissionBase, PipeTable, TankTable, load_mission_base
from schemas.candidates import PackedCandidates
from schemas.messages import AssignmentStatus, GraspCandidates
from services.app.campaign import report
from services.app.campaign.distribution import draw, mission_seed
from services.app.campaign.judge import judge
from services.app.campaign.runner import Configs, run_mission
from services.app.campaign.truth import Truth, surface_points, true_pipe_model, truth_feasible, truth_of

# ------------------------------------------------------------------------------------------------ pure parts


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (98, 100, 0.9300, 0.9945)],
)
def test_wilson_interval_matches_known_values(k: int, n: int, lo: float, hi: float) -> None:
    a, b = report.wilson(k, n)
    assert a == pytest.approx(lo, abs=1e-4)
    assert b == pytest.approx(hi, abs=1e-4)


def test_wilson_refuses_impossible_counts() -> None:
    with pytest.raises(ValueError, match="0 <= k <= n"):
        report.wilson(11, 10)


def test_distribution_is_seeded_and_within_its_ranges() -> None:
    seen_cameras = set()
    for i in range(40):
        s = mission_seed(3, i)
        m1, p1 = draw(s)
        m2, p2 = draw(s)
        assert m1 == m2 and p1 == p2
        assert 1.0 <= p1["pipe_length"] <= 4.0 and 0.050 <= p1["outer_diameter"] <= 0.085
        assert abs(p1["heading_deg"]) <= 30 and abs(p1["tilt_deg"]) <= 10
        for e in p1["station_errors"].values():
            assert max(abs(x) for x in e["xyz"]) <= 0.15 and abs(e["yaw_deg"]) <= 10
        assert m1.scene is not None and m1.scene.pipe is not None
        u = np.asarray(m1.scene.pipe.axis)
        assert np.degrees(np.arcsin(abs(u[2]) / np.linalg.norm(u))) == pytest.approx(abs(p1["tilt_deg"]), abs=1e-6)
        seen_cameras.add(m1.camera)
        # the mission survives its own file format, as the agents read it
        assert MissionBase.model_validate_json(m1.model_dump_json()) == m1
    assert seen_cameras == {"fast", "stereo"}
    assert mission_seed(0, 1) != mission_seed(1, 0)


def test_drawn_stations_leave_the_hulls_clear_of_the_bars_ropes_and_posts() -> None:
    from agents.body import hull_segments, transform_points
    from schemas.geometry import segment_distances

    for i in range(60):
        truth = truth_of(draw(mission_seed(5, i))[0])
        for v in truth.true:
            seg, r = hull_segments(v.hull)
            w = transform_points(v.T_world_vehicle, seg)
            for name, a, b, rb in truth.obstacles:
                d = float(segment_distances(w[:, 0], w[:, 1], a, b).min()) - r - rb
                assert d > 0.0, (i, v.name, name, d)


def test_mission_json_file_is_loaded(tmp_path: Path) -> None:
    m, _ = draw(mission_seed(0, 0))
    path = tmp_path / "m.json"
    path.write_text(m.model_dump_json())
    assert load_mission_base(path) == m
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_mission_base(path)


def _tank_mission(length: float, bars: tuple[BarTable, ...] = ()) -> MissionBase:
    """A level pipe along east, the vehicles at the vehicle file's stations, the arms on their exact mounts."""
    m, _ = draw(mission_seed(0, 0))
    tank = TankTable(pipe=PipeTable(length=length, outer_diameter=0.075, center=(2.0, 0.0, 2.0)), bars=bars)
    return m.model_copy(update={"scene": tank, "stations": {}, "mount_errors": {}, "camera": "fast"})


def _truth_plan(truth: Truth, cfg: Configs):  # -> GraspAssignment
    """The optimal plan on the true pipe itself (the planner's generator on the truth, the solver)."""
    from agents.reach import reach_maps_for, reach_report
    from services.assignment.solver import solve
    from services.planner.candidates import candidate_set

    assert truth.pipe is not None
    model = true_pipe_model(truth.pipe)
    cands, note = candidate_set(surface_points(truth.pipe), model, cfg.planner)
    gc = GraspCandidates(frame_id="world", pipe=model, candidates=PackedCandidates.of(cands), note=note)
    plan = solve(gc, [reach_report(v, gc, reach_maps_for(v)) for v in truth.true], cfg.assignment)
    assert plan.status == AssignmentStatus.OPTIMAL, plan.reasons
    return plan


def _judge(plan, truth: Truth, cfg: Configs):  # type: ignore[no-untyped-def]
    p = cfg.planner
    return judge(plan, truth, p.jaw_max_opening, p.jaw_clearance, p.finger_width, cfg.assignment.min_grasp_separation)


def test_judge_passes_a_plan_made_on_the_truth_and_fails_one_that_drives_an_arm_into_the_bar() -> None:
    cfg = Configs()
    truth = truth_of(_tank_mission(2.5))
    plan = _truth_plan(truth, cfg)
    good = _judge(plan, truth, cfg)
    assert good.ok, good.reasons
    assert good.separation >= cfg.assignment.min_grasp_separation
    # the same mission with its cross-bar moved under alpha's grasp: the plan (the planner knows no bar) runs
    # the jaw into it
    alpha = next(a for a in plan.arms if a.vehicle == "alpha")
    g = alpha.T_world_grasp.position.to_numpy()
    z = 2.0 + 0.0375 + 0.02 + 0.0025
    bar = BarTable(a=(g[0] - 0.8, g[1], z), b=(g[0] + 0.8, g[1], z), radius=0.02)
    barred = truth_of(_tank_mission(2.5, bars=(bar,)))
    bad = _judge(plan, barred, cfg)
    assert not bad.ok
    assert "hits_bar" in bad.kinds
    assert any("alpha/bravo" in r and "bar0" in r for r in bad.reasons), bad.reasons
    assert all(a.ok for a in bad.arms if a.vehicle == "beta")


def test_judge_fails_a_jaw_that_misses_the_true_axis() -> None:
    cfg = Configs()
    truth = truth_of(_tank_mission(2.5))
    plan = _truth_plan(truth, cfg)
    assert truth.pipe is not None
    # the pipe really lies 6 cm further north than the plan's (the fingers are 45 mm from the jaw's centre)
    moved = Truth(replace(truth.pipe, centre=truth.pipe.centre + np.array([0.06, 0.0, 0.0])), truth.obstacles,
                  truth.believed, truth.true)  # fmt: skip
    v = _judge(plan, moved, cfg)
    assert not v.ok
    assert {"axis_outside_jaw", "approach_angle"} & set(v.kinds)
    assert all(a.axis_offset > 0.05 for a in v.arms)


def test_truth_of_a_short_pipe_is_infeasible_with_the_reason() -> None:
    cfg = Configs()
    verdict = truth_feasible(truth_of(_tank_mission(1.0)), cfg.planner, cfg.assignment)
    assert not verdict.feasible
    assert "min_grasp_separation" in verdict.reason or "apart" in verdict.reason, verdict.reason


# ------------------------------------------------------------------------------------------------ missions


@pytest.mark.slow
def test_an_infeasible_mission_is_reported_infeasible_and_nothing_is_attempted() -> None:
    m = _tank_mission(1.0)
    run = run_mission(0, 0, m, {"camera": "fast"})
    assert not run.verdict.feasible
    assert run.outcome == "infeasible", run.reason
    assert run.reason and not run.arms
    assert all(p.status != AssignmentStatus.OPTIMAL for p in run.steps.plans)


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from services.app.campaign.campaign import run

    out = tmp_path_factory.mktemp("campaign")
    args = argparse.Namespace(missions=5, seed=7, jobs=2, through_bus=5, out=out, json=True)
    assert run(args) == 0  # 1: an in-process and a bus run differ (named on stderr)
    return out


@pytest.mark.service
@pytest.mark.slow
@pytest.mark.timeout(1800)  # the fixture runs 5 missions in-process and 5 through the bus
def test_five_missions_in_process_and_through_the_bus_have_the_same_outcomes(campaign_dir: Path) -> None:
    doc = json.loads((campaign_dir / "campaign.json").read_text())
    bus = doc["through_bus"]
    assert [b["index"] for b in bus] == [0, 1, 2, 3, 4]
    for b, m in zip(bus, doc["missions"], strict=False):
        assert b["differences"] == [], b
        assert b["outcome_bus"] == b["outcome_in_process"] == m["outcome"]
        # the arms carried out: the same vehicles, the same joints (plancompare's 1e-3 rad)
        assert [a["vehicle"] for a in b["arms_bus"]] == [a["vehicle"] for a in m["arms"]]
        for x, y in zip(b["arms_bus"], m["arms"], strict=True):
            assert np.allclose(x["grasp_joints"], y["grasp_joints"], atol=1e-3)
            assert np.allclose(x["pregrasp_joints"], y["pregrasp_joints"], atol=1e-3)
    assert {m["outcome"] for m in doc["missions"]} >= {"grasped"}  # seed 7 holds grasped missions, as measured


@pytest.mark.service
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_campaign_json_has_the_documented_shape(campaign_dir: Path) -> None:
    doc = json.loads((campaign_dir / "campaign.json").read_text())
    assert len(doc["missions"]) == 5
    for m in doc["missions"]:
        assert {"seed", "params", "truth", "outcome", "reason", "seconds", "arms"} <= set(m)
        assert m["outcome"] in ("grasped", "infeasible", "failed")
        assert (m["outcome"] == "grasped") == (m["reason"] == "")
        pipe = m["truth"]["pipe"]
        assert set(pipe) == {"axis_point", "axis_direction", "radius", "length"}
        assert math.isclose(float(np.linalg.norm(pipe["axis_direction"])), 1.0, abs_tol=1e-9)
        assert {"render", "perception", "total"} <= set(m["seconds"])
        for arm in m["arms"]:
            assert set(arm) == {"vehicle", "arm", "T_world_vehicle", "T_vehicle_armbase", "grasp_joints",
                                "pregrasp_joints", "T_world_grasp", "T_world_pregrasp"}  # fmt: skip
            for key in ("T_world_vehicle", "T_vehicle_armbase", "T_world_grasp", "T_world_pregrasp"):
                assert set(arm[key]) == {"position", "orientation"}
                assert set(arm[key]["orientation"]) == {"x", "y", "z", "w"}
            assert len(arm["grasp_joints"]) == len(arm["pregrasp_joints"]) == 6
        if m["outcome"] == "grasped":
            assert len(m["arms"]) == 2
    md = (campaign_dir / "campaign.md").read_text()
    assert "Wilson" in md and "## Failures" in md and "## Accuracy" in md
    assert (campaign_dir / "failures.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_report_says_how_often_the_radius_lay_within_its_doubt() -> None:
    rec = [
        {"params": {"camera": "fast"}, "accuracy": {"radius_error_mm": 0.2, "radius_doubt_mm": 0.5}},
        {"params": {"camera": "fast"}, "accuracy": {"radius_error_mm": -0.9, "radius_doubt_mm": 0.5}},
        {"params": {"camera": "stereo"}, "accuracy": {"radius_error_mm": 3.0, "radius_doubt_mm": 4.4}},
        {"params": {"camera": "stereo"}, "accuracy": {}},  # no cylinder fitted
    ]
    line = report._doubt_coverage(rec)
    assert "fast camera 1 of 2, median doubt 0.50 mm" in line and "stereo camera 1 of 1, median doubt 4.40 mm" in line
