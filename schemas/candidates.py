"""Grasp candidates packed as arrays: one little-endian record per candidate, in Foxglove's PointCloud layout.

A planner makes hundreds of candidates per frame. As separate models they cost thousands of small objects per
message (and made the cyclic garbage collector a measurable part of every decode); packed, a message carries
one base64 string and a consumer reads numpy columns. :class:`CandidateArrays` is the numpy side (what the
planner builds and what the assignment, the vehicles and the viewers read), :class:`PackedCandidates` the wire
side, and :class:`Candidate` a view of one candidate for the few places that want one.

Grasp frame (the tool point frame of the jaw at the grasp): origin on the pipe axis, z along the approach
(towards the pipe), y along the jaw's closing direction, x = y x z, parallel to the pipe axis. So the approach
and the closing direction are columns of the grasp orientation and are not stored apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

import numpy as np
import numpy.lib.recfunctions as rfn
from pydantic import PrivateAttr, model_validator

from schemas.arrays import ColumnsCache, NumericType, PackedPoints, check_field_types
from schemas.geometry import Pose, Quaternion, Vector3, xyzw_to_matrix

POSE_FIELDS = ("x", "y", "z", "qx", "qy", "qz", "qw")
SCORE_NAMES = ("support", "fit", "com", "normal", "total")
_SCALARS = ("axial", "angle", "width", *SCORE_NAMES)
CANDIDATE_DTYPE = np.dtype(
    [("id", "<u4")]
    + [(f"grasp_{f}", "<f8") for f in POSE_FIELDS]
    + [(f"pregrasp_{f}", "<f8") for f in POSE_FIELDS]
    + [(n, "<f8") for n in _SCALARS]
)
MAX_ID = 2**32 - 1  # ids travel as uint32 (foxglove.NumericType has no 64-bit integers)
UNIT_TOLERANCE = 1e-3  # |norm - 1| allowed of a quaternion, as schemas.geometry.Quaternion


@dataclass(frozen=True, eq=False)
class Candidate:
    """One candidate of a set, as plain values (a view for the few places that want one at a time)."""

    id: int
    T_frame_grasp: Pose  # grasp pose (tool point frame) in the candidates' frame [m]
    T_frame_pregrasp: Pose  # pre-grasp pose, backed off along -approach by the standoff [m]
    axial: float  # position along the axis from ends[0] [m]
    angle: float  # approach angle about the axis [rad]
    width: float  # jaw opening needed [m]
    support: float
    fit: float
    com: float
    normal: float
    total: float  # the weighted score the assignment uses, in [0, 1]

    @property
    def approach(self) -> np.ndarray:
        """(3,) unit approach direction (the grasp frame's z), candidates' frame."""
        return self.T_frame_grasp.to_matrix()[:3, 2]

    @property
    def closing(self) -> np.ndarray:
        """(3,) unit jaw closing direction (the grasp frame's y), candidates' frame."""
        return self.T_frame_grasp.to_matrix()[:3, 1]

    def scores(self) -> dict[str, float]:
        return {n: getattr(self, n) for n in SCORE_NAMES}


# The float columns of a candidate, in record order after the id: name -> (first column, width).
COLUMNS: dict[str, tuple[int, int]] = {
    "grasp_xyz": (0, 3),
    "grasp_q_xyzw": (3, 4),
    "pregrasp_xyz": (7, 3),
    "pregrasp_q_xyzw": (10, 4),
    **{n: (14 + k, 1) for k, n in enumerate(_SCALARS)},
}
_FLOAT_NAMES = tuple(CANDIDATE_DTYPE.names or ())[1:]  # record field of each float column
_NAME_OF_COLUMN = [name for name, (_, w) in COLUMNS.items() for _ in range(w)]
_N_FLOATS = len(_FLOAT_NAMES)
_QUATERNIONS = [COLUMNS[q][0] + k for q in ("grasp_q_xyzw", "pregrasp_q_xyzw") for k in range(4)]
_SCORES = slice(COLUMNS["support"][0], COLUMNS["total"][0] + 1)
_WIDTH = COLUMNS["width"][0]
_BIG = np.finfo(np.float64).max
# Bounds of each float column: finite everywhere, width >= 0, scores in [0, 1].
_LOW = np.array([0.0 if n == "width" or n in SCORE_NAMES else -_BIG for n in _NAME_OF_COLUMN])
_HIGH = np.array([1.0 if n in SCORE_NAMES else _BIG for n in _NAME_OF_COLUMN])


@cache
def _float_offset(dtype: np.dtype) -> int | None:
    """Byte offset of the float columns when a record layout holds them as consecutive float64 in column order
    (the layout ``CandidateArrays.records`` writes), else None."""
    fields: dict[str, Any] = dict(dtype.fields or {})
    first = fields[_FLOAT_NAMES[0]][1]
    f8 = np.dtype("<f8")
    for k, name in enumerate(_FLOAT_NAMES):
        dt, off = fields[name][:2]
        if dt != f8 or off != first + 8 * k:
            return None
    return int(first)


def _float_view(rec: np.ndarray) -> np.ndarray | None:
    """(N, 22) float64 view of the records' float columns, or None when the layout does not allow one."""
    first = _float_offset(rec.dtype)
    if first is None:
        return None
    if rec.shape[0] == 0:
        return np.zeros((0, _N_FLOATS))
    return np.ndarray((rec.shape[0], _N_FLOATS), np.dtype("<f8"), rec.data, first, (rec.dtype.itemsize, 8))


def _ro(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class CandidateArrays:
    """A candidate set as read-only numpy columns, one row per candidate, every pose in the candidates' frame.

    ``ids`` (N,) int64 and ``values`` (N, 22) float64 hold everything; the named columns are views of
    ``values``: ``grasp_xyz`` (N, 3) grasp origins (the tool point: on the axis, or short of it along the
    approach on a wide pipe) [m], ``grasp_q_xyzw`` (N, 4) grasp orientations, ``pregrasp_xyz`` and
    ``pregrasp_q_xyzw`` the pre-grasp poses, ``axial`` (N,) position along
    the axis from ends[0] [m], ``angle`` (N,) approach angle about the axis [rad], ``width`` (N,) jaw opening
    needed [m], and the scores in [0, 1] ``support``, ``fit``, ``com``, ``normal``, ``total`` (N,).

    Validated on construction: every number finite, quaternions of unit norm, scores in [0, 1], widths >= 0,
    ids distinct and within uint32. An error names the field and the row (and the row's id).
    """

    __slots__ = ("_uint32_ids", "ids", "values")

    def __init__(self, ids: np.ndarray, values: np.ndarray) -> None:
        ids = np.asarray(ids)
        if ids.ndim != 1:
            raise ValueError(f"ids must be (N,), got shape {ids.shape}")
        if ids.size and not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"ids must be integers, got {ids.dtype}")
        values = np.array(values, dtype=np.float64)  # a copy: the caller's array may change afterwards
        if values.shape != (ids.shape[0], _N_FLOATS):
            raise ValueError(f"values has shape {values.shape}; {ids.shape[0]} ids need ({ids.shape[0]}, {_N_FLOATS})")
        self._uint32_ids = ids.dtype.kind == "u" and ids.dtype.itemsize <= 4  # in range by their type
        self.ids = _ro(ids.astype(np.int64))
        self.values = _ro(values)
        self._check()

    @classmethod
    def of(cls, ids: object, **columns: object) -> CandidateArrays:
        """From named columns (every one of ``COLUMNS``), each (N,) or (N, width); a shape that does not fit
        the ids is named."""
        ids_a = np.asarray(ids)
        n = ids_a.shape[0] if ids_a.ndim else -1
        missing = [c for c in COLUMNS if c not in columns]
        unknown = [c for c in columns if c not in COLUMNS]
        if missing or unknown:
            raise ValueError(f"candidate columns missing {missing}, unknown {unknown}")
        values = np.empty((max(n, 0), _N_FLOATS))
        for name, (first, width) in COLUMNS.items():
            a = np.asarray(columns[name], dtype=np.float64)
            want = (n,) if width == 1 else (n, width)
            if a.shape != want:
                raise ValueError(f"{name} has shape {a.shape}; {n} candidates (ids) need {want}")
            values[:, first : first + width] = a.reshape(n, width)
        return cls(ids_a, values)

    def _where(self, bad: np.ndarray) -> tuple[int, str]:
        """Row and column name of the first True in a (N, 22) mask."""
        i, j = (int(x) for x in np.argwhere(bad)[0])
        return i, _NAME_OF_COLUMN[j]

    def _row(self, i: int) -> str:
        return f"candidate {i} (id {int(self.ids[i])})"

    def _check(self) -> None:
        ids, v = self.ids, self.values
        if not self._uint32_ids and ids.size and (ids.min() < 0 or ids.max() > MAX_ID):
            i = int(np.flatnonzero((ids < 0) | (ids > MAX_ID))[0])
            raise ValueError(f"ids: {self._row(i)} is outside 0..{MAX_ID} (ids travel as uint32)")
        if v.size and not (np.isfinite(v.sum()) and v[:, _SCORES].min() >= 0 and v[:, _SCORES].max() <= 1
                           and v[:, _WIDTH].min() >= 0):  # fmt: skip
            ok = (v >= _LOW) & (v <= _HIGH)  # False for NaN and infinities too
            if not ok.all():  # else a finite sum overflowed
                i, j = (int(x) for x in np.argwhere(~ok)[0])
                name = _NAME_OF_COLUMN[j]
                first, width = COLUMNS[name]
                if not np.isfinite(v[i, j]):
                    raise ValueError(f"{name}: {self._row(i)} is not finite: {v[i, first : first + width].tolist()}")
                rule = "must be >= 0" if name == "width" else "outside [0, 1]"
                raise ValueError(f"{name}: {self._row(i)} is {v[i, j]:.6g}, {rule}")
        q = v[:, _QUATERNIONS].reshape(-1, 2, 4)
        sq = np.einsum("nki,nki->nk", q, q)  # |norm - 1| <= tol  <=>  (1 - tol)^2 <= norm^2 <= (1 + tol)^2
        off = (sq < (1 - UNIT_TOLERANCE) ** 2) | (sq > (1 + UNIT_TOLERANCE) ** 2)
        if off.any():
            i, k = (int(x) for x in np.argwhere(off)[0])
            name = ("grasp_q_xyzw", "pregrasp_q_xyzw")[k]
            raise ValueError(f"{name}: {self._row(i)} must have unit norm, got norm {np.sqrt(sq[i, k]):.6f}")
        if ids.size > 1 and not (ids[1:] > ids[:-1]).all():  # the planner's ids come sorted
            s = np.sort(ids)
            same = np.flatnonzero(s[1:] == s[:-1])
            if same.size:
                dup = int(s[same[0]])
                raise ValueError(f"ids: id {dup} appears {int((ids == dup).sum())} times")

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def _col(self, name: str) -> np.ndarray:
        first, width = COLUMNS[name]
        return self.values[:, first] if width == 1 else self.values[:, first : first + width]

    grasp_xyz = property(lambda self: self._col("grasp_xyz"), doc="(N, 3) grasp origins [m]")
    grasp_q_xyzw = property(lambda self: self._col("grasp_q_xyzw"), doc="(N, 4) grasp orientations, x y z w")
    pregrasp_xyz = property(lambda self: self._col("pregrasp_xyz"), doc="(N, 3) pre-grasp origins [m]")
    pregrasp_q_xyzw = property(lambda self: self._col("pregrasp_q_xyzw"), doc="(N, 4) pre-grasp orientations")
    axial = property(lambda self: self._col("axial"), doc="(N,) position along the axis from ends[0] [m]")
    angle = property(lambda self: self._col("angle"), doc="(N,) approach angle about the axis [rad]")
    width = property(lambda self: self._col("width"), doc="(N,) jaw opening needed [m]")
    support = property(lambda self: self._col("support"), doc="(N,) share of the footprint on surface points")
    fit = property(lambda self: self._col("fit"), doc="(N,) 1 - local fit residual / tolerance")
    com = property(lambda self: self._col("com"), doc="(N,) 1 - |axial distance to the CoM| / half length")
    normal = property(lambda self: self._col("normal"), doc="(N,) agreement of approach and surface normals")
    total = property(lambda self: self._col("total"), doc="(N,) weighted score the assignment uses, [0, 1]")

    @classmethod
    def empty(cls) -> CandidateArrays:
        return cls(np.zeros(0, np.int64), np.zeros((0, _N_FLOATS)))

    @classmethod
    def of_records(cls, rec: np.ndarray) -> CandidateArrays:
        """From structured records holding the fields of ``CANDIDATE_DTYPE`` (any layout)."""
        floats = _float_view(rec)
        if floats is None:
            floats = rfn.structured_to_unstructured(rec[list(_FLOAT_NAMES)], dtype=np.float64)
        return cls(rec["id"], floats.reshape(-1, _N_FLOATS))

    def records(self) -> np.ndarray:
        """(N,) structured array of ``CANDIDATE_DTYPE``."""
        rec = np.empty(len(self), dtype=CANDIDATE_DTYPE)
        rec["id"] = self.ids
        view = _float_view(rec)
        assert view is not None  # CANDIDATE_DTYPE's floats are consecutive
        view[...] = self.values
        return rec

    def take(self, rows: np.ndarray | list[int]) -> CandidateArrays:
        """The candidates at ``rows`` (indices or a boolean mask), in that order."""
        idx = np.asarray(rows)
        return CandidateArrays(self.ids[idx], self.values[idx])

    def replace(self, **columns: object) -> CandidateArrays:
        """A copy with some named columns replaced."""
        values = self.values.copy()
        for name, a in columns.items():
            first, width = COLUMNS[name]
            values[:, first : first + width] = np.asarray(a, dtype=np.float64).reshape(len(self), width)
        return CandidateArrays(self.ids, values)

    def poses(self, part: Literal["grasp", "pregrasp"]) -> np.ndarray:
        """(N, 7) rows x y z qx qy qz qw of the grasp or pre-grasp poses."""
        first = COLUMNS[f"{part}_xyz"][0]
        return self.values[:, first : first + 7]

    def matrices(self, part: Literal["grasp", "pregrasp"]) -> np.ndarray:
        """(N, 4, 4) T_frame_grasp or T_frame_pregrasp of every candidate."""
        T = np.zeros((len(self), 4, 4))
        T[:, :3, :3] = xyzw_to_matrix(self._col(f"{part}_q_xyzw"))
        T[:, :3, 3] = self._col(f"{part}_xyz")
        T[:, 3, 3] = 1.0
        return T

    def approach(self) -> np.ndarray:
        """(N, 3) unit approach directions (the grasp frames' z)."""
        return xyzw_to_matrix(self.grasp_q_xyzw)[:, :, 2].reshape(-1, 3)

    def closing(self) -> np.ndarray:
        """(N, 3) unit jaw closing directions (the grasp frames' y)."""
        return xyzw_to_matrix(self.grasp_q_xyzw)[:, :, 1].reshape(-1, 3)

    def row(self, candidate_id: int) -> int:
        """The row of a candidate id; KeyError when the set has no such candidate."""
        hit = np.flatnonzero(self.ids == candidate_id)
        if hit.size == 0:
            raise KeyError(f"no candidate with id {candidate_id}")
        return int(hit[0])

    def at(self, i: int) -> Candidate:
        """The candidate in row ``i``."""

        def pose(xyz: np.ndarray, q: np.ndarray) -> Pose:
            x, y, z = xyz.tolist()
            qx, qy, qz, qw = q.tolist()
            return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))

        return Candidate(
            id=int(self.ids[i]),
            T_frame_grasp=pose(self.grasp_xyz[i], self.grasp_q_xyzw[i]),
            T_frame_pregrasp=pose(self.pregrasp_xyz[i], self.pregrasp_q_xyzw[i]),
            **{n: float(self._col(n)[i]) for n in _SCALARS},
        )


_LAYOUT = {name: NumericType.UINT32 if name == "id" else NumericType.FLOAT64 for name in CANDIDATE_DTYPE.names or ()}


class PackedCandidates(PackedPoints):
    """Grasp candidates, one packed record per candidate (fields below, any offsets), standard base64 in ``data``.

    Fields: id uint32 (stable: axial index * angular bins + angular index); grasp_x/y/z [m] and
    grasp_qx/qy/qz/qw (T_frame_grasp: the tool point frame at the grasp, z the approach, y the closing
    direction, x along the pipe axis); pregrasp_x/.../qw (T_frame_pregrasp, backed off along -approach by the
    standoff); axial (along the axis from ends[0]) [m]; angle (approach angle about the axis) [rad]; width
    (jaw opening needed) [m]; support, fit, com, normal, total (scores in [0, 1], total the weighted one the
    assignment uses); every field but id float64, every pose in the candidates' frame.
    """

    _columns: ColumnsCache[CandidateArrays] = PrivateAttr(default_factory=ColumnsCache)

    @model_validator(mode="after")
    def _check_candidates(self) -> PackedCandidates:
        have = {f.name: f.type for f in self.fields}
        check_field_types("candidate", have, _LAYOUT)
        unknown = [n for n in have if n not in _LAYOUT]
        if unknown:
            raise ValueError(f"candidate records have unknown fields {unknown}")
        self.arrays()
        return self

    def arrays(self) -> CandidateArrays:
        """The candidates as numpy columns (decoded once)."""
        return self._columns.get(self.data, lambda: CandidateArrays.of_records(self.to_records()))

    def __len__(self) -> int:
        return self.count

    @classmethod
    def of(cls, arrays: CandidateArrays) -> PackedCandidates:
        """Pack a candidate set."""
        packed = PackedPoints.of_records(arrays.records())
        return cls(point_stride=packed.point_stride, fields=packed.fields, data=packed.data)

    @classmethod
    def empty(cls) -> PackedCandidates:
        return cls.of(CandidateArrays.empty())
