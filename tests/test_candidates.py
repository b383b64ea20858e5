"""Packed grasp candidates: round trips, the numpy columns and views, one error naming the field and the row for
every way a candidate set can be wrong, version 1 refused, and a decode that builds no object per candidate."""

from __future__ import annotations

import gc
import json

import jsonschema
import numpy as np
import pytest
from helpers_candidates import pipe_candidates

from schemas import codec
from schemas.arrays import PackedPoints
from schemas.candidates import CANDIDATE_DTYPE, COLUMNS, CandidateArrays, PackedCandidates
from schemas.geometry import xyzw_to_matrix
from schemas.messages import GraspCandidates, SolveRequest
from services.testing.assignment_instances import make_candidates


def _columns(a: CandidateArrays) -> dict[str, np.ndarray]:
    return {name: getattr(a, name) for name in COLUMNS}


def _wire(cands: GraspCandidates, **change: tuple[int, object]) -> bytes:
    """The message's JSON with record fields changed (field=(row, value)), packed without validating."""
    rec = cands.arrays().records()
    for name, (row, value) in change.items():
        rec[name][row] = value
    packed = PackedPoints.of_records(rec)
    doc = json.loads(codec.encode(cands))
    doc["candidates"] = json.loads(packed.model_dump_json())
    return json.dumps(doc).encode()


def test_a_planner_sized_set_round_trips_bit_for_bit():
    cands = make_candidates(np.random.default_rng(4), 480, 2.5, seq=3)
    back = codec.decode(codec.encode(cands), GraspCandidates)
    assert back == cands
    a, b = cands.arrays(), back.arrays()
    assert len(b) == len(cands.candidates) == 480
    assert np.array_equal(a.ids, b.ids) and np.array_equal(a.values, b.values)
    assert back.candidates.point_stride == CANDIDATE_DTYPE.itemsize == 180


def test_columns_views_and_matrices_agree():
    cands = pipe_candidates(n_axial=4, angles=(0.0, 0.7))
    a = cands.arrays()
    T = a.matrices("grasp")
    assert np.allclose(T[:, :3, :3], xyzw_to_matrix(a.grasp_q_xyzw)) and np.allclose(T[:, :3, 3], a.grasp_xyz)
    assert np.allclose(a.approach(), T[:, :3, 2]) and np.allclose(a.closing(), T[:, :3, 1])
    assert np.array_equal(a.poses("pregrasp"), np.column_stack([a.pregrasp_xyz, a.pregrasp_q_xyzw]))
    c = a.at(5)
    assert c.id == int(a.ids[5]) and c.axial == a.axial[5] and c.total == a.total[5]
    assert np.allclose(c.T_frame_pregrasp.to_matrix(), a.matrices("pregrasp")[5])
    assert a.row(c.id) == 5
    with pytest.raises(KeyError, match="no candidate with id 999"):
        a.row(999)
    with pytest.raises(ValueError, match="read-only"):
        a.axial[0] = 1.0
    sub = a.take([6, 1])
    assert sub.ids.tolist() == [int(a.ids[6]), int(a.ids[1])] and np.array_equal(sub.values, a.values[[6, 1]])


def test_the_columns_are_copied_from_the_callers_arrays():
    cands = pipe_candidates(n_axial=2, angles=(0.0,))
    cols = {k: np.array(v) for k, v in _columns(cands.arrays()).items()}
    a = CandidateArrays.of(ids=[4, 9], **cols)
    cols["axial"][0] = 123.0
    assert a.axial[0] != 123.0


@pytest.mark.parametrize(
    ("change", "kind", "message"),
    [
        ({"grasp_qw": (3, 2.0)}, codec.ValidationFailed, "grasp_q_xyzw: candidate 3 (id 3) must have unit norm"),
        ({"pregrasp_qx": (0, 0.5)}, codec.ValidationFailed, "pregrasp_q_xyzw: candidate 0 (id 0) must have unit"),
        ({"axial": (2, np.nan)}, codec.NonFinite, "axial: candidate 2 (id 2) is not finite: [nan]"),
        ({"grasp_y": (4, np.inf)}, codec.NonFinite, "grasp_xyz: candidate 4 (id 4) is not finite"),
        ({"fit": (1, 1.5)}, codec.ValidationFailed, "fit: candidate 1 (id 1) is 1.5, outside [0, 1]"),
        ({"width": (5, -0.01)}, codec.ValidationFailed, "width: candidate 5 (id 5) is -0.01, must be >= 0"),
        ({"id": (6, 2)}, codec.ValidationFailed, "ids: id 2 appears 2 times"),
    ],
)
def test_a_bad_record_is_refused_naming_its_field_and_row(change, kind, message):
    data = _wire(pipe_candidates(n_axial=3), **change)
    with pytest.raises(kind) as err:
        codec.decode(data, GraspCandidates)
    assert message in str(err.value) and "candidates" in str(err.value)


def test_a_record_layout_that_is_not_the_candidates_is_refused():
    cands = pipe_candidates(n_axial=2)
    doc = json.loads(codec.encode(cands))
    no_width = np.zeros(3, dtype=[(n, t) for n, t in CANDIDATE_DTYPE.descr if n != "width"])
    doc["candidates"] = json.loads(PackedPoints.of_records(no_width).model_dump_json())
    with pytest.raises(codec.ValidationFailed, match=r"candidate records lack the fields \['width'\]"):
        codec.decode(json.dumps(doc).encode(), GraspCandidates)
    f4 = np.zeros(3, dtype=[(n, "<f4" if n == "total" else t) for n, t in CANDIDATE_DTYPE.descr])
    doc["candidates"] = json.loads(PackedPoints.of_records(f4).model_dump_json())
    with pytest.raises(codec.ValidationFailed, match="total is FLOAT32, not FLOAT64"):
        codec.decode(json.dumps(doc).encode(), GraspCandidates)
    doc = json.loads(codec.encode(cands))
    doc["candidates"]["data"] = doc["candidates"]["data"][:-8]  # a truncated buffer
    with pytest.raises(codec.BadArray, match="not a multiple of point_stride 180"):
        codec.decode(json.dumps(doc).encode(), GraspCandidates)


def test_columns_of_the_wrong_length_or_shape_are_named():
    cols = _columns(pipe_candidates(n_axial=5, angles=(0.0,)).arrays())
    ids = np.arange(5)
    with pytest.raises(ValueError, match=r"grasp_xyz has shape \(4, 3\); 5 candidates \(ids\) need \(5, 3\)"):
        CandidateArrays.of(ids=ids, **{**cols, "grasp_xyz": cols["grasp_xyz"][:4]})
    with pytest.raises(ValueError, match=r"total has shape \(6,\); 5 candidates \(ids\) need \(5,\)"):
        CandidateArrays.of(ids=ids, **{**cols, "total": np.ones(6)})
    with pytest.raises(ValueError, match=r"grasp_q_xyzw has shape \(5, 3\)"):
        CandidateArrays.of(ids=ids, **{**cols, "grasp_q_xyzw": cols["grasp_q_xyzw"][:, :3]})
    with pytest.raises(ValueError, match=r"missing \['angle'\]"):
        CandidateArrays.of(ids=ids, **{k: v for k, v in cols.items() if k != "angle"})
    with pytest.raises(ValueError, match="ids must be integers"):
        CandidateArrays.of(ids=ids + 0.5, **cols)
    with pytest.raises(ValueError, match=r"ids: candidate 4 \(id 4294967296\) is outside 0..4294967295"):
        CandidateArrays.of(ids=[0, 1, 2, 3, 2**32], **cols)


def test_version_1_messages_are_refused_as_a_version_mismatch():
    cands = pipe_candidates(n_axial=2, angles=(0.0,))
    doc = json.loads(codec.encode(cands))
    a = cands.arrays()
    doc["schema_version"] = 1
    doc["candidates"] = [{"id": int(a.ids[i]), "axial": float(a.axial[i])} for i in range(len(a))]
    with pytest.raises(codec.VersionMismatch, match=r"GraspCandidates schema_version 1 is not supported .* speaks 2"):
        codec.decode(json.dumps(doc).encode(), GraspCandidates)
    with pytest.raises(codec.VersionMismatch, match="GraspCandidates version 1"):
        codec.model_for("application/json;GraspCandidates/1")
    with pytest.raises(codec.VersionMismatch, match="SolveRequest version 1"):
        codec.model_for("application/json;SolveRequest/1")
    assert codec.encoding_of(GraspCandidates) == "application/json;GraspCandidates/2"
    problem = codec.screen(json.dumps(doc).encode(), "application/json;GraspCandidates/1", GraspCandidates)
    assert isinstance(problem, codec.VersionMismatch)


def test_the_json_schema_describes_the_packed_records():
    schema = codec.json_schema(GraspCandidates)
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$id"] == "twingrasp/GraspCandidates/2"
    packed = schema["$defs"]["PackedCandidates"]
    assert set(packed["properties"]) == {"point_stride", "fields", "data"}
    assert "grasp_qx/qy/qz/qw" in packed["description"] and "float64" in packed["description"]
    cands = make_candidates(np.random.default_rng(1), 20, 2.0)
    jsonschema.validate(json.loads(codec.encode(cands)), schema)
    jsonschema.validate(json.loads(codec.encode(SolveRequest(candidates=cands))), codec.json_schema(SolveRequest))


def test_decoding_builds_no_object_per_candidate():
    """What made the collector workarounds necessary: version 1 left ~10 tracked objects per candidate."""
    data = codec.encode(make_candidates(np.random.default_rng(2), 480, 2.5))
    codec.decode(data, GraspCandidates).arrays()  # warm caches (the record dtype)
    gc.collect()
    before = len(gc.get_objects())
    kept = codec.decode(data, GraspCandidates)
    kept.arrays()
    grown = len(gc.get_objects()) - before
    assert grown < 100, grown
    assert len(kept.candidates) == 480


def test_an_empty_set_keeps_its_layout():
    empty = PackedCandidates.empty()
    assert len(empty) == 0 and not empty and empty.data == b""
    assert [f.name for f in empty.fields] == list(CANDIDATE_DTYPE.names or ())
    back = PackedCandidates.model_validate_json(empty.model_dump_json())
    assert back == empty and len(back.arrays()) == 0 and back.arrays().grasp_xyz.shape == (0, 3)


def test_info_names_a_recorded_channel_this_build_cannot_decode(tmp_path):
    """A recording made before the candidates were packed: ``twingrasp info`` says why its candidates will not
    decode; the decoder refuses them as a VersionMismatch."""
    from mcap.writer import Writer

    from services import mcapfile

    cands = pipe_candidates(n_axial=2, angles=(0.0,))
    doc = {**json.loads(codec.encode(cands)), "schema_version": 1, "candidates": []}
    path = tmp_path / "old.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("GraspCandidates", "jsonschema", b"{}")
        old = writer.register_channel(
            "twingrasp/planner/candidates", "json", schema, {"zenoh_encoding": "application/json;GraspCandidates/1"}
        )
        new = writer.register_channel(
            "twingrasp/planner/candidates2", "json", schema, {"zenoh_encoding": codec.encoding_of(cands)}
        )
        writer.add_message(old, 1, json.dumps(doc).encode(), 1)
        writer.add_message(new, 2, codec.encode(cands), 2)
        writer.finish()
    info = mcapfile.info(path)
    by_topic = {c["topic"]: c for c in info["channels"]}
    assert by_topic["twingrasp/planner/candidates"]["unsupported"] == (
        "GraspCandidates version 1 is not supported (this build speaks 2)"
    )
    assert by_topic["twingrasp/planner/candidates2"]["unsupported"] == ""
    assert "NOT DECODABLE: GraspCandidates version 1" in mcapfile.format_info(info)
    first = next(mcapfile.read_messages(path))
    with pytest.raises(codec.VersionMismatch):
        codec.decode(first.data, first.zenoh_encoding)
