"""Statistics of a simulated camera cloud against its raycast ground truth (fast and stereo camera alike).

- valid share: pixels with a point among the pixels whose ray hit a surface (1 - hole share);
- pipe coverage: pixels labelled pipe in the frame among the pixels whose ray hit the pipe;
- depth error against range: median and p90 of ``|z - z_true|`` per bin of true depth;
- disparity quantisation: with ``d = fx * baseline / z``, the share of points on the matcher's 1/16 px grid and
  the share whose sub-pixel part lies in [0.25, 0.75) px (about half for an unbiased estimate; SGBM's
  sub-pixel fit is drawn towards whole pixels, "pixel locking").

Pixels covered by marine snow (``exclude``) are left out of all of them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from agents.camera import Frame, raycast
from agents.scene import Label, Tank
from schemas.messages import CameraIntrinsics

RANGE_EDGES: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0)  # bins of true depth [m]


@dataclass(frozen=True)
class Truth:
    """What each pixel's ray hits, without noise, dropouts or snow."""

    z: np.ndarray  # (H, W) float64 depth in the camera frame [m], inf where the ray hits nothing
    label: np.ndarray  # (H, W) int32 Label of the surface hit, NONE where nothing


@dataclass(frozen=True)
class RangeBin:
    lo: float  # [m]
    hi: float  # [m]
    n: int  # points in the bin
    median: float  # median |z - z_true| [m], NaN when empty
    p90: float  # 90th percentile [m], NaN when empty


@dataclass(frozen=True)
class CloudStats:
    hits: int  # pixels whose ray hit a surface (not snow-covered)
    valid: int  # of those, pixels with a point
    pipe_pixels: int  # pixels whose ray hit the pipe (not snow-covered)
    pipe_labelled: int  # of those, pixels labelled pipe in the frame
    bins: tuple[RangeBin, ...]

    @property
    def valid_share(self) -> float:
        return self.valid / self.hits if self.hits else float("nan")

    @property
    def pipe_coverage(self) -> float:
        return self.pipe_labelled / self.pipe_pixels if self.pipe_pixels else float("nan")


def truth(tank: Tank, T_world_camera: np.ndarray, intr: CameraIntrinsics) -> Truth:
    """The ground truth of a camera at ``T_world_camera``: one ray per pixel, no noise."""
    rc = raycast(tank, T_world_camera, intr)
    z = np.where(rc.ok, rc.depth, np.inf).reshape(intr.height, intr.width)
    label = np.where(rc.ok, tank.labels[rc.gid], int(Label.NONE)).astype(np.int32)
    return Truth(z=z, label=label.reshape(intr.height, intr.width))


def cloud_stats(
    frame: Frame, gt: Truth, exclude: np.ndarray | None = None, edges: tuple[float, ...] = RANGE_EDGES
) -> CloudStats:
    """Hole share, pipe coverage and depth error by range of ``frame`` against ``gt``; ``exclude`` (H, W) bool
    pixels (snow) are left out."""
    keep = np.isfinite(gt.z) if exclude is None else np.isfinite(gt.z) & ~exclude
    valid = frame.valid & keep
    pipe = keep & (gt.label == Label.PIPE)
    err = np.abs(frame.xyz[..., 2].astype(np.float64) - gt.z)
    bins = []
    for lo, hi in itertools.pairwise(edges):
        e = err[valid & (gt.z >= lo) & (gt.z < hi)]
        med, p90 = (float(np.median(e)), float(np.percentile(e, 90))) if e.size else (float("nan"), float("nan"))
        bins.append(RangeBin(lo, hi, int(e.size), med, p90))
    return CloudStats(
        hits=int(keep.sum()),
        valid=int(valid.sum()),
        pipe_pixels=int(pipe.sum()),
        pipe_labelled=int((pipe & (frame.label == Label.PIPE)).sum()),
        bins=tuple(bins),
    )


def pipe_depth_error(frame: Frame, gt: Truth) -> tuple[float, float]:
    """Median and p90 of ``|z - z_true|`` [m] over the pixels labelled pipe (NaN when there are none)."""
    sel = (frame.label == Label.PIPE) & (gt.label == Label.PIPE) & frame.valid
    e = np.abs(frame.xyz[..., 2].astype(np.float64) - gt.z)[sel]
    if e.size == 0:
        return float("nan"), float("nan")
    return float(np.median(e)), float(np.percentile(e, 90))


def disparity_quantisation(frame: Frame, fb: float) -> tuple[float, float]:
    """(share of points whose disparity ``fb / z`` [px] is on the 1/16 px grid, share whose sub-pixel part is in
    [0.25, 0.75)) over the valid points; ``fb`` = fx * baseline [px m]."""
    z = frame.xyz[..., 2][frame.valid].astype(np.float64)
    if z.size == 0:
        return float("nan"), float("nan")
    d = fb / z
    sixteenths = d * 16.0
    on_grid = np.abs(sixteenths - np.rint(sixteenths)) < 0.02
    frac = d - np.floor(d)
    return float(on_grid.mean()), float(((frac >= 0.25) & (frac < 0.75)).mean())
