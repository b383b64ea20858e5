"""services.viz: every conversion validates against Foxglove's published JSON Schemas, and draws what it was given."""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from factories import camera_cloud, service_status
from helpers_candidates import pipe_candidates, views, with_rows
from hypothesis import example, given, settings
from hypothesis import strategies as st

from schemas import topics
from schemas.arrays import PackedPoints
from schemas.candidates import PackedCandidates
from schemas.geometry import Capsule, Pose, Quaternion, Vector3, xyzw_to_matrix
from schemas.messages import (
    AgentState,
    ArmAssignment,
    ArmState,
    AssignmentStatus,
    GraspAssignment,
    GraspCandidates,
    Health,
    ObjectiveTerms,
    PipeCloud,
    ShapeKind,
)
from services import viz

PREFIX = "tgviz"
DATA = Path(__file__).parent / "data" / "foxglove"
STAMP = 1_700_000_123_456_789_012


def _published(name: str) -> dict[str, Any]:
    return json.loads((DATA / f"{name.removeprefix('foxglove.')}.json").read_text())


def _strict(schema: Any) -> Any:
    """The schema with ``additionalProperties: false`` on every object, so a misspelt field fails too."""
    if isinstance(schema, dict):
        out = {k: _strict(v) for k, v in schema.items()}
        if "properties" in out:
            out["additionalProperties"] = False
        return out
    if isinstance(schema, list):
        return [_strict(v) for v in schema]
    return schema


def _without_docs(schema: Any) -> Any:
    if isinstance(schema, dict):
        return {k: _without_docs(v) for k, v in schema.items() if k not in ("description", "$comment")}
    if isinstance(schema, list):
        return [_without_docs(v) for v in schema]
    return schema


VALIDATORS = {
    name: jsonschema.Draft202012Validator(_strict(_published(name)))
    for name in ("foxglove.PointCloud", "foxglove.SceneUpdate", "foxglove.FrameTransforms")
}


def check(out: list[viz.VizMessage]) -> dict[str, dict[str, Any]]:
    """Validate every message (as the JSON that goes on the wire) and return payloads by viz topic name."""
    by_name = {}
    for m in out:
        assert m.topic.startswith(f"{PREFIX}/viz/"), m.topic
        name = m.topic.removeprefix(f"{PREFIX}/viz/")
        assert viz.VIZ_TOPICS[name] == m.schema_name
        wire = json.loads(json.dumps(m.payload, allow_nan=False))
        VALIDATORS[m.schema_name].validate(wire)
        by_name[name] = wire
    return by_name


def rot(q: dict[str, float]) -> np.ndarray:
    return xyzw_to_matrix(np.array([q["x"], q["y"], q["z"], q["w"]]))


def vec(v: dict[str, float]) -> np.ndarray:
    return np.array([v["x"], v["y"], v["z"]])


# ------------------------------------------------------------------------------------------------ schemas


@pytest.mark.parametrize("name", sorted(VALIDATORS))
def test_runtime_schemas_are_the_published_ones(name: str) -> None:
    published = _published(name)
    jsonschema.Draft202012Validator.check_schema(published)
    assert published["title"] == name
    assert viz.FOXGLOVE_SCHEMAS[name] == _without_docs(published)


def test_strict_validation_catches_a_misspelt_field() -> None:
    (msg,) = viz.to_foxglove(topics.PIPE.key(PREFIX), pipe_cloud(np.zeros((3, 3))), PREFIX)
    bad = dict(msg.payload, point_strides=16)
    with pytest.raises(jsonschema.ValidationError):
        VALIDATORS["foxglove.PointCloud"].validate(bad)


# ------------------------------------------------------------------------------------------- point cloud


def pipe_cloud(xyz: np.ndarray, rgb: np.ndarray | None = None) -> PipeCloud:
    return PipeCloud(
        stamp=STAMP,
        sources=("alpha",),
        source_stamps=(STAMP,),
        found=len(xyz) > 0,  # found=true needs a finite point (issue 12); an empty cloud is "no pipe"
        points=PackedPoints.from_xyz_rgb(xyz, rgb),
        stages=(),
    )


@settings(max_examples=25, deadline=None)
@given(n=st.integers(0, 300), colours=st.booleans(), seed=st.integers(0, 2**16))
def test_pipe_cloud_keeps_every_point(n: int, colours: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0.0, 2.0, (n, 3))
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8) if colours else None
    out = check(viz.to_foxglove(topics.PIPE.key(PREFIX), pipe_cloud(xyz, rgb), PREFIX))
    cloud = out["pipe_cloud"]
    assert cloud["timestamp"] == {"sec": STAMP // 10**9, "nsec": STAMP % 10**9}
    assert cloud["frame_id"] == "world"
    raw = base64.b64decode(cloud["data"], validate=True)
    assert len(raw) == n * cloud["point_stride"]
    # decode the way Foxglove does: by the advertised fields, not by our own model
    dtype = np.dtype(
        {
            "names": [f["name"] for f in cloud["fields"]],
            "formats": [{7: "<f4", 1: "u1"}[f["type"]] for f in cloud["fields"]],
            "offsets": [f["offset"] for f in cloud["fields"]],
            "itemsize": cloud["point_stride"],
        }
    )
    rec = np.frombuffer(raw, dtype=dtype)
    np.testing.assert_allclose(np.column_stack([rec["x"], rec["y"], rec["z"]]), xyz.astype(np.float32))
    if colours:
        np.testing.assert_array_equal(np.column_stack([rec["red"], rec["green"], rec["blue"]]), rgb)


# -------------------------------------------------------------------------------------------- candidates


def test_candidates_draw_the_pipe_and_one_arrow_per_candidate() -> None:
    cands = pipe_candidates(n_axial=7)
    out = check(viz.to_foxglove(topics.CANDIDATES.key(PREFIX), cands, PREFIX))
    (pipe,) = out["pipe_model"]["entities"]
    (cyl,) = pipe["cylinders"]
    p = cands.pipe
    e0, e1 = p.ends[0].to_numpy(), p.ends[1].to_numpy()
    np.testing.assert_allclose(vec(cyl["pose"]["position"]), 0.5 * (e0 + e1), atol=1e-9)
    np.testing.assert_allclose(rot(cyl["pose"]["orientation"])[:, 2], p.axis_direction.to_numpy(), atol=1e-9)
    assert cyl["size"] == pytest.approx({"x": 2 * p.radius, "y": 2 * p.radius, "z": p.length})

    scene = out["candidates"]
    assert scene["deletions"][0]["type"] == viz.DELETE_ALL  # candidates of the previous plan go
    ents = {e["id"]: e for e in scene["entities"]}
    assert set(ents) == {f"candidate/{c.id}" for c in views(cands)} and len(ents) == 7 * 5
    for c in views(cands):
        (arrow,) = ents[f"candidate/{c.id}"]["arrows"]
        tail, tip = c.T_frame_pregrasp.position.to_numpy(), c.T_frame_grasp.position.to_numpy()
        np.testing.assert_allclose(vec(arrow["pose"]["position"]), tail)
        standoff = np.linalg.norm(tip - tail)
        np.testing.assert_allclose(rot(arrow["pose"]["orientation"])[:, 0], (tip - tail) / standoff, atol=1e-9)
        assert arrow["shaft_length"] + arrow["head_length"] == pytest.approx(standoff)


def test_candidate_ids_are_stable() -> None:
    full = pipe_candidates(n_axial=5)
    part = with_rows(full, slice(3, 9)).model_copy(update={"seq": 7})
    ids_full = [
        e["id"] for e in check(viz.to_foxglove(topics.CANDIDATES.key(PREFIX), full, PREFIX))["candidates"]["entities"]
    ]
    ids_again = [
        e["id"] for e in check(viz.to_foxglove(topics.CANDIDATES.key(PREFIX), full, PREFIX))["candidates"]["entities"]
    ]
    ids_part = [
        e["id"] for e in check(viz.to_foxglove(topics.CANDIDATES.key(PREFIX), part, PREFIX))["candidates"]["entities"]
    ]
    assert ids_full == ids_again
    assert len(set(ids_full)) == len(ids_full)
    assert ids_part == ids_full[3:9]


def test_no_candidates_and_no_cylinder_say_why() -> None:
    cands = pipe_candidates()
    pipe = cands.pipe.model_copy(update={"shape": ShapeKind.PLANE, "note": "flat: 2 of 3 extents > 0.5 m"})
    empty = GraspCandidates(pipe=pipe, candidates=PackedCandidates.empty(), note="no cylinder to grasp", stamp=STAMP)
    out = check(viz.to_foxglove(topics.CANDIDATES.key(PREFIX), empty, PREFIX))
    (model,) = out["pipe_model"]["entities"]
    assert model["cylinders"] == []
    assert "flat: 2 of 3" in model["texts"][0]["text"]
    (none,) = out["candidates"]["entities"]
    assert "no cylinder to grasp" in none["texts"][0]["text"]


# --------------------------------------------------------------------------------------------------- plan


def arm_assignment(vehicle: str, y: float) -> ArmAssignment:
    q = Quaternion.of_matrix(np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))  # z = world z
    return ArmAssignment(
        vehicle=vehicle,
        arm="bravo",
        candidate_id=3,
        T_world_grasp=Pose(position=Vector3(x=2.0, y=y, z=3.0), orientation=q),
        T_world_pregrasp=Pose(position=Vector3(x=2.0, y=y, z=2.85), orientation=q),
        grasp_joints=(0.0,) * 6,
        pregrasp_joints=(0.0,) * 6,
        axial=y + 1.25,
        load_share=0.5,
        manipulability=0.02,
        score=0.9,
    )


def optimal_plan() -> GraspAssignment:
    return GraspAssignment(
        stamp=STAMP,
        seq=4,
        status=AssignmentStatus.OPTIMAL,
        arms=(arm_assignment("alpha", -0.6), arm_assignment("beta", 0.6)),
        objective=ObjectiveTerms(quality=1.8, load_sharing=0.0, bending=-0.1, manipulability=0.3, total=2.0),
        vehicles=("alpha", "beta"),
        solver="HIGHS",
    )


def test_optimal_plan_draws_each_arm_grasp() -> None:
    plan = optimal_plan()
    scene = check(viz.to_foxglove(topics.PLAN.key(PREFIX), plan, PREFIX))["plan"]
    assert scene["deletions"][0]["type"] == viz.DELETE_ALL
    ents = {e["id"]: e for e in scene["entities"]}
    assert set(ents) == {"plan/alpha/bravo", "plan/beta/bravo", "plan/status"}
    for arm in plan.arms:
        ent = ents[f"plan/{arm.vehicle}/bravo"]
        (line,) = ent["lines"]
        ends = [vec(p) for p in line["points"]]
        np.testing.assert_allclose(ends[0], arm.T_world_pregrasp.position.to_numpy())
        np.testing.assert_allclose(ends[1], arm.T_world_grasp.position.to_numpy())
        (arrow,) = ent["arrows"]
        np.testing.assert_allclose(rot(arrow["pose"]["orientation"])[:, 0], [0.0, 0.0, 1.0], atol=1e-9)
    assert "optimal" in ents["plan/status"]["texts"][0]["text"]


@pytest.mark.parametrize("status", [AssignmentStatus.INFEASIBLE, AssignmentStatus.ERROR, AssignmentStatus.WITHDRAWN])
def test_a_plan_that_is_not_optimal_deletes_the_old_one_and_says_why(status: AssignmentStatus) -> None:
    reasons = ("clearance alpha-beta 0.21 m < 0.50 m for every pair",)
    plan = GraspAssignment(stamp=STAMP + 1, seq=5, status=status, reasons=reasons, missing=("beta",))
    scene = check(viz.to_foxglove(topics.PLAN.key(PREFIX), plan, PREFIX))["plan"]
    assert scene["deletions"] == [
        {"timestamp": {"sec": (STAMP + 1) // 10**9, "nsec": (STAMP + 1) % 10**9}, "type": viz.DELETE_ALL, "id": ""}
    ]
    (status_entity,) = scene["entities"]  # nothing of any arm survives
    assert status_entity["id"] == "plan/status"
    text = status_entity["texts"][0]["text"]
    assert status.value in text and reasons[0] in text and "beta" in text


# ----------------------------------------------------------------------------------------------- vehicles

coord = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


@settings(max_examples=30, deadline=None)
@given(a=point, b=point, r=st.floats(0.01, 0.3), yaw=st.floats(-3.1, 3.1))
@example(a=(0.0, 6.103515625e-05, 2.0), b=(0.0, 0.0, 0.0), r=0.25, yaw=0.0)  # 2 m down, 3e-5 rad off: was a flip
def test_vehicle_capsules_and_frames(a: tuple[float, ...], b: tuple[float, ...], r: float, yaw: float) -> None:
    pa, pb = np.array(a), np.array(b)
    hull = (Capsule(name="hull", a=Vector3.of(pa), b=Vector3.of(pb), radius=r),)
    link = Capsule(name="link_1", a=Vector3.of(pb), b=Vector3.of(pb + np.array([0.3, 0.0, 0.0])), radius=0.05)
    q = Quaternion.of_xyzw([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    state = AgentState(
        stamp=STAMP,
        vehicle="alpha",
        T_world_vehicle=Pose(position=Vector3(x=1.0, y=2.0, z=3.0), orientation=q),
        arms=(
            ArmState(arm="bravo", joint_names=("j1",), joints=(0.0,), T_vehicle_armbase=Pose.identity(), links=(link,)),
        ),
        hull=hull,
        health=Health.DEGRADED,
    )
    out = check(viz.to_foxglove(topics.STATE.key(PREFIX, vehicle="alpha"), state, PREFIX))
    (ent,) = out["vehicles"]["entities"]
    assert ent["id"] == "vehicle/alpha"
    assert ent["lifetime"]["sec"] > 0 or ent["lifetime"]["nsec"] > 0
    degenerate = np.linalg.norm(pb - pa) <= 1e-9
    assert len(ent["cylinders"]) == (1 if degenerate else 2)
    assert len(ent["spheres"]) == (1 if degenerate else 2) + 2
    if not degenerate:
        cyl = ent["cylinders"][0]
        c, z = vec(cyl["pose"]["position"]), rot(cyl["pose"]["orientation"])[:, 2]
        half = 0.5 * cyl["size"]["z"]
        np.testing.assert_allclose(c - half * z, pa, atol=1e-6)
        np.testing.assert_allclose(c + half * z, pb, atol=1e-6)
        assert cyl["size"]["x"] == pytest.approx(2 * r)
    assert "degraded" in ent["texts"][0]["text"]
    tf = {t["child_frame_id"]: t for t in out["tf"]["transforms"]}
    assert tf["alpha/base_link"]["parent_frame_id"] == "world"
    assert tf["alpha/base_link"]["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert tf["alpha/base_link"]["rotation"]["z"] == pytest.approx(np.sin(yaw / 2))
    assert tf["alpha/bravo/base"]["parent_frame_id"] == "alpha/base_link"
    up = rot(tf[viz.WORLD_UP]["rotation"])  # world_up's axes in world (NED): north, west, up
    np.testing.assert_allclose(up, np.diag([1.0, -1.0, -1.0]), atol=1e-12)


# ------------------------------------------------------------------------------------------------ routing


def test_what_is_not_drawn_gives_nothing() -> None:
    cloud = pipe_cloud(np.zeros((2, 3)))
    assert viz.to_foxglove(topics.STATUS.key(PREFIX, service="planner"), service_status(0), PREFIX) == []
    assert viz.to_foxglove(topics.PIPE.key("other"), cloud, PREFIX) == []  # another mission
    assert viz.to_foxglove(topics.PLAN_QUERY.key(PREFIX), pipe_candidates(), PREFIX) == []  # a reply, not the topic
    assert len(viz.to_foxglove(topics.PIPE.key(PREFIX), cloud, PREFIX)) == 1


def test_a_camera_cloud_is_drawn_in_world_from_every_second_pixel_of_every_second_row() -> None:
    cam = camera_cloud(3, width=8, height=6, vehicle="beta")
    (vm,) = viz.to_foxglove(topics.CAMERA.key(PREFIX, vehicle="beta"), cam, PREFIX)
    assert vm.topic == viz.camera_viz_topic(PREFIX, "beta") == f"{PREFIX}/viz/camera/beta"
    assert vm.schema_name == "foxglove.PointCloud"
    VALIDATORS[vm.schema_name].validate(json.loads(vm.encode()))
    p = vm.payload
    assert p["frame_id"] == "world" and p["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    rec = cam.points.to_records().reshape(6, 8)[::2, ::2].reshape(-1)
    rec = rec[np.isfinite(rec["z"])]
    assert base64.b64decode(p["data"]) == rec.tobytes() and p["point_stride"] == 16
    assert 0 < len(rec) <= 12
    assert viz.to_foxglove(topics.CAMERA.key("other", vehicle="beta"), cam, PREFIX) == []  # another mission


def test_viz_topic_names() -> None:
    assert viz.viz_topic("twingrasp", "plan") == "twingrasp/viz/plan"
    with pytest.raises(KeyError, match="no viz topic"):
        viz.viz_topic("twingrasp", "plans")
    assert set(viz.VIZ_TOPICS.values()) == set(viz.FOXGLOVE_SCHEMAS)


def test_a_recording_of_the_viz_channels_reads_back_valid(tmp_path: Path) -> None:
    """What the recorder does with ``to_foxglove``: one jsonschema schema per name, one json channel per topic."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    state = AgentState(vehicle="beta", T_world_vehicle=Pose.identity(), arms=(), stamp=STAMP)
    inputs = [
        (topics.PIPE.key(PREFIX), pipe_cloud(np.ones((5, 3)))),
        (topics.CANDIDATES.key(PREFIX), pipe_candidates(n_axial=3)),
        (topics.PLAN.key(PREFIX), optimal_plan()),
        (topics.STATE.key(PREFIX, vehicle="beta"), state),
    ]
    path = tmp_path / "viz.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema_ids: dict[str, int] = {}
        channel_ids: dict[str, int] = {}
        for key, msg in inputs:
            for vm in viz.to_foxglove(key, msg, PREFIX):
                if vm.schema_name not in schema_ids:
                    data = json.dumps(viz.FOXGLOVE_SCHEMAS[vm.schema_name]).encode()
                    schema_ids[vm.schema_name] = writer.register_schema(vm.schema_name, "jsonschema", data)
                if vm.topic not in channel_ids:
                    channel_ids[vm.topic] = writer.register_channel(vm.topic, "json", schema_ids[vm.schema_name])
                writer.add_message(channel_ids[vm.topic], STAMP, json.dumps(vm.payload).encode(), STAMP)
        writer.finish()

    seen = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            VALIDATORS[schema.name].validate(json.loads(message.data))
            seen[channel.topic] = schema.name
    assert seen == {viz.viz_topic(PREFIX, n): s for n, s in viz.VIZ_TOPICS.items()}
