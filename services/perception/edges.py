"""A stereo matcher's pipe edges, put back where the left image's colours show them.

A block matcher gives a pixel the disparity of the strongest texture in its window, so near an object's
outline the depth is carried over the edge: a band of the background beside the pipe comes out at the pipe's
depth (fattening), and where the matcher's aggregation runs across the edge, a band of the pipe's own pixels
gets the background's depth instead. In the simulator's stereo camera (OpenCV SGBM, 5 px window) the pipe's
image mask at 1 m ran 2-5 px low at its top edge and up to 20 px wide at its bottom in turbid water, where the
wall has little texture for the matcher to hold on to. The planner reads the radius off the outline at stereo
ranges, so the radius came out 5-17 mm wide and the jaw refused the pipe.

The colours are the left camera's own pixels, so they show the true outline. For each stereo view of the pipe
that has colours: a colour model of the pipe (the mask's pixels well inside it) and one of what surrounds it
(a ring of pixels 10-24 px beyond the mask). A pixel within 8 px of the mask is read as a blend of the pipe's
colour, shaded, and the surroundings'. It is the pipe's when the pipe covers more than half of it, its shading
is plausible, the blend explains its colour, and it is connected to the core. Mask pixels that are not the
pipe's are dropped (the fattened band). Pipe-coloured pixels outside the mask are added: with their own depth
when it lies near their measured neighbours', and, when it is another surface's (over the largest expected
radius away), moved along their own rays onto the cylinder that found the pipe, or to their neighbours' median
depth where that cylinder is not near it. That is a colour-guided completion of the edge, and the stage's note
counts each kind. Holes stay holes, and gaps that the mask encloses are left alone. A view whose colour models
do not separate, or whose mask is too thin for a core, is left as it is. So is every view without a stereo
baseline or without colours: colour never decides whether there is a pipe, only where its edges are.

Measured: `benchmarks/RESULTS.md`, "A stereo camera's pipe edges placed by its colours".
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import binary_fill_holes
from scipy.spatial import cKDTree

from schemas.messages import CameraCloud, CameraIntrinsics, PipeModel
from services.perception.config import PerceptionConfig
from services.perception.detect import StageLog
from services.planner.noise import ray_ranges

_CORE_ERODE = (6, 4, 2)  # px: the core is the mask eroded by the first of these that leaves MIN_CORE pixels
_MIN_CORE = 200  # pixels of the pipe's colour model
_MIN_RING = 200  # pixels of the surroundings' colour model
_RING = (10, 24)  # px: the surroundings are the pixels this far beyond the mask (past any band the matcher moved)
_ZONE = 8  # px: pixels this near the mask are judged by their colour
_REGULARISE = 4.0  # added to each colour covariance's diagonal [(0-255)^2]: sensor noise of about 2 levels
_MIN_SEPARATION = 2.5  # Mahalanobis distance between the two models' means, their covariances averaged
_SHADE = (0.3, 1.5)  # a pipe pixel's colour is its mean's times a factor in this range (shading, highlights)
_OFF_LINE = 0.5  # a pixel is the pipe's only within this share of the means' distance from the plane of blends
_FILL_NEIGHBOURS = 5  # measured pipe pixels whose median depth fills a pixel
_MAX_REMOVED = 0.5  # a refinement that drops more of the mask than this share is not trusted
_MAX_ADDED = 1.0  # nor one that adds more pixels than this share of the mask


@dataclass(frozen=True)
class ViewEdges:
    """One view's refinement: which of its pipe points stay, the points added, and what was done."""

    keep: np.ndarray  # (n,) bool over the view's pipe points
    added_camera: np.ndarray  # (m, 3) float64 points added, camera frame [m]
    added_rgb: np.ndarray  # (m, 3) uint8
    note: str


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _colour_model(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance (regularised) of (N, 3) float colours."""
    return x.mean(axis=0), np.cov(x.T) + _REGULARISE * np.eye(3)


def _separation(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    """Mahalanobis distance between two colour models' means, their covariances averaged."""
    d = a[0] - b[0]
    return float(np.sqrt(d @ np.linalg.solve(0.5 * (a[1] + b[1]), d)))


def _unchanged(n: int, why: str) -> ViewEdges:
    return ViewEdges(np.ones(n, dtype=bool), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), why)


def _model_depth(model: tuple[np.ndarray, np.ndarray, float], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n,) depth where the rays (x, y, 1) of the camera frame first meet the cylinder (c, d, r) given in that frame,
    or where they pass nearest its axis when they miss it (:func:`~services.planner.noise.ray_ranges`)."""
    c, d, r = model
    u = np.c_[x, y, np.ones_like(x)]
    norm = np.linalg.norm(u, axis=1)
    t, _ = ray_ranges(c, d, r, np.zeros_like(u), u / norm[:, None])
    return t / norm  # a ray's range over its length per unit of depth


def _pixels(p: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(n,) rows and columns of the pixels of (n, 3) camera-frame points (-1 behind the camera)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        front = p[:, 2] > 0
        z = np.where(front, p[:, 2], 1.0)
        cols = np.where(front, np.rint(p[:, 0] / z * intr.fx + intr.cx), -1).astype(np.int64)
        rows = np.where(front, np.rint(p[:, 1] / z * intr.fy + intr.cy), -1).astype(np.int64)
    return rows, cols


def _pipe_coloured(colour: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray | None, str, float]:
    """Which pixels of the crop belong to the pipe by their (H, W, 3) float ``colour``, given its uint8 ``mask``:
    the pixels near the mask nearer the pipe's colour than the surroundings', connected to the mask's core.
    None and why when the colours cannot say; else the separation of the two colour models too."""
    core = np.zeros(mask.shape, dtype=bool)
    for radius in _CORE_ERODE:
        core = cv2.erode(mask, _disk(radius)).astype(bool)
        if core.sum() >= _MIN_CORE:
            break
    if core.sum() < _MIN_CORE:
        return None, f"the mask is too thin for a colour core ({int(core.sum())} pixels)", 0.0
    ring = cv2.dilate(mask, _disk(_RING[1])).astype(bool) & ~cv2.dilate(mask, _disk(_RING[0])).astype(bool)
    if ring.sum() < _MIN_RING:
        return None, f"too little around the pipe to model ({int(ring.sum())} pixels)", 0.0
    pipe, around = _colour_model(colour[core]), _colour_model(colour[ring])
    sep = _separation(pipe, around)
    if sep < _MIN_SEPARATION:
        return None, f"its colours do not stand out from what surrounds it (separation {sep:.1f})", sep
    zone = cv2.dilate(mask, _disk(_ZONE)).astype(bool)
    # Each pixel is read as a blend of the pipe's mean colour, shaded by some factor, and the surroundings':
    # c - s = a f p - a s, solved for (a f, a) by least squares. It is the pipe's when the pipe covers more than
    # half of it (a > 0.5: an edge pixel goes to whichever covers more of it; a likelihood ratio would hand the
    # blends and the shaded limb to the broader model, and the outline would run short by a pixel a side), when
    # its shading is plausible, and when the blend explains its colour (a speck of marine snow, another object:
    # far off the plane of blends).
    p_mean, s_mean = pipe[0], around[0]
    basis = np.c_[p_mean, -s_mean]
    rel = colour[zone] - s_mean
    x = np.linalg.pinv(basis) @ rel.T  # (2, n): a f, a
    share = x[1]
    shade = np.divide(x[0], share, out=np.zeros_like(share), where=np.abs(share) > 1e-9)
    off = np.linalg.norm(rel - (basis @ x).T, axis=1)
    like = np.zeros_like(zone)
    plausible = (shade > _SHADE[0]) & (shade < _SHADE[1])
    like[zone] = (share > 0.5) & plausible & (off < _OFF_LINE * float(np.linalg.norm(p_mean - s_mean)))
    _, labels = cv2.connectedComponents(like.astype(np.uint8), connectivity=4)
    touching = np.unique(labels[core & like])
    return np.isin(labels, touching[touching > 0]), "", sep


def _neighbour_agreement(z: np.ndarray, tree: cKDTree, k: int, tolerance: float) -> float:
    """How far a measured pipe pixel's depth may lie from the median of its k nearest measured neighbours' and
    still be the pipe's: 3 x the RMS of that gap over up to 2000 of them (an RMS, since the depth is terraced).
    ``z`` (M,) the measured pixels' depths, ``tree`` their pixel coordinates."""
    if z.size < 2:
        return 0.0
    probe = np.arange(0, z.size, max(1, z.size // 2000))
    nn = tree.query(tree.data[probe], k=min(k + 1, z.size))[1]
    gap = np.abs(z[probe] - np.median(z[nn[:, 1:]], axis=1))
    gap = gap[gap <= tolerance]
    return min(tolerance, 3.0 * float(np.sqrt(np.mean(gap**2)))) if gap.size else 0.0


def refine_view(xyz_cam: np.ndarray, rgb: np.ndarray, rows: np.ndarray, cols: np.ndarray, depth_tolerance: float,
                model: tuple[np.ndarray, np.ndarray, float] | None = None) -> ViewEdges:  # fmt: skip
    """Refine one view: ``xyz_cam`` (H, W, 3) and ``rgb`` (H, W, 3) uint8 its organised cloud in its camera's
    frame, ``rows`` and ``cols`` (n,) the pixel of each of the pipe's n points of this view (-1: not in the
    image), ``model`` the cylinder that found them (axis point, direction, radius, camera frame) if known.

    A pipe-coloured pixel outside the mask (not in a gap the mask encloses) is added with its own depth when
    that lies near its measured neighbours' (a point of the pipe the selection left out); when it lies more
    than ``depth_tolerance`` [m] from theirs (the matcher carried another surface's depth onto it) it is moved
    along its own ray to where that meets ``model``, or to its neighbours' median depth where the model is
    further than ``depth_tolerance`` from that or not known. Holes stay holes."""
    h, w = xyz_cam.shape[:2]
    n = rows.shape[0]
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    if inside.sum() < _MIN_CORE:
        return _unchanged(n, f"{int(inside.sum())} pixels: too few to judge")
    vi, ui = rows[inside].astype(np.int64), cols[inside].astype(np.int64)
    # everything happens in the mask's bounding box grown by the ring
    pad = _RING[1] + 1
    r0, r1 = max(0, int(vi.min()) - pad), min(h, int(vi.max()) + pad + 1)
    c0, c1 = max(0, int(ui.min()) - pad), min(w, int(ui.max()) + pad + 1)
    mask = np.zeros((r1 - r0, c1 - c0), np.uint8)
    mask[vi - r0, ui - c0] = 1
    kept, why, sep = _pipe_coloured(rgb[r0:r1, c0:c1].astype(np.float64), mask)
    if kept is None:
        return _unchanged(n, why)
    inmask = mask.astype(bool)
    m, removed = int(mask.sum()), int((inmask & ~kept).sum())
    depth = xyz_cam[r0:r1, c0:c1, 2]
    closed = binary_fill_holes(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _disk(_ZONE)).astype(bool))
    fv, fu = np.nonzero(kept & ~closed & (depth > 0))  # NaN compares False: holes stay holes
    if removed > _MAX_REMOVED * m or fv.size > _MAX_ADDED * m:
        return _unchanged(n, f"not trusted: it would drop {removed} and add up to {fv.size} of {m} pixels")
    keep = np.ones(n, dtype=bool)
    keep[np.flatnonzero(inside)] = kept[vi - r0, ui - c0]
    mv, mu = np.nonzero(kept & inmask & (depth > 0))
    added_cam, given, with_own = np.zeros((0, 3)), 0, 0
    if fv.size and mv.size:
        k = min(_FILL_NEIGHBOURS, mv.size)
        tree = cKDTree(np.c_[mv, mu])
        zm = depth[mv, mu].astype(np.float64)
        around = np.median(zm[tree.query(np.c_[fv, fu], k=k)[1].reshape(fv.size, k)], axis=1)
        measured = depth[fv, fu].astype(np.float64)
        gap = np.abs(measured - around)
        moved = gap > depth_tolerance
        near = gap <= _neighbour_agreement(zm, tree, k, depth_tolerance)
        zf = np.where(moved, around, measured)
        own = xyz_cam[r0:r1, c0:c1][fv, fu].astype(np.float64)  # each pixel's ray: its own point, scaled
        if model is not None:
            on_model = _model_depth(model, own[:, 0] / measured, own[:, 1] / measured)
            zf = np.where(moved & (np.abs(on_model - around) <= depth_tolerance), on_model, zf)
        use = moved | near
        fv, fu = fv[use], fu[use]
        added_cam = own[use] * (zf[use] / measured[use])[:, None]
        given, with_own = int(moved.sum()), int(near.sum())
    added_rgb = rgb[r0:r1, c0:c1][fv, fu] if added_cam.shape[0] else np.zeros((0, 3), np.uint8)
    note = (
        f"{removed} of {m} pixels dropped (the surroundings' colour); pipe-coloured pixels added: {given} whose "
        f"depth was another surface's, placed on the pipe, and {with_own} with their own depth; colour separation "
        f"{sep:.1f}"
    )
    return ViewEdges(keep, added_cam, added_rgb, note)


def model_in_frame(model: PipeModel | None, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The cylinder of ``model`` (axis point, direction, radius) in the frame of the camera at pose ``T`` (4, 4),
    for :func:`refine_view`; None without a model."""
    if model is None:
        return None
    R, t = T[:3, :3], T[:3, 3]
    return (model.axis_point.to_numpy() - t) @ R, model.axis_direction.to_numpy() @ R, model.radius


def refine_edges(
    points: np.ndarray, colours: np.ndarray, source: np.ndarray, clouds: list[CameraCloud], depth_tolerance: float,
    model: PipeModel | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """The pipe's world-frame ``points`` (N, 3), their ``colours`` (N, 3) uint8 and ``source`` (N,) (the index
    into ``clouds`` of the cloud each came from) with every stereo view's edges refined (:func:`refine_view`),
    and one note per stereo view with colours. Views of other sensors are returned as they are."""
    keep = np.ones(points.shape[0], dtype=bool)
    new_xyz, new_rgb, new_src, notes = [points], [colours], [source], []
    for k, cloud in enumerate(clouds):
        intr = cloud.intrinsics
        if not cloud.stereo_baseline or cloud.points.count != intr.width * intr.height:
            continue
        rgb = cloud.points.rgb()
        if rgb is None:
            continue
        mine = np.flatnonzero(source == k)
        T = cloud.T_world_camera.to_matrix()
        R, t = T[:3, :3], T[:3, 3]
        pipe_cam = (points[mine] - t) @ R  # world -> camera: R^T (p - t), row-wise
        xyz = cloud.points.xyz32().reshape(intr.height, intr.width, 3)
        rows, cols = _pixels(pipe_cam, intr)
        cam_model = model_in_frame(model, T)
        view = refine_view(xyz, rgb.reshape(intr.height, intr.width, 3), rows, cols, depth_tolerance, cam_model)
        keep[mine] = view.keep
        notes.append(f"{cloud.vehicle}: {view.note}")
        if view.added_camera.shape[0]:
            new_xyz.append(view.added_camera @ R.T + t)
            new_rgb.append(view.added_rgb)
            new_src.append(np.full(view.added_camera.shape[0], k, dtype=source.dtype))
    new_xyz[0], new_rgb[0], new_src[0] = points[keep], colours[keep], source[keep]
    return np.concatenate(new_xyz), np.concatenate(new_rgb), np.concatenate(new_src), notes


def stereo_edges(
    points: np.ndarray, colours: np.ndarray | None, source: np.ndarray, clouds: list[CameraCloud],
    cfg: PerceptionConfig, log: StageLog,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`refine_edges` as a stage of perception: only with colours, only when the config's ``stereo_edges``
    is on and some cloud is a stereo matcher's. A pixel's depth counts as another surface's beyond the largest
    expected radius from its neighbours'. Logged as the stage "stereo edges" with each view's note."""
    if not cfg.stereo_edges or colours is None or not points.shape[0] or not any(c.stereo_baseline for c in clouds):
        return points, colours, source
    log.start()
    out, rgb, src, notes = refine_edges(points, colours, source, clouds, cfg.prior.radius[1], log.model)
    if notes:
        log.done("stereo edges", points.shape[0], out.shape[0], "; ".join(notes))
    return out, rgb, src
