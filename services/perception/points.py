"""Array helpers of the perception pipeline: readable views of camera clouds, poses applied column by column,
boxes, and the PipeCloud's packed points."""

from __future__ import annotations

import numpy as np

from schemas.arrays import PackedPoints
from schemas.messages import CameraCloud
from services.perception.errors import MalformedCloudError


def cloud_arrays(cloud: CameraCloud) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 camera-frame positions and (N, 3) uint8 colours or None (after :func:`cloud_view`)."""
    try:
        return cloud.points.xyz(), cloud.points.rgb()
    except (KeyError, ValueError) as exc:
        raise MalformedCloudError(f"cloud from {cloud.vehicle!r} has unreadable points: {exc}") from exc


def cloud_view(cloud: object) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 camera-frame positions (a view of the decoded message, no copy) and its records;
    raises MalformedCloudError for anything but a readable CameraCloud."""
    if not isinstance(cloud, CameraCloud):
        raise MalformedCloudError(f"perceive_clouds takes CameraCloud messages, got {type(cloud).__name__}")
    try:
        return cloud.points.xyz32(), cloud.points.to_records()
    except (KeyError, ValueError) as exc:
        raise MalformedCloudError(f"cloud from {cloud.vehicle!r} has unreadable points: {exc}") from exc


def in_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the (N, 3) points inside the axis-aligned box [lo, hi], one column at a time."""
    x = p[:, 0]
    keep = (x >= lo[0]) & (x <= hi[0])
    idx = np.flatnonzero(keep)
    for k in (1, 2):
        c = p[idx, k]
        idx = idx[(c >= lo[k]) & (c <= hi[k])]
    return idx


def to_world(p: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points moved by the (4, 4) pose T, column by column (no BLAS call: a matrix product
    on a loaded machine spends more time spinning up its threads than computing)."""
    out = np.empty((p.shape[0], 3))
    x, y, z = (p[:, k].astype(np.float64) for k in range(3))
    for k in range(3):
        out[:, k] = T[k, 0] * x + T[k, 1] * y + T[k, 2] * z + T[k, 3]
    return out


def part_index(parts: list[np.ndarray]) -> np.ndarray:
    """(sum N_i,) uint8: for each row of the concatenated (N_i, 3) parts, the index of the part it came from."""
    return np.concatenate([np.full(x.shape[0], i, dtype=np.uint8) for i, x in enumerate(parts)])


def pack(points: np.ndarray, colours: np.ndarray | None, source: np.ndarray) -> PackedPoints:
    """Points x, y, z float32, colours when known, and the uint8 index of the camera that saw each point."""
    dt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colours is not None:
        dt += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    rec = np.zeros(points.shape[0], dtype=[*dt, ("source", "u1")])
    for k, name in enumerate("xyz"):
        rec[name] = points[:, k]
    if colours is not None:
        rec["red"], rec["green"], rec["blue"], rec["alpha"] = colours[:, 0], colours[:, 1], colours[:, 2], 255
    rec["source"] = source
    return PackedPoints.of_records(rec)


def stereo_baselines(clouds: list[CameraCloud]) -> tuple[float, ...]:
    """A PipeCloud's ``baselines`` for its source clouds: each one's stereo baseline [m] (0 where its depth is not a
    stereo matcher's or not known), or () when none is known."""
    if not any(c.stereo_baseline for c in clouds):
        return ()
    return tuple(c.stereo_baseline or 0.0 for c in clouds)
