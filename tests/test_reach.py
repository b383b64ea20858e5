"""Vehicle configuration, collision shapes, the reach map (conservative?), reach reports and simulated execution."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
from helpers_candidates import candidate, moved_candidates, pipe_candidates, views, with_rows
from scipy.spatial.transform import Rotation

from agents.body import capsule_clearance, hull_capsules, segment_distances
from agents.ik import solve_ik_batch
from agents.kinematics import Bravo7Kinematics, from_reported
from agents.reach import UnsupportedFrameError, execute_plan_steps, reach_report
from agents.reachmap import ReachMap, ReachMapSpec, build_reach_map, load_or_build, map_key
from agents.vehicle import ArmConfig, VehicleConfigError, default_vehicles, load_vehicles
from schemas.messages import ArmAssignment, GraspCandidates, TaskPhase

KIN = Bravo7Kinematics()


@pytest.fixture(scope="module")
def rmap(tmp_path_factory: pytest.TempPathFactory) -> ReachMap:
    """The arm's full reach map, built afresh (seconds: every test that needs it is marked slow)."""
    return load_or_build(KIN, ReachMapSpec(), tmp_path_factory.mktemp("reachmap"))


@pytest.fixture(scope="module")
def scene_candidates() -> GraspCandidates:
    # 0.207 L from each end of the 2.5 m pipe (axial 0.5175 and 1.9825) are among these axial positions
    return pipe_candidates(n_axial=5, end_margin=0.5175, angles=(0.0, 0.5, -0.5))


# ------------------------------------------------------------------------------------------- configuration


def test_default_scene_has_two_vehicles_with_clearance() -> None:
    alpha, beta = default_vehicles()
    assert (alpha.name, beta.name) == ("alpha", "beta")
    gap, _, _ = capsule_clearance(
        hull_capsules(alpha.hull, alpha.T_world_vehicle), hull_capsules(beta.hull, beta.T_world_vehicle)
    )
    assert gap >= 0.5


def test_toml_with_two_arms_and_errors(tmp_path: Path) -> None:
    f = tmp_path / "v.toml"
    f.write_text(
        "[[vehicle]]\nname = 'gamma'\nstation = { xyz = [0, 0, 1], rpy = [0, 0, 1.57] }\n"
        "[[vehicle.arm]]\nname = 'left'\nmount = { xyz = [0.74, -0.2, 0.52] }\n"
        "[[vehicle.arm]]\nname = 'right'\nmount = { xyz = [0.74, 0.2, 0.52] }\nupper = [6.3, 3.2, 3.2, 6.2, 3.2, inf]\n"
        "[[vehicle]]\nname = 'delta'\nstation = { xyz = [3, 0, 1] }\n"
    )
    gamma, delta = load_vehicles(f)
    assert [a.name for a in gamma.arms] == ["left", "right"] and delta.arms[0].name == "bravo"
    assert np.isinf(gamma.arms[1].upper[5])
    state = gamma.arms[0].state()
    assert state.arm == "left" and len(state.joints) == 6 and state.T_vehicle_armbase.position.y == -0.2
    f.write_text("[[vehicle]]\nname = 'x'\n")
    with pytest.raises(VehicleConfigError, match="station"):
        load_vehicles(f)
    f.write_text("[[vehicle]]\nname = 'x'\nstation = {}\n[[vehicle]]\nname = 'x'\nstation = {}\n")
    with pytest.raises(VehicleConfigError, match="unique"):
        load_vehicles(f)
    with pytest.raises(VehicleConfigError, match="cannot read"):
        load_vehicles(tmp_path / "missing.toml")


def test_hull_capsules_match_the_facts() -> None:
    alpha = default_vehicles()[0]
    caps = hull_capsules(alpha.hull, np.eye(4))
    assert [c.name for c in caps] == ["hull_bottom", "hull_port", "hull_starboard"]
    for c, centre in zip(caps, [(-0.049, 0, 0.361), (-0.049, -0.35, -0.339), (-0.049, 0.35, -0.339)], strict=True):
        a, b = c.a.to_numpy(), c.b.to_numpy()
        assert c.radius == pytest.approx(0.153)
        assert np.linalg.norm(b - a) + 2 * c.radius == pytest.approx(1.507)
        assert np.allclose(0.5 * (a + b), centre) and np.allclose(np.cross(b - a, [1, 0, 0]), 0)


def test_with_pose_round_trip() -> None:
    alpha = default_vehicles()[0]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [0.7, -0.1, 0.2]).as_matrix()
    T[:3, 3] = [1.0, 2.0, 3.0]
    assert np.allclose(alpha.with_pose(T).T_world_vehicle, T)


def test_segment_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    p0, p1, q0, q1 = (rng.normal(size=(50, 3)) for _ in range(4))
    s = np.linspace(0, 1, 201)
    brute = [
        np.min(np.linalg.norm((a + s[:, None] * (b - a))[:, None] - (c + s[:, None] * (d - c))[None], axis=2))
        for a, b, c, d in zip(p0, p1, q0, q1, strict=True)
    ]
    assert np.allclose(segment_distances(p0, p1, q0, q1), brute, atol=2e-3)


# ----------------------------------------------------------------------------------------------- reach map


@pytest.mark.slow
def test_reach_map_keeps_every_fk_pose(rmap: ReachMap) -> None:
    """No false prunes on 5000 poses the arm reaches by construction (FK of random joints within limits)."""
    T = KIN.fk_batch(KIN.random_joints(np.random.default_rng(21), 5000))
    assert rmap.query(T).mean() == 1.0


@pytest.mark.slow
def test_reach_map_false_prune_rate_against_ik(rmap: ReachMap) -> None:
    """Random poses near the arm: of those IK solves, the map prunes none (and it does prune some others)."""
    rng = np.random.default_rng(22)
    p = KIN.shoulder() + rng.uniform(-0.8, 0.8, size=(900, 3))
    p = p[np.linalg.norm(p - KIN.shoulder(), axis=1) < 0.8][:400]
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, :3] = Rotation.random(len(p), random_state=3).as_matrix()
    T[:, :3, 3] = p
    ik_ok = np.array([r.success for r in solve_ik_batch(KIN, T)])
    kept = rmap.query(T)
    assert ik_ok.sum() > 50
    false_prunes = int((ik_ok & ~kept).sum())
    assert false_prunes / ik_ok.sum() <= 0.01, f"{false_prunes} of {ik_ok.sum()} IK-reachable poses pruned"
    assert (~kept).sum() > 0.3 * len(T)  # it is not a map that keeps everything


@pytest.mark.slow
def test_reach_map_seeds_land_near_target(rmap: ReachMap) -> None:
    T = KIN.fk_batch(KIN.random_joints(np.random.default_rng(23), 300))
    seeds = rmap.seed(T)
    assert not np.isnan(seeds).any()
    d = np.linalg.norm(KIN.fk_batch(seeds)[:, :3, 3] - T[:, :3, 3], axis=1)
    assert np.median(d) < 0.03  # a cell is 2.5 cm; seeds come from the same or a neighbouring cell


@pytest.mark.slow
def test_reach_map_cache_and_key(tmp_path: Path) -> None:
    spec = ReachMapSpec(log2_samples=16)
    m1 = load_or_build(KIN, spec, tmp_path)
    assert len(list(tmp_path.glob("reachmap-*.npz"))) == 1
    m2 = load_or_build(KIN, spec, tmp_path)
    assert np.array_equal(m1.occupied, m2.occupied)
    lower = KIN.lower.copy()
    lower[1] = 0.5
    assert map_key(Bravo7Kinematics(lower, KIN.upper), spec) != map_key(KIN, spec)
    assert map_key(KIN, ReachMapSpec(cell=0.03)) != map_key(KIN, spec)
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.0]
    assert not build_reach_map(KIN, spec).query(far[None])[0]


# ---------------------------------------------------------------------------------------------- reach reports


@pytest.mark.slow
def test_default_scene_each_arm_reaches_its_load_sharing_point(rmap: ReachMap, scene_candidates) -> None:
    alpha, beta = default_vehicles()
    by_id = {c.id: c for c in views(scene_candidates)}
    reports = {v.name: reach_report(v, scene_candidates, {"bravo": rmap}) for v in (alpha, beta)}
    for name, report in reports.items():
        (arm,) = report.arms
        assert len(arm.results) == len(scene_candidates.candidates) > 0
        reached = {r.candidate_id for r in arm.results if r.reachable}
        axial = {round(by_id[i].axial, 4) for i in reached}
        assert (0.5175 in axial) == (name == "alpha") and (1.9825 in axial) == (name == "beta")
        assert report.hull and all(c.name.startswith(f"{name}/hull") for c in report.hull)
    # clearance between the vehicles at their top-down load-sharing grasps
    pick = {}
    for name, s in (("alpha", 0.5175), ("beta", 1.9825)):
        cid = next(c.id for c in views(scene_candidates) if abs(c.axial - s) < 1e-6 and c.angle == 0.0)
        res = next(r for r in reports[name].arms[0].results if r.candidate_id == cid)
        assert res.reachable, res.reason
        at_grasp, at_pregrasp = reports[name].arms[0].capsules(cid)
        assert len(at_grasp) == len(at_pregrasp) == len(reports[name].arms[0].link_names)
        pick[name] = reports[name].hull + at_grasp + at_pregrasp
    gap, _, _ = capsule_clearance(pick["alpha"], pick["beta"])
    assert gap >= 0.5


@pytest.mark.slow
def test_reported_joints_put_the_tool_on_the_grasp(rmap: ReachMap) -> None:
    alpha = default_vehicles()[0]
    cands = pipe_candidates(n_axial=9, end_margin=0.1, angles=(0.0, 0.5, -0.5))
    report = reach_report(alpha, cands, {"bravo": rmap})
    arm_cfg = alpha.arms[0]
    T_world_base = alpha.T_world_vehicle @ arm_cfg.mount.matrix()
    by_id = {c.id: c for c in views(cands)}
    n = 0
    for r in report.arms[0].results:
        if not r.reachable:
            assert r.reason
            continue
        n += 1
        c = by_id[r.candidate_id]
        for joints, pose in ((r.grasp_joints, c.T_frame_grasp), (r.pregrasp_joints, c.T_frame_pregrasp)):
            q = from_reported(np.array(joints), np.array(arm_cfg.zero_offsets), KIN)
            T = T_world_base @ KIN.fk(q)
            assert np.linalg.norm(T[:3, 3] - pose.position.to_numpy()) < 1e-3
            assert abs(abs(T[:3, 2] @ pose.to_matrix()[:3, 2]) - 1.0) < 1e-4
        jaw = report.arms[0].capsules(r.candidate_id)[0][-1]
        assert jaw.name.endswith("link_jaw") and np.allclose(
            jaw.b.to_numpy(), c.T_frame_grasp.position.to_numpy(), atol=1e-3
        )
    assert n >= 3


@pytest.mark.slow
def test_map_pruning_changes_no_answer(rmap: ReachMap, scene_candidates) -> None:
    beta = default_vehicles()[1]
    with_map = reach_report(beta, scene_candidates, {"bravo": rmap}).arms[0].results
    without = reach_report(beta, scene_candidates, {}).arms[0].results
    assert [r.reachable for r in with_map] == [r.reachable for r in without]


@pytest.mark.slow
def test_frame_and_empty_candidates(rmap: ReachMap, scene_candidates) -> None:
    alpha = default_vehicles()[0]
    camera = scene_candidates.model_copy(update={"frame_id": "alpha/camera"})
    with pytest.raises(UnsupportedFrameError, match="alpha/camera"):
        reach_report(alpha, camera, {"bravo": rmap})
    empty = with_rows(scene_candidates, [])
    report = reach_report(alpha, empty, {"bravo": rmap})
    assert report.arms[0].results == () and report.arms[0].reach > 0.8


@pytest.mark.slow
def test_self_collision_rejects_links_in_the_hull(rmap: ReachMap) -> None:
    """Grasps just ahead of the mount and 5 cm above it need the forearm inside the bottom hull."""
    alpha = default_vehicles()[0]
    T_wb = alpha.T_world_vehicle @ alpha.arms[0].mount.matrix()
    up = pipe_candidates(centre=tuple(T_wb[:3, 3] + [0.30, 0.0, -0.05]), length=0.4, n_axial=3, end_margin=0.1)
    results = reach_report(alpha, up, {"bravo": rmap}).arms[0].results
    assert not any(r.reachable for r in results)
    assert any("self-collision" in r.reason and "hull_bottom" in r.reason for r in results)


# ------------------------------------------------------------------------------------------------ execution


def _assignment(report_result, cand) -> ArmAssignment:
    return ArmAssignment(
        vehicle="alpha", arm="bravo", candidate_id=cand.id, T_world_grasp=cand.T_frame_grasp,
        T_world_pregrasp=cand.T_frame_pregrasp, grasp_joints=report_result.grasp_joints,
        pregrasp_joints=report_result.pregrasp_joints, axial=cand.axial, load_share=0.5,
        manipulability=report_result.manipulability, score=0.5,
    )  # fmt: skip


@pytest.mark.slow
def test_execute_plan_steps(rmap: ReachMap, scene_candidates) -> None:
    alpha = default_vehicles()[0]
    res = next(r for r in reach_report(alpha, scene_candidates, {"bravo": rmap}).arms[0].results if r.reachable)
    cand = candidate(scene_candidates, res.candidate_id)
    steps = list(execute_plan_steps(alpha, _assignment(res, cand), alpha.arms[0].home, steps=10))
    assert [s.phase for s in steps[:-1]] == [TaskPhase.APPROACHING] * 10 + [TaskPhase.GRASPING] * 10
    assert steps[-1].done and steps[-1].success and steps[-1].phase == TaskPhase.GRASPED
    assert np.allclose(steps[9].joints, res.pregrasp_joints) and np.allclose(steps[-1].joints, res.grasp_joints)
    moved = cand.T_frame_grasp.model_copy(
        update={"position": cand.T_frame_grasp.position.model_copy(update={"z": cand.T_frame_grasp.position.z + 0.05})}
    )
    bad = _assignment(res, cand).model_copy(update={"T_world_grasp": moved})
    last = list(execute_plan_steps(alpha, bad, alpha.arms[0].home, steps=3))[-1]
    assert last.done and last.success is False and last.phase == TaskPhase.FAILED
    assert last.position_error == pytest.approx(0.05, abs=2e-3)


@pytest.mark.slow
def test_cli_writes_reports(tmp_path: Path, rmap: ReachMap, scene_candidates, capsys) -> None:
    from agents import reach_cli
    from schemas.codec import decode, encode
    from schemas.messages import ReachReport

    path = tmp_path / "cands.json"
    path.write_bytes(encode(scene_candidates))
    parser = argparse.ArgumentParser()
    reach_cli.add_arguments(parser)
    cache = tmp_path / "cache"
    args = parser.parse_args(
        [str(path), "--out-dir", str(tmp_path / "out"), "--cache-dir", str(cache), "--vehicle", "beta"]
    )
    np.savez_compressed(  # reuse the module's map instead of building another
        cache.mkdir() or cache / f"reachmap-{map_key(KIN, ReachMapSpec())}.npz",
        axis_point=rmap.axis_point, h0=rmap.h0, occupied=rmap.occupied, seeds=rmap.seeds,
    )  # fmt: skip
    assert reach_cli.run(args) == 0
    report = decode((tmp_path / "out" / "beta.reach.json").read_bytes(), ReachReport)
    assert report.vehicle == "beta" and "beta" in capsys.readouterr().out
    path.write_bytes(encode(scene_candidates.model_copy(update={"frame_id": "map"})))
    assert reach_cli.run(args) == 1
    assert isinstance(ArmConfig().kinematics(), Bravo7Kinematics)


@pytest.mark.slow
@pytest.mark.parametrize("shift", [0.0003, 0.0008, 0.0015])
def test_warm_started_answers_agree_with_cold_ones(scene_candidates, rmap, shift: float) -> None:  # type: ignore[no-untyped-def]
    """A ReachMemory answer for a slightly moved candidate set equals the cold answer, and costs less IK.

    0.3 mm (what the clean tank's fits move between frames): the remembered joints still solve the poses within
    half the IK tolerance and are kept (FK-checked); 0.8 mm: they seed IK; unreachable answers are reused up
    to 1 mm; 1.5 mm: every candidate is solved again, seeded by the last answers.
    """
    from agents.reach import ReachMemory

    alpha = default_vehicles()[0]
    memory = ReachMemory()
    reach_report(alpha, scene_candidates, {"bravo": rmap}, memory=memory)
    moved = moved_candidates(scene_candidates, shift)
    cold = {r.candidate_id: r for r in reach_report(alpha, moved, {"bravo": rmap}).arms[0].results}
    warm = {r.candidate_id: r for r in reach_report(alpha, moved, {"bravo": rmap}, memory=memory).arms[0].results}
    assert {k: r.reachable for k, r in cold.items()} == {k: r.reachable for k, r in warm.items()}
    assert any(r.reachable for r in warm.values())
    assert (memory.reused > 0) == (shift < 0.001)
    assert memory.verified > 0 if shift < 0.0005 else memory.seeded > 0  # (a stalled IK answer may still pass)
    kin = alpha.arms[0].kinematics()
    T_base = np.linalg.inv(alpha.T_world_vehicle @ alpha.arms[0].mount.matrix())
    by_id = {c.id: c for c in views(moved)}
    for k, r in warm.items():
        if r.reachable:  # every warm joint solution solves the pose asked, not the remembered one
            q = from_reported(np.asarray(r.grasp_joints), alpha.arms[0].zero_offsets, kin)
            p = (T_base @ by_id[k].T_frame_grasp.to_matrix())[:3, 3]
            err = float(np.linalg.norm(kin.fk(q)[:3, 3] - p))
            assert err <= 0.001 and abs(err - r.position_error) < 5e-5  # within tolerance, and reported as it is


@pytest.mark.slow
def test_the_memory_keeps_earlier_sets_so_alternating_halves_come_back_warm(scene_candidates, rmap) -> None:  # type: ignore[no-untyped-def]
    """One half of the candidates asked, then the other half, then the first again (a pipe seen by one vehicle,
    then the other): the third answer is recalled, not solved afresh, and equals the first."""
    from agents.reach import ReachMemory

    alpha = default_vehicles()[0]
    cands = scene_candidates.candidates
    first = with_rows(scene_candidates, slice(None, len(cands) // 2))
    second = with_rows(scene_candidates, slice(len(cands) // 2, None))
    memory = ReachMemory()
    a = reach_report(alpha, first, {"bravo": rmap}, memory=memory).arms[0].results
    reach_report(alpha, second, {"bravo": rmap}, memory=memory)
    recalled = memory.reused + memory.verified
    again = reach_report(alpha, first, {"bravo": rmap}, memory=memory).arms[0].results
    assert memory.reused + memory.verified - recalled == len(first.candidates)  # every answer from memory
    assert [(r.candidate_id, r.reachable) for r in again] == [(r.candidate_id, r.reachable) for r in a]
    assert len(memory.arms["bravo"]) == len(cands)
    small = ReachMemory(capacity=len(second.candidates))
    reach_report(alpha, first, {"bravo": rmap}, memory=small)
    reach_report(alpha, second, {"bravo": rmap}, memory=small)
    assert set(small.arms["bravo"]) == set(second.arrays().ids.tolist())  # the oldest answers go first
