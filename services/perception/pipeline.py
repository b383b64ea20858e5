"""The perception pipeline: from camera clouds to the pipe's points, geometry first.

Stages in order, each configured by :class:`PerceptionConfig`:

    finite -> guard (size) -> units -> range -> colour (a per-point score, not a filter) -> voxel
    -> planes (support and background, RANSAC, noise-aware band) -> outliers -> cluster
    -> shape (cylinder evidence of each cluster against the priors; see :mod:`.objects`) -> band

Colour does not cut the cloud: a beige table passes a yellow window, a yellowed pipe under water may fail it.
It only raises or lowers the score of a cluster that the geometry accepts. The range window applies to clouds
in a sensor frame (the sensor at the origin); for a cloud in a map frame it is off and the working volume
comes from the data (see :mod:`services.perception.cloud_io`).

What raises and what does not: arrays that are not a point cloud at all (wrong rank or width, xyz and rgb of
different lengths, non-numeric) raise :class:`MalformedCloudError`. Everything else -- an empty or all-NaN
cloud, one too large (with ``guard.oversize='reject'``), one in millimetres, no pipe in view, a planar patch
of the right colour -- returns ``found=False`` with a reason that has numbers; oversize clouds with
``'subsample'`` are thinned (warning).

The geometric stages (voxel to shape) are :mod:`.detect`; a stream of frames tracks the last pipe found
(:mod:`.track`) between full detections; :mod:`.points` has the array helpers both use.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.geometry import Vector3
from schemas.messages import CameraCloud, PipeCloud, StageReport
from services.perception import stages as st
from services.perception.config import PerceptionConfig
from services.perception.detect import StageLog, detect, image_thinning
from services.perception.edges import model_in_frame, refine_view, stereo_edges
from services.perception.errors import MalformedCloudError
from services.perception.points import cloud_arrays, cloud_view, pack, part_index, stereo_baselines, to_world
from services.perception.track import Selected, SelectionMemo, memo_key, perceive_tracked, same_cloud, tracking_due

__all__ = ["SegmentResult", "SelectionMemo", "perceive_clouds", "precision_recall", "segment"]


@dataclass
class SegmentResult:
    """Outcome of :func:`segment`."""

    indices: np.ndarray  # (M,) int64, indices of the pipe points in the (flattened) input
    points: np.ndarray  # (M + K, 3) float64, the pipe points, input frame: the M input points, then K placed
    colors: np.ndarray | None  # (M + K, 3) uint8, or None without colours
    found: bool
    reason: str  # when not found: why, with numbers
    stages: list[StageReport] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    placed: int = 0  # K: pipe-coloured pixels of a stereo frame moved along their rays onto the pipe (edges.py)


def _check_arrays(xyz: object, rgb: object | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float and (N, 3) uint8 views of the inputs, or MalformedCloudError."""
    a = np.asarray(xyz)
    if a.dtype.kind not in "fiu":
        raise MalformedCloudError(f"xyz must be numeric, got dtype {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 3:  # organised (H, W, 3): flattened row-major
        a = a.reshape(-1, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise MalformedCloudError(f"xyz must be (N, 3) or (H, W, 3), got shape {a.shape}")
    if a.dtype.kind in "iu":
        a = a.astype(np.float64)
    if rgb is None:
        return a, None
    c = np.asarray(rgb)
    if c.ndim == 3 and c.shape[2] == 3:
        c = c.reshape(-1, 3)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] != a.shape[0]:
        raise MalformedCloudError(f"rgb must be ({a.shape[0]}, 3) to match xyz, got shape {c.shape}")
    if c.dtype.kind == "f":  # Open3D-style colours in [0, 1], or 0-255 stored as floats
        c = np.nan_to_num(c)
        scale = 255.0 if c.size == 0 or float(c.max()) <= 1.0 else 1.0
        c = np.clip(np.rint(c * scale), 0, 255)
    elif c.dtype.kind not in "iu":
        raise MalformedCloudError(f"rgb must be numeric, got dtype {c.dtype}")
    elif c.dtype != np.uint8:
        c = np.clip(c, 0, 255)
    return a, c.astype(np.uint8, copy=False)


def _select(xyz: np.ndarray, rgb: np.ndarray | None, cfg: PerceptionConfig, log: StageLog) -> tuple[np.ndarray, str]:
    """Indices of the points of one sensor-frame cloud that pass finite, guard, units, range and colour (per
    point, no geometry yet), and a reason (non-empty) when the cloud is refused or nothing is left.

    Works with masks over the whole cloud and gathers only the survivors, so a 640x480 frame costs ~2 ms."""
    n = xyz.shape[0]
    log.start()
    finite = st.finite_mask(xyz)
    n_finite = int(finite.sum())
    log.done("finite", n, n_finite, f"{n - n_finite} non-finite points dropped")
    if n == 0:
        return np.zeros(0, dtype=np.int64), "the cloud is empty (0 points)"
    if n_finite == 0:
        return np.zeros(0, dtype=np.int64), f"0 of {n} points are finite (the cloud is all NaN/inf)"

    g = cfg.guard
    if n_finite > g.max_points:
        if g.oversize == "reject":
            msg = f"{n_finite} finite points exceed guard.max_points {g.max_points}; the cloud was refused"
            log.warnings.append(msg)
            log.done("guard", n_finite, 0, msg)
            return np.zeros(0, dtype=np.int64), msg
        step = -(-n_finite // g.max_points)
        msg = f"{n_finite} finite points exceed guard.max_points {g.max_points}: kept every {step}th point"
        log.warnings.append(msg)
        thin = np.zeros(n, dtype=bool)
        thin[np.flatnonzero(finite)[::step]] = True
        finite = thin
        log.done("guard", n_finite, int(finite.sum()), msg)

    probe = np.flatnonzero(finite)
    probe = probe[:: max(1, probe.size // 20000)]  # the median of ~20k points is plenty for a unit check
    centre = np.zeros(3) if cfg.range.enabled else np.median(xyz[probe].astype(np.float64), axis=0)
    r2 = st.squared_range(xyz) if cfg.range.enabled else st.squared_range(xyz - centre.astype(xyz.dtype))
    med = float(np.sqrt(np.median(r2[probe].astype(np.float64))))
    if med > g.max_plausible_range:
        if 0.1 <= med / 1000.0 <= g.max_plausible_range:
            unit = f"the cloud is probably in millimetres (median {med / 1000.0:.2f} m after scaling by 0.001)"
        else:
            unit = "the cloud is probably in the wrong units"
        msg = f"median range {med:.1f} m is implausible (> guard.max_plausible_range {g.max_plausible_range} m): {unit}"
        log.warnings.append(msg)
        log.done("units", int(finite.sum()), 0, msg)
        return np.zeros(0, dtype=np.int64), msg

    keep = finite
    rc = cfg.range
    if not rc.enabled:  # not a sensor frame: the working volume comes from the data
        d = np.sqrt(r2[probe].astype(np.float64))
        radius = 4.0 * float(np.percentile(d, 90)) + 1e-3
        m = int(keep.sum())
        with np.errstate(invalid="ignore"):
            keep = keep & (r2 <= radius * radius)
        log.done("volume", m, int(keep.sum()), (
            f"map frame: kept points within {radius:.2f} m of the median point (4 x the 90th percentile "
            f"distance); {m - int(keep.sum())} far points dropped"
        ))  # fmt: skip
    else:
        m = int(keep.sum())
        with np.errstate(invalid="ignore"):
            keep = keep & (r2 >= rc.min_range**2) & (r2 <= rc.max_range**2)
        k = int(keep.sum())
        log.done("range", m, k, f"kept ranges {rc.min_range}-{rc.max_range} m (median range {med:.2f} m)")
        if k == 0:
            return np.zeros(0, dtype=np.int64), (
                f"0 of {m} points within range [{rc.min_range}, {rc.max_range}] m (median {med:.2f} m)"
            )
    return np.flatnonzero(keep), ""


def colour_scores(rgb: np.ndarray | None, cfg: PerceptionConfig) -> np.ndarray | None:
    """(N,) bool: which of (N, 3) colours lie in the configured window; None without colours or mode 'none'."""
    if rgb is None or cfg.colour.mode == "none":
        return None
    return st.colour_mask(rgb, cfg.colour)


def segment(
    xyz: np.ndarray, rgb: np.ndarray | None, config: PerceptionConfig | None = None, sensor_frame: bool | None = None,
    organised: tuple[int, int] | None = None, stereo_baseline: float | None = None,
) -> SegmentResult:
    """Find the pipe in one cloud. ``xyz`` (N, 3) (or organised (H, W, 3), flattened row-major) [m];
    ``rgb`` (N, 3) uint8 (floats in [0, 1] are scaled) or None. ``sensor_frame``: the sensor sits at the
    origin (ranges are measured from it and the fit is made along its rays); None takes the config's
    ``range.enabled``. ``organised`` (H, W): the flat cloud is an image of that size (an (H, W, 3) ``xyz``
    says so itself). ``stereo_baseline`` [m]: a stereo matcher made the depth, with this baseline (clusters
    are then judged as on a stereo camera's cloud: by their outline where the depth relief is under a pixel
    of disparity); it needs the sensor at the origin. Raises MalformedCloudError only for non-cloud arrays
    (and for a baseline that is not positive, or given for a cloud not in its sensor's frame)."""
    cfg = config or PerceptionConfig()
    width = int(np.asarray(xyz).shape[1]) if np.ndim(xyz) == 3 else (organised[1] if organised else 0)
    a, c = _check_arrays(xyz, rgb)
    at_origin = cfg.range.enabled if sensor_frame is None else sensor_frame
    if stereo_baseline is not None and not stereo_baseline > 0:
        raise MalformedCloudError(f"a stereo baseline must be positive [m], got {stereo_baseline}")
    if stereo_baseline is not None and not at_origin:
        raise MalformedCloudError("a stereo baseline needs the cloud in its camera's frame (the sensor at the origin)")
    log = StageLog()
    idx, reason = _select(a, c, cfg, log)
    colour, thin = None, None
    if not reason:
        pts = np.take(a, idx, axis=0).astype(np.float64, copy=False)  # np.take: 3-4x faster than a[idx]
        colour = _colour_stage(None if c is None else np.take(c, idx, axis=0), cfg, log)
        origins = np.zeros_like(pts) if at_origin else None
        thin = image_thinning(idx, width, idx.size) if width > 0 and a.shape[0] % width == 0 else None
        baselines = None if stereo_baseline is None else np.full(pts.shape[0], stereo_baseline)
        sub, reason = detect(pts, origins, colour, cfg, log, thin, baselines)
        idx = idx[sub]
    if reason:
        idx = idx[:0]
    placed, placed_rgb = np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    # the stage needs the image (thin is made only for one) and colours that are used (colour: None otherwise)
    if (
        not reason and cfg.stereo_edges and stereo_baseline is not None
        and c is not None and colour is not None and thin is not None
    ):  # fmt: skip
        log.start()
        view = refine_view(
            a.reshape(-1, width, 3), c.reshape(-1, width, 3), idx // width, idx % width, cfg.prior.radius[1],
            model_in_frame(log.model, np.eye(4)),
        )  # fmt: skip
        idx, placed, placed_rgb = idx[view.keep], view.added_camera, view.added_rgb
        log.done("stereo edges", int(view.keep.size), idx.size + placed.shape[0], view.note)
    return SegmentResult(
        indices=idx.astype(np.int64),
        points=np.concatenate([a[idx].astype(np.float64), placed]),
        colors=None if c is None else np.concatenate([c[idx], placed_rgb]),
        found=not reason,
        reason=reason,
        stages=log.stages,
        warnings=log.warnings,
        placed=placed.shape[0],
    )


def _colour_stage(rgb: np.ndarray | None, cfg: PerceptionConfig, log: StageLog) -> np.ndarray | None:
    """The colour window on the points' colours, logged as a stage (it scores clusters, it removes nothing)."""
    if rgb is None and cfg.colour.mode != "none":
        log.warnings.append("the cloud has no colours: the clusters are judged by shape alone")
    log.start()
    mask = colour_scores(rgb, cfg)
    if mask is not None:
        k = int(mask.sum())
        log.done("colour", mask.size, mask.size, f"{cfg.colour.mode}: {k} of {mask.size} points match (a prior)")
    return mask


def _select_world(cloud: CameraCloud, xyz_cam: np.ndarray, rgb: np.ndarray | None, colour_used: bool,
                  cfg: PerceptionConfig) -> Selected:  # fmt: skip
    log = StageLog(prefix=f"{cloud.vehicle}:")
    idx, why = _select(xyz_cam, rgb, cfg, log)
    xyz = to_world(np.take(xyz_cam, idx, axis=0), cloud.T_world_camera.to_matrix()) if not why else np.zeros((0, 3))
    colours = np.zeros((xyz.shape[0], 3), np.uint8)
    if colour_used and rgb is not None and not why:
        colours = np.take(rgb, idx, axis=0)
    thin = image_thinning(idx, cloud.intrinsics.width, idx.size) if not why else np.zeros(0, dtype=bool)
    return Selected((), colour_used, xyz, colours, why, log.stages, log.warnings, thin)


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """The parts end to end along their first axis; a single part as it is (not copied)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def perceive_clouds(
    clouds: list[CameraCloud], config: PerceptionConfig | None = None, memo: SelectionMemo | None = None
) -> PipeCloud:
    """Fuse organised camera clouds in the world frame and segment the pipe (see the module doc for what
    raises). Per-point stages run on each cloud in its own camera frame; the survivors are moved by the
    cloud's ``T_world_camera`` and fused for the geometric stages. Stamp: the newest source stamp; seq 0
    (the publisher sets its own). Points of the result are world-frame float32 with colours when known.
    With ``memo`` (one per stream of clouds and config), a cloud's per-point pass is done once."""
    cfg = config or PerceptionConfig()
    memo_hits: dict[int, Selected] = {}
    for i, cloud in enumerate(clouds):
        last = memo.by_vehicle.get(cloud.vehicle) if memo is not None and isinstance(cloud, CameraCloud) else None
        if last is not None and same_cloud(last.key, memo_key(cloud)):
            memo_hits[i] = last
    # decoded before any work, so a malformed message raises first (a remembered cloud was read before);
    # the float64 arrays of the per-point pass are made only when a full detection needs them
    for i, c in enumerate(clouds):
        if i not in memo_hits:
            cloud_view(c)
    has_rgb = [{"red", "green", "blue"} <= set(c.points.field_names()) for c in clouds]
    log = StageLog()
    parts_xyz, parts_rgb, parts_origin, parts_thin, reasons = [], [], [], [], []
    used: list[str] = []
    used_clouds: list[CameraCloud] = []
    colour_used = bool(clouds) and all(has_rgb) and cfg.colour.mode != "none"
    # a vehicle that joins may see another stretch of the pipe: tracked only within the detection's views
    seen_before = memo is not None and {c.vehicle for c in clouds} <= set(memo.track_sources)
    if memo is not None and clouds and seen_before and tracking_due(memo, cfg, max(c.stamp for c in clouds)):
        tracked = perceive_tracked(clouds, colour_used, cfg, memo, log)
        if tracked is not None:
            return tracked
    if clouds and not colour_used and any(has_rgb):
        log.warnings.append("some clouds have no colours: colours of all clouds ignored")
    for i, cloud in enumerate(clouds):
        part = memo_hits.get(i)
        if part is not None and part.colour_used == colour_used:
            assert memo is not None
            memo.reused += 1
            log.stages.extend(
                s.model_copy(update={"seconds": 0.0, "note": f"{s.note}; reused from this cloud's earlier pass"})
                for s in part.stages
            )
        else:
            xyz_cam, rgb = cloud_arrays(cloud)
            part = _select_world(cloud, xyz_cam, rgb, colour_used, cfg)
            part.key, part.colour_used = memo_key(cloud), colour_used
            log.stages.extend(part.stages)
            if memo is not None:
                memo.by_vehicle[cloud.vehicle] = part
        log.warnings.extend(part.warnings)
        if part.why:
            reasons.append(f"{cloud.vehicle}: {part.why}")
            continue
        used.append(cloud.vehicle)
        used_clouds.append(cloud)
        parts_xyz.append(part.xyz_world)
        parts_rgb.append(part.rgb)
        position = np.asarray(cloud.T_world_camera.position.to_numpy(), dtype=np.float64)
        parts_origin.append(np.broadcast_to(position, part.xyz_world.shape))
        parts_thin.append(part.thin)
    log.prefix = ""
    if not clouds:
        reasons.append("no camera clouds to fuse")
    points = np.zeros((0, 3))
    colours: np.ndarray | None = None
    source = np.zeros(0, dtype=np.uint8)
    viewpoints: list[Vector3] = []
    if parts_xyz:
        # one cloud's arrays are used as they are; the origins are made whole (np.take on a broadcast view
        # copies all of it first, at every call)
        fused, origins, rgb = _joined(parts_xyz), np.concatenate(parts_origin), _joined(parts_rgb)
        colour = _colour_stage(rgb if colour_used else None, cfg, log)
        baselines = None
        if any(c.stereo_baseline for c in used_clouds):
            baselines = np.concatenate(
                [np.full(x.shape[0], c.stereo_baseline or 0.0) for x, c in zip(parts_xyz, used_clouds, strict=True)]
            )
        sel, why = detect(fused, origins, colour, cfg, log, _joined(parts_thin), baselines)
        part_of = part_index(parts_xyz)
        if memo is not None:
            memo.track = log.model if not why else None
            memo.detected_stamp = max(c.stamp for c in clouds)
            per_source = np.bincount(part_of[sel], minlength=len(used))
            memo.tracked_points = {v: int(n) for v, n in zip(used, per_source, strict=True)} if not why else {}
            memo.track_sources = tuple(sorted(used)) if not why else ()
        if why:
            reasons.append(why)
            sel = sel[:0]
        points = np.take(fused, sel, axis=0)
        colours = np.take(rgb, sel, axis=0) if colour_used else None
        points, colours, source = stereo_edges(points, colours, part_of[sel], used_clouds, cfg, log)
        viewpoints = [Vector3.of(o[0]) if o.shape[0] else Vector3.of(np.zeros(3)) for o in parts_origin]
    used_set = set(used)
    if not used:  # nothing fused: name the clouds that were given
        used, used_set = [c.vehicle for c in clouds], {c.vehicle for c in clouds}
        viewpoints = []
    found = points.shape[0] > 0
    if found and reasons:  # some clouds were refused but others gave the pipe
        log.warnings.extend(reasons)
    return PipeCloud(
        stamp=max((c.stamp for c in clouds), default=0),
        sources=tuple(used),
        source_stamps=tuple(c.stamp for c in clouds if c.vehicle in used_set),
        found=found,
        reason="" if found else "; ".join(reasons),
        points=pack(points, colours, source),
        viewpoints=tuple(viewpoints),
        baselines=stereo_baselines(used_clouds) if viewpoints else (),
        stages=tuple(log.stages),
        warnings=tuple(log.warnings),
    )


def precision_recall(indices: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Precision and recall of selected ``indices`` against a (N,) bool ground truth (e.g. label == pipe among
    the points with valid depth). Precision is NaN when nothing is selected, recall NaN when truth is
    empty."""
    truth = np.asarray(truth, dtype=bool)
    tp = int(truth[indices].sum())
    p = tp / indices.size if indices.size else float("nan")
    r = tp / int(truth.sum()) if truth.any() else float("nan")
    return p, r
