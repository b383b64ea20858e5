"""The codec: round trips of every model (hypothesis) and one typed error for every way bytes can be bad."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest
from factories import agent_state, camera_cloud, service_status
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from schemas import codec
from schemas.arrays import PackedPoints
from schemas.candidates import SCORE_NAMES, CandidateArrays, PackedCandidates
from schemas.geometry import Capsule, Pose, Quaternion, Vector3, matrix_to_xyzw, xyzw_to_matrix
from schemas.messages import (
    GRASP,
    MESSAGE_TYPES,
    PREGRASP,
    ArmAssignment,
    ArmReach,
    AssignmentStatus,
    CandidateReach,
    ErrorReport,
    GraspAssignment,
    GraspCandidates,
    Margin,
    ObjectiveTerms,
    PipeCloud,
    PipeModel,
    PlanRequest,
    ReachQuery,
    ReachReport,
    ShapeKind,
    SolveRequest,
    StageReport,
    pack_links,
)
from schemas.reach import PackedReach, reach_dtype

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
unit = st.floats(0.0, 1.0)
stamps = st.integers(0, 2**63 - 1)
names = st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)


@st.composite
def vectors(draw: st.DrawFn) -> Vector3:
    return Vector3(x=draw(finite), y=draw(finite), z=draw(finite))


@st.composite
def quaternions(draw: st.DrawFn) -> Quaternion:
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    return Quaternion.of_xyzw(q)


@st.composite
def poses(draw: st.DrawFn) -> Pose:
    return Pose(position=draw(vectors()), orientation=draw(quaternions()))


@st.composite
def capsules(draw: st.DrawFn) -> Capsule:
    return Capsule(name=draw(names), a=draw(vectors()), b=draw(vectors()), radius=draw(st.floats(0, 1)))


@st.composite
def packed(draw: st.DrawFn, with_rgb: bool | None = None) -> PackedPoints:
    n = draw(st.integers(0, 50))
    xyz = np.array(draw(st.lists(st.floats(-100, 100, width=32), min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    rgb = None
    if with_rgb if with_rgb is not None else draw(st.booleans()):
        rgb = np.array(draw(st.lists(st.integers(0, 255), min_size=3 * n, max_size=3 * n)), np.uint8).reshape(n, 3)
    return PackedPoints.from_xyz_rgb(xyz, rgb)


@st.composite
def pipe_models(draw: st.DrawFn) -> PipeModel:
    return PipeModel(
        shape=draw(st.sampled_from(list(ShapeKind))),
        method=draw(st.sampled_from(["fit", "pca"])),
        axis_point=draw(vectors()),
        axis_direction=draw(vectors()),
        radius=draw(st.floats(0, 1)),
        length=draw(st.floats(0, 10)),
        ends=(draw(vectors()), draw(vectors())),
        center_of_mass=draw(vectors()),
        visible_arc=draw(st.floats(0, 6.3)),
        residual=draw(st.floats(0, 1)),
        inlier_ratio=draw(unit),
        point_count=draw(st.integers(0, 10**6)),
        note=draw(st.text(max_size=20)),
    )


@st.composite
def grasp_candidates(draw: st.DrawFn) -> GraspCandidates:
    n = draw(st.integers(0, 3))
    grasps, pregrasps = [draw(poses()) for _ in range(n)], [draw(poses()) for _ in range(n)]

    def column(strategy: st.SearchStrategy[float]) -> list[float]:
        return [draw(strategy) for _ in range(n)]

    cands = CandidateArrays.of(
        ids=draw(st.lists(st.integers(0, 2**32 - 1), min_size=n, max_size=n, unique=True)),
        grasp_xyz=np.reshape([p.position.to_numpy() for p in grasps], (n, 3)),
        grasp_q_xyzw=np.reshape([p.orientation.to_xyzw() for p in grasps], (n, 4)),
        pregrasp_xyz=np.reshape([p.position.to_numpy() for p in pregrasps], (n, 3)),
        pregrasp_q_xyzw=np.reshape([p.orientation.to_xyzw() for p in pregrasps], (n, 4)),
        axial=column(finite),
        angle=column(finite),
        width=column(st.floats(0, 1)),
        **{name: column(unit) for name in SCORE_NAMES},
    )
    return GraspCandidates(
        stamp=draw(stamps),
        seq=draw(st.integers(0, 10**9)),
        pipe=draw(pipe_models()),
        candidates=PackedCandidates.of(cands),
        seconds=draw(st.floats(0, 10)),
    )


@st.composite
def reach_reports(draw: st.DrawFn) -> ReachReport:
    joints = draw(st.integers(0, 6))

    def answer(i: int) -> CandidateReach:
        reachable = draw(st.booleans())
        q = st.lists(finite, min_size=joints, max_size=joints).map(tuple) if reachable else st.just(())
        return CandidateReach(
            candidate_id=i,
            reachable=reachable,
            grasp_joints=draw(q),
            pregrasp_joints=draw(q),
            manipulability=draw(st.floats(0, 1)),
            position_error=draw(st.floats(0, 0.1)),
            reason="" if reachable else draw(st.text(max_size=20)),
        )

    results = tuple(answer(i) for i in range(draw(st.integers(0, 3))))
    caps = [
        (r.candidate_id, draw(st.sampled_from([GRASP, PREGRASP])), draw(capsules())) for r in results if r.reachable
    ]
    arm = ArmReach.of(
        arm=draw(names),
        shoulder=draw(vectors()),
        reach=draw(st.floats(0, 2)),
        results=results,
        joints=joints,
        link_names=tuple(c.name for _, _, c in caps),
        links=pack_links(
            np.array([i for i, _, _ in caps]),
            np.array([ph for _, ph, _ in caps]),
            np.arange(len(caps)),
            np.array([c.a.to_numpy() for _, _, c in caps]).reshape(-1, 3),
            np.array([c.b.to_numpy() for _, _, c in caps]).reshape(-1, 3),
            np.array([c.radius for _, _, c in caps]),
        ),
    )
    return ReachReport(
        stamp=draw(stamps),
        vehicle=draw(names),
        candidates_seq=draw(st.integers(0, 100)),
        T_world_vehicle=draw(poses()),
        hull=tuple(draw(st.lists(capsules(), max_size=3))),
        arms=(arm,),
    )


@st.composite
def assignments(draw: st.DrawFn) -> GraspAssignment:
    arms = tuple(
        ArmAssignment(
            vehicle=draw(names),
            arm=draw(names),
            candidate_id=i,
            T_world_grasp=draw(poses()),
            T_world_pregrasp=draw(poses()),
            grasp_joints=(0.1,) * 6,
            pregrasp_joints=(0.2,) * 6,
            axial=draw(finite),
            load_share=draw(unit),
            manipulability=draw(st.floats(0, 1)),
            score=draw(unit),
        )
        for i in range(draw(st.integers(0, 2)))
    )
    return GraspAssignment(
        stamp=draw(stamps),
        status=draw(st.sampled_from(list(AssignmentStatus))),
        arms=arms,
        reasons=tuple(draw(st.lists(st.text(max_size=30), max_size=2))),
        margins=(Margin(constraint="separation", value=draw(finite), limit=1.0),),
        objective=ObjectiveTerms(quality=1.0, load_sharing=-0.1, bending=-0.2, manipulability=0.3, total=1.0),
    )


@st.composite
def pipe_clouds(draw: st.DrawFn) -> PipeCloud:
    points = draw(packed())  # finite coordinates: a cloud with a point can be a found pipe
    return PipeCloud(
        stamp=draw(stamps),
        sources=("alpha",),
        source_stamps=(draw(stamps),),
        found=draw(st.booleans()) and points.count > 0,  # PipeCloud refuses found=true without a finite point
        reason=draw(st.text(max_size=30)),
        points=points,
        stages=(StageReport(name="colour", points_in=10, points_out=3, seconds=draw(st.floats(0, 1))),),
    )


ANY_MESSAGE = st.one_of(
    grasp_candidates(),
    grasp_candidates().map(ReachQuery.of),
    reach_reports(),
    assignments(),
    pipe_clouds(),
    st.builds(PlanRequest, points=packed()),
    st.builds(ErrorReport, service=names, key=names, kind=names, detail=st.text(max_size=40)),
    st.integers(0, 100).map(agent_state),
    st.integers(0, 100).map(service_status),
)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(ANY_MESSAGE)
def test_every_model_round_trips_through_bytes(message):
    data = codec.encode(message)
    back = codec.decode(data, type(message))
    assert back == message
    assert codec.decode(data, codec.encoding_of(message)) == message


@settings(max_examples=30, deadline=None)
@given(grasp_candidates(), reach_reports())
def test_solve_request_nests_messages(cands, report):
    req = SolveRequest(candidates=cands, reports=(report,))
    assert codec.decode(codec.encode(req), SolveRequest) == req


@settings(max_examples=40, deadline=None)
@given(grasp_candidates())
def test_reach_query_carries_each_candidates_id_and_poses(cands):
    q = codec.decode(codec.encode(ReachQuery.of(cands, stamp=7)), ReachQuery)
    a = cands.arrays()
    assert q.count == len(a) and q.candidates_seq == cands.seq and q.stamp == 7
    assert q.ids().tolist() == a.ids.tolist()
    for part, attr in (("grasp", "T_frame_grasp"), ("pregrasp", "T_frame_pregrasp")):
        want = np.array([getattr(a.at(i), attr).to_matrix() for i in range(len(a))]).reshape(-1, 4, 4)
        assert np.allclose(q.matrices(part), want, atol=1e-12)  # type: ignore[arg-type]


def _query_with(**columns: object) -> bytes:
    from schemas.messages import REACH_QUERY_DTYPE

    rec = np.zeros(2, dtype=REACH_QUERY_DTYPE)
    rec["id"] = [1, 2]
    rec["grasp_qw"] = rec["pregrasp_qw"] = 1.0
    for k, v in columns.items():
        rec[k] = v
    q = ReachQuery.model_construct(candidates_seq=0, candidates_stamp=0, poses=PackedPoints.of_records(rec))
    return q.model_dump_json().encode()


@pytest.mark.parametrize(
    ("columns", "problem"),
    [
        ({"grasp_qw": [1.0, 0.5]}, "grasp quaternion of candidate 2 must have unit norm, got norm 0.500000"),
        ({"pregrasp_x": [np.nan, 0.0]}, "poses of candidates [1] are not finite"),
        ({"id": [3, 3]}, "candidate ids repeat"),
    ],
)
def test_a_bad_reach_query_is_refused_with_the_reason(columns, problem):
    with pytest.raises(codec.ValidationFailed, match=re.escape(problem)):
        codec.decode(_query_with(**columns), ReachQuery)


def test_every_message_type_is_covered_by_a_strategy():
    covered = {GraspCandidates, ReachQuery, ReachReport, GraspAssignment, PipeCloud, PlanRequest, ErrorReport}
    covered |= {type(agent_state(0)), type(service_status(0)), SolveRequest, type(camera_cloud(0, 4, 3))}
    assert covered == set(MESSAGE_TYPES)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(packed())
def test_packed_points_round_trip_and_use_the_standard_alphabet(p):
    q = PackedPoints.from_xyz_rgb(p.xyz(), p.rgb())
    assert np.array_equal(q.xyz(), p.xyz(), equal_nan=True)
    text = json.loads(p.model_dump_json())["data"]
    assert text == p.base64() and "-" not in text and "_" not in text  # the URL-safe alphabet would use these
    assert base64.b64decode(text, validate=True) == bytes(p.data) == bytes(q.data)


@settings(max_examples=60, deadline=None)
@given(packed())
def test_packed_points_float32_positions_match_the_float64_ones(p):
    v = p.xyz32()
    assert v.dtype == np.float32 and v.shape == (p.count, 3) and not v.flags.writeable
    assert np.array_equal(v.astype(np.float64), p.xyz(), equal_nan=True)


def test_float32_positions_are_a_view_of_the_camera_layout_and_a_copy_of_any_other():
    xyz = np.arange(12, dtype=np.float64).reshape(4, 3)
    cam = PackedPoints.from_xyz_rgb(xyz, np.zeros((4, 3), np.uint8))
    assert cam.xyz32().base is not None and np.array_equal(cam.xyz32(), xyz)
    rec = np.zeros(4, dtype=[("z", "<f4"), ("x", "<f4"), ("y", "<f8")])  # out of order, one double
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    odd = PackedPoints.of_records(rec)
    assert odd.xyz32().flags.owndata and np.array_equal(odd.xyz32(), xyz)


def test_camera_cloud_keeps_nan_for_missing_points():
    cloud = camera_cloud(1, 8, 6)
    back = codec.decode(codec.encode(cloud), type(cloud))
    assert np.array_equal(back.points.xyz(), cloud.points.xyz(), equal_nan=True)
    assert np.isnan(back.points.xyz()).any()


@settings(max_examples=100, deadline=None)
@given(quaternions(), vectors())
def test_pose_matrix_inverse_is_a_bijection(q, v):
    T = Pose(position=v, orientation=q).to_matrix()
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    back = Pose.of_matrix(T)
    R1, R2 = q.to_matrix(), back.orientation.to_matrix()
    assert np.allclose(R1, R2, atol=1e-9)
    assert np.allclose(xyzw_to_matrix(matrix_to_xyzw(R1)), R1, atol=1e-9)
    T_inv = np.linalg.inv(T)
    assert np.allclose(T_inv @ T, np.eye(4), atol=1e-6)


# ------------------------------------------------------------------------------------ bad bytes


def _cloud_json() -> dict:
    return json.loads(codec.encode(camera_cloud(2, 4, 3)))


def test_not_json():
    with pytest.raises(codec.NotJson, match="not UTF-8 JSON"):
        codec.decode(b"\xff\xfe garbage", type(camera_cloud(0, 2, 2)))
    with pytest.raises(codec.NotJson):
        codec.decode(b'{"stamp": 1', ErrorReport)


def test_unknown_schema_and_version():
    with pytest.raises(codec.UnknownSchema, match="unknown schema 'Nope'"):
        codec.decode(b"{}", "application/json;Nope/1")
    with pytest.raises(codec.UnknownSchema):
        codec.decode(b"{}", "text/plain")
    with pytest.raises(codec.VersionMismatch, match="version 7"):
        codec.decode(b"{}", "application/json;ErrorReport/7")
    d = json.loads(codec.encode(ErrorReport(service="s", key="k", kind="x", detail="d")))
    d["schema_version"] = 2
    with pytest.raises(codec.VersionMismatch, match="schema_version 2"):
        codec.decode(json.dumps(d).encode(), ErrorReport)


def test_missing_and_extra_fields_are_named():
    d = _cloud_json()
    del d["vehicle"]
    with pytest.raises(codec.ValidationFailed, match="vehicle: missing field"):
        codec.decode(json.dumps(d).encode(), type(camera_cloud(0, 2, 2)))
    d = _cloud_json()
    d["colour"] = "yellow"
    with pytest.raises(codec.ValidationFailed, match="colour: extra field"):
        codec.decode(json.dumps(d).encode(), type(camera_cloud(0, 2, 2)))


def test_array_length_not_a_multiple_of_the_stride():
    d = _cloud_json()
    d["points"]["data"] = base64.b64encode(b"\0" * 17).decode()
    with pytest.raises(codec.BadArray, match="not a multiple of point_stride 16"):
        codec.decode(json.dumps(d).encode(), type(camera_cloud(0, 2, 2)))
    d["points"]["data"] = "abc"
    with pytest.raises(codec.BadArray, match="base64"):
        codec.decode(json.dumps(d).encode(), type(camera_cloud(0, 2, 2)))


def test_organised_cloud_needs_width_times_height_points():
    d = _cloud_json()
    d["intrinsics"]["width"] = 5
    with pytest.raises(codec.ValidationFailed, match="needs 15 points, got 12"):
        codec.decode(json.dumps(d).encode(), type(camera_cloud(0, 2, 2)))


def test_non_finite_values_are_rejected_where_not_allowed():
    d = _cloud_json()
    raw = json.dumps(d).replace('"x": 1.0', '"x": NaN', 1).encode()
    with pytest.raises(codec.NonFinite, match="NaN"):
        codec.decode(raw, type(camera_cloud(0, 2, 2)))
    d["T_world_camera"]["position"]["x"] = 1e400  # parsed as inf by json
    with pytest.raises(codec.NonFinite):
        codec.validate(json.loads(json.dumps(d).replace("Infinity", "1e400")), type(camera_cloud(0, 2, 2)))


def test_a_quaternion_must_be_unit():
    with pytest.raises(ValueError, match="unit norm"):
        Quaternion(x=0, y=0, z=0, w=2)


def test_json_schema_of_every_model_is_valid_json_schema():
    import jsonschema

    for model in MESSAGE_TYPES:
        schema = codec.json_schema(model)
        jsonschema.Draft202012Validator.check_schema(schema)
    cloud = json.loads(codec.encode(camera_cloud(3, 4, 3)))
    jsonschema.validate(cloud, codec.json_schema(type(camera_cloud(0, 2, 2))))


def test_messages_are_frozen():
    msg = service_status(1)
    with pytest.raises(Exception, match="frozen"):
        msg.seq = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ({"ax": np.nan}, "link capsules of arm 'bravo' are not finite"),
        ({"radius": -0.1}, "negative radius"),
        ({"link": 3}, "name a link or phase it does not have"),
        ({"phase": 2}, "name a link or phase it does not have"),
    ],
)
def test_bad_link_capsules_in_a_reach_report_are_refused(change, problem):
    from schemas.messages import ArmReach, ReachReport

    one = np.zeros(1)
    cols = {"ax": one, "radius": one + 0.05, "link": one.astype(int), "phase": one.astype(int)}
    cols.update({k: np.array([v]) for k, v in change.items()})
    a = np.column_stack([cols["ax"], one, one])
    links = pack_links(np.array([4]), cols["phase"], cols["link"], a, np.ones((1, 3)), cols["radius"])
    arm = ArmReach.model_construct(
        arm="bravo",
        shoulder=Vector3(x=0, y=0, z=0),
        reach=0.8,
        answers=PackedReach.of(()),
        reasons=(),
        link_names=("a", "b", "c"),
        links=links,
    )
    report = ReachReport.model_construct(
        vehicle="alpha", candidates_seq=0, T_world_vehicle=Pose.identity(), arms=(arm,), hull=()
    )
    with pytest.raises(codec.ValidationFailed, match=re.escape(problem)):
        codec.decode(report.model_dump_json().encode(), ReachReport)


FIXED_REACH = ["candidate_id", "reachable", "manipulability", "position_error"]


def _reach_records(**change: object) -> np.ndarray:
    rec = np.zeros(2, dtype=reach_dtype(6))
    rec["candidate_id"], rec["reachable"], rec["grasp_q2"] = [4, 5], [1, 0], [0.3, 0.0]
    for name, value in change.items():
        rec[name] = value
    return rec


@pytest.mark.parametrize(
    ("records", "problem"),
    [
        (_reach_records(position_error=[np.nan, 0.0]), "not finite"),
        (_reach_records(manipulability=[-0.1, 0.0]), "negative manipulability"),
        (_reach_records(reachable=[2, 0]), "reachable must be 0 or 1"),
        (_reach_records()[[*FIXED_REACH, "grasp_q0"]], "joint fields must be"),
        (_reach_records()[["candidate_id", "manipulability", "position_error"]], "lack the fields ['reachable']"),
    ],
)
def test_bad_reach_answers_are_refused_naming_the_problem(records, problem):
    from schemas.messages import ArmReach, ReachReport

    packed = PackedPoints.of_records(np.ascontiguousarray(records) if records.dtype.names else records)
    answers = PackedReach.model_construct(point_stride=packed.point_stride, fields=packed.fields, data=packed.data)
    arm = ArmReach.model_construct(arm="bravo", shoulder=Vector3(x=0, y=0, z=0), reach=0.8, answers=answers, reasons=())
    report = ReachReport.model_construct(
        vehicle="alpha", candidates_seq=0, T_world_vehicle=Pose.identity(), arms=(arm,), hull=()
    )
    with pytest.raises(codec.DecodeError, match=re.escape(problem)):
        codec.decode(report.model_dump_json().encode(), ReachReport)


def test_reach_answers_round_trip_and_refuse_what_they_cannot_carry():
    from schemas.messages import ArmReach

    ok = CandidateReach(4, True, (0.1,) * 6, (0.2,) * 6, manipulability=0.3, position_error=1e-4)
    no = CandidateReach(5, False, reason="grasp: beyond joint limits (q3 3.30 > 3.14 rad)")
    arm = ArmReach.of(arm="bravo", shoulder=Vector3(x=0, y=0, z=0), reach=0.8, results=(ok, no))
    back = ArmReach.model_validate_json(arm.model_dump_json())
    assert back.results == (ok, no) and back.answers.joints == 6
    assert back.answers.arrays().grasp_joints.shape == (2, 6)
    with pytest.raises(ValueError, match="unreachable answer carries joints"):
        PackedReach.of((CandidateReach(1, False, (0.0,) * 6, (0.0,) * 6),))
    with pytest.raises(ValueError, match="needs 6 grasp and pre-grasp joints"):
        PackedReach.of((ok, CandidateReach(2, True, (0.0,) * 5, (0.0,) * 5)))
    with pytest.raises(ValidationError, match="gives 1 reasons for 2 answers"):
        ArmReach(
            arm="bravo", shoulder=Vector3(x=0, y=0, z=0), reach=0.8, answers=PackedReach.of((ok, no)), reasons=("x",)
        )


def test_a_version_1_reach_report_from_an_old_recording_reads_as_version_2():
    from pathlib import Path

    from services import mcapfile

    path = Path(__file__).resolve().parents[1] / "recordings" / "short_pipe.mcap"  # kept as it was recorded
    olds = [m for m in mcapfile.read_messages(path) if m.schema == "ReachReport" and not m.rejected]
    old = next(m for m in olds if any(r["reachable"] for a in json.loads(m.data)["arms"] for r in a["results"]))
    assert old.zenoh_encoding.endswith("ReachReport/1")
    raw = json.loads(old.data)
    report = codec.decode(old.data, old.zenoh_encoding)
    assert isinstance(report, ReachReport) and report.schema_version == 2
    for arm, arm_v1 in zip(report.arms, raw["arms"], strict=True):
        got = arm.results
        assert [r.candidate_id for r in got] == [r["candidate_id"] for r in arm_v1["results"]]
        assert [r.reachable for r in got] == [r["reachable"] for r in arm_v1["results"]]
        assert [r.reason for r in got] == [r.get("reason", "") for r in arm_v1["results"]]
        for r, r_v1 in zip(got, arm_v1["results"], strict=True):
            assert list(r.grasp_joints) == r_v1.get("grasp_joints", [])
    raw["arms"][0]["results"][0]["manipulability"] = -1.0
    with pytest.raises(codec.DecodeError, match="negative manipulability"):
        codec.decode(json.dumps(raw).encode(), old.zenoh_encoding)
    raw["arms"][0]["results"] = "none"
    with pytest.raises(codec.ValidationFailed, match=r"ReachReport version 1: .*'results' must be a list"):
        codec.decode(json.dumps(raw).encode(), old.zenoh_encoding)
    raw["schema_version"] = 7
    with pytest.raises(codec.VersionMismatch, match="schema_version 7"):
        codec.decode(json.dumps(raw).encode(), ReachReport)
