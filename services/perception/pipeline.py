"""The perception pipeline: from camera clouds to the pipe's points.

Colour-first ordering (numpy colour mask, then a numpy voxel grid, then clustering of the few survivors) keeps
a 640x480 frame to a few milliseconds; the shape-only path (no colours) removes large planes by RANSAC before
clustering. Stages in order, each optional and configured by :class:`PerceptionConfig`:

    finite -> guard (size) -> units -> range -> colour -> voxel -> planes -> outliers -> cluster -> shape

What raises and what does not: arrays that are not a point cloud at all (wrong rank or width, xyz and rgb of
different lengths, non-numeric) raise :class:`MalformedCloudError`. Everything else -- an empty or all-NaN
cloud, one too large (with ``guard.oversize='reject'``), one in millimetres, no pipe in view -- returns
``found=False`` with a reason that has numbers; oversize clouds with ``'subsample'`` are thinned (warning).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from schemas.arrays import PackedPoints
from schemas.messages import CameraCloud, PipeCloud, StageReport
from services.perception import stages as st
from services.perception.config import PerceptionConfig
from services.perception.errors import MalformedCloudError


@dataclass
class SegmentResult:
    """Outcome of :func:`segment`."""

    indices: np.ndarray  # (M,) int64, indices of the pipe points in the (flattened) input
    points: np.ndarray  # (M, 3) float64, the pipe points, input frame
    colors: np.ndarray | None  # (M, 3) uint8, or None without colours
    found: bool
    reason: str  # when not found: why, with numbers
    stages: list[StageReport] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


class _Log:
    """Collects stage reports and warnings of one run."""

    def __init__(self, prefix: str = "") -> None:
        self.prefix = prefix
        self.stages: list[StageReport] = []
        self.warnings: list[str] = []
        self._t = time.perf_counter()

    def start(self) -> None:
        self._t = time.perf_counter()

    def done(self, name: str, n_in: int, n_out: int, note: str = "") -> None:
        now = time.perf_counter()
        self.stages.append(
            StageReport(name=self.prefix + name, points_in=n_in, points_out=n_out, seconds=now - self._t, note=note)
        )
        self._t = now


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


def _select(xyz: np.ndarray, rgb: np.ndarray | None, cfg: PerceptionConfig, log: _Log) -> tuple[np.ndarray, str]:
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

    r2 = st.squared_range(xyz)
    probe = np.flatnonzero(finite)
    probe = probe[:: max(1, probe.size // 20000)]  # the median of ~20k points is plenty for a unit check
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
    if rc.enabled:
        m = int(keep.sum())
        with np.errstate(invalid="ignore"):
            keep = keep & (r2 >= rc.min_range**2) & (r2 <= rc.max_range**2)
        k = int(keep.sum())
        log.done("range", m, k, f"kept ranges {rc.min_range}-{rc.max_range} m (median range {med:.2f} m)")
        if k == 0:
            return np.zeros(0, dtype=np.int64), (
                f"0 of {m} points within range [{rc.min_range}, {rc.max_range}] m (median {med:.2f} m)"
            )
    if rgb is not None and cfg.colour.mode != "none":
        m = int(keep.sum())
        keep = st.colour_mask(rgb, cfg.colour, where=keep)
        k = int(keep.sum())
        log.done("colour", m, k, f"{cfg.colour.mode}: {k} of {m} points match")
        if k < cfg.colour.min_points:
            return np.zeros(0, dtype=np.int64), _colour_reason(rgb[probe], k, m, cfg)
    return np.flatnonzero(keep), ""


def _colour_reason(rgb_probe: np.ndarray, n_match: int, n_in: int, cfg: PerceptionConfig) -> str:
    c = cfg.colour
    if c.mode == "rgb":
        rule = f"RGB box {list(c.rgb_min)}-{list(c.rgb_max)}"
    else:
        rule = f"HSV window hue {c.hue_min:g}-{c.hue_max:g} deg, s >= {c.sat_min:g}, v >= {c.val_min:g}"
    hue = st.hue_degrees(rgb_probe)
    return (
        f"{n_match} of {n_in} points in the colour range ({rule}; need colour.min_points "
        f"{c.min_points}); median hue of the cloud {float(np.median(hue)):.0f} deg"
    )


def _geometry(xyz: np.ndarray, colour_used: bool, cfg: PerceptionConfig, log: _Log) -> tuple[np.ndarray, str]:
    """Indices (into xyz, (N, 3)) of the pipe among candidate points, and a reason when there is none."""
    none = np.zeros(0, dtype=np.int64)
    idx = np.arange(xyz.shape[0])
    log.start()
    if not colour_used and cfg.colour.mode != "none":
        log.warnings.append("the cloud has no colours: shape-only path (planes, clustering, shape)")

    pts = xyz[idx].astype(np.float64)
    if cfg.voxel.enabled:
        grid = st.voxel_grid(pts, cfg.voxel.size)
        vox, inverse = grid.centroids, grid.inverse
        log.done("voxel", idx.size, vox.shape[0], f"{cfg.voxel.size} m voxels")
    else:
        vox, inverse = pts, np.arange(idx.size)
    alive = np.ones(vox.shape[0], dtype=bool)  # voxels still in play

    pc = cfg.planes
    if pc.apply == "always" or (pc.apply == "auto" and not colour_used):
        alive, notes = _remove_planes(vox, alive, cfg)
        log.done("planes", vox.shape[0], int(alive.sum()), "; ".join(notes))

    oc = cfg.outliers
    if oc.enabled:
        live = np.flatnonzero(alive)
        m = live.size
        alive[live[~st.statistical_inliers(vox[live], oc.neighbours, oc.std_ratio)]] = False
        log.done("outliers", m, int(alive.sum()), f"k={oc.neighbours}, std_ratio={oc.std_ratio}")

    live = np.flatnonzero(alive)
    labels = st.euclidean_clusters(vox[live], cfg.cluster.tolerance)
    sizes = np.bincount(labels) if labels.size else np.zeros(0, dtype=np.int64)
    big = np.flatnonzero(sizes >= cfg.cluster.min_points)
    log.done(
        "cluster",
        live.size,
        int(sizes[big].sum()),
        f"{big.size} clusters of >= {cfg.cluster.min_points} voxels",
    )
    if big.size == 0:
        return none, (
            f"no cluster of >= {cfg.cluster.min_points} voxels among {live.size} voxels (largest "
            f"{int(sizes.max()) if sizes.size else 0}) at tolerance {cfg.cluster.tolerance} m"
        )

    pipe: np.ndarray | None
    if cfg.shape.select == "all":
        pipe, why = np.isin(labels, big), f"kept all {big.size} clusters (shape.select='all')"
    else:
        pipe, why = _choose(vox[live], labels, big[:20], cfg)
    if pipe is None:
        log.done("shape", int(sizes[big].sum()), 0, why)
        return none, why
    keep_vox = np.zeros(vox.shape[0], dtype=bool)
    keep_vox[live[pipe]] = True
    sel = idx[keep_vox[inverse]]
    log.done("shape", int(sizes[big].sum()), int(keep_vox.sum()), why)
    if cfg.shape.trim_mad is not None and cfg.shape.select == "pipe" and sel.size > 10:
        keep = st.radial_inliers(xyz[sel].astype(np.float64), cfg.shape.trim_mad)
        log.done("trim", sel.size, int(keep.sum()), f"dropped {int((~keep).sum())} points far from the axis")
        sel = sel[keep]
    return sel, ""


def _remove_planes(vox: np.ndarray, alive: np.ndarray, cfg: PerceptionConfig) -> tuple[np.ndarray, list[str]]:
    """Remove large background planes from the (V, 3) voxels still ``alive``; returns the new mask and notes.

    A plane is background when its inliers span ``min_extent`` both ways and fill at least ``min_fill`` of
    that rectangle; points within ``remove_distance`` of it go. A plane that is not (the front of the pipe
    plus stray points: the thesis' "forward facing region of the pipe") is kept, only taken out of further
    RANSAC sampling. At most ``max_planes`` RANSAC rounds."""
    pc = cfg.planes
    rng = np.random.default_rng(cfg.seed)
    alive = alive.copy()
    sampling = alive.copy()
    notes = []
    for _ in range(pc.max_planes):
        live = np.flatnonzero(sampling)
        plane = st.ransac_plane(vox[live], pc, rng)
        if plane is None or plane.inliers.size < pc.min_inliers:
            break
        e0, e1 = plane.extents
        fill = plane.inliers.size * cfg.voxel.size**2 / max(e0 * e1, 1e-9) if cfg.voxel.enabled else 1.0
        if min(e0, e1) < pc.min_extent or fill < pc.min_fill:
            sampling[live[plane.inliers]] = False
            notes.append(f"kept a {e0:.2f} x {e1:.2f} m plane, {fill:.2f} filled (not background)")
            continue
        band = np.flatnonzero(alive)
        band = band[np.abs(vox[band] @ plane.normal + plane.d) < max(pc.remove_distance, pc.distance)]
        alive[band] = False
        sampling[band] = False
        notes.append(f"n={np.round(plane.normal, 2).tolist()} {plane.inliers.size} inliers")
    return alive, notes


def _choose(
    vox: np.ndarray, labels: np.ndarray, candidates: np.ndarray, cfg: PerceptionConfig
) -> tuple[np.ndarray | None, str]:
    """((V,) bool mask of the pipe's voxels, or None; note): the pipe-like cluster with the largest
    voxels * elongation, plus the pieces collinear with it. A cluster too wide to be a pipe may hold one (a
    pipe lying on its support): with ``shape.split_lines`` its dominant line-like subset is tried instead."""
    sc = cfg.shape
    pieces = {int(k): np.flatnonzero(labels == k) for k in candidates}
    stats = {k: st.shape_stats(vox[m]) for k, m in pieces.items()}
    fails = {k: st.pipe_like(s, sc) for k, s in stats.items()}
    split = 0
    if sc.split_lines:
        rng = np.random.default_rng(cfg.seed)
        for k in pieces:
            if fails[k] and "width" in fails[k] and stats[k].extents[0] >= sc.min_length:
                sub = st.dominant_line(vox[pieces[k]], sc.line_radius, cfg.cluster.tolerance, rng)
                if sub.size >= cfg.cluster.min_points:
                    s_sub = st.shape_stats(vox[pieces[k][sub]])
                    if not st.pipe_like(s_sub, sc):
                        pieces[k], stats[k], fails[k] = pieces[k][sub], s_sub, ""
                        split += 1
    # the most line-like support first: many voxels, and long for its width
    passing = sorted((k for k in stats if not fails[k]), key=lambda k: -stats[k].count * stats[k].elongation)
    if not passing:
        detail = "; ".join(f"#{k}: {stats[k].describe()}: {fails[k]}" for k in list(stats)[:5])
        return None, f"{len(stats)} clusters, none pipe-like: {detail}"
    main = passing[0]
    group = [main]
    if sc.merge_collinear:
        group += [k for k in stats if k != main and st.collinear(vox[pieces[k]], stats[main], sc)]
    mask = np.zeros(vox.shape[0], dtype=bool)
    for k in group:
        mask[pieces[k]] = True
    merged = st.shape_stats(vox[mask])
    note = f"pipe: {merged.describe()} from {len(group)} cluster(s) of {len(stats)}"
    return mask, note + (f" ({split} split to their dominant line)" if split else "")


def segment(xyz: np.ndarray, rgb: np.ndarray | None, config: PerceptionConfig | None = None) -> SegmentResult:
    """Find the pipe in one cloud. ``xyz`` (N, 3) (or organised (H, W, 3), flattened row-major) in a
    sensor-centred frame [m] (range stages measure from its origin); ``rgb`` (N, 3) uint8 (floats in [0, 1]
    are scaled) or None for the shape-only path. Raises MalformedCloudError only for non-cloud arrays."""
    cfg = config or PerceptionConfig()
    a, c = _check_arrays(xyz, rgb)
    log = _Log()
    idx, reason = _select(a, c, cfg, log)
    if not reason:
        sub, reason = _geometry(a[idx], c is not None and cfg.colour.mode != "none", cfg, log)
        idx = idx[sub]
    if reason:
        idx = idx[:0]
    return SegmentResult(
        indices=idx.astype(np.int64),
        points=a[idx].astype(np.float64),
        colors=None if c is None else c[idx],
        found=not reason,
        reason=reason,
        stages=log.stages,
        warnings=log.warnings,
    )


def _cloud_arrays(cloud: object) -> tuple[np.ndarray, np.ndarray | None]:
    if not isinstance(cloud, CameraCloud):
        raise MalformedCloudError(f"perceive_clouds takes CameraCloud messages, got {type(cloud).__name__}")
    try:
        return cloud.points.xyz(), cloud.points.rgb()
    except (KeyError, ValueError) as exc:
        raise MalformedCloudError(f"cloud from {cloud.vehicle!r} has unreadable points: {exc}") from exc


@dataclass
class _Selected:
    """One cloud's per-point pass: its surviving points in the world frame, or why none."""

    key: tuple[object, ...]  # see _memo_key
    colour_used: bool
    xyz_world: np.ndarray  # (M, 3)
    rgb: np.ndarray  # (M, 3) uint8 (zeros without colours)
    why: str
    stages: list[StageReport]
    warnings: list[str]


@dataclass
class SelectionMemo:
    """Each vehicle's last per-point pass, so a cloud fused again with a newer one is not filtered twice.

    Keyed by the very message (its points' data object), stamp, seq, pose and the colour decision; a reused
    pass reports its stages with 0 s and says so in the note.
    """

    by_vehicle: dict[str, _Selected] = field(default_factory=dict)
    reused: int = 0


def _memo_key(cloud: CameraCloud) -> tuple[object, ...]:
    return (cloud.points.data, cloud.stamp, cloud.seq, cloud.T_world_camera)


def _same_cloud(a: tuple[object, ...], b: tuple[object, ...]) -> bool:
    """The same message: the very same data object (no string comparison of 6 MB), same stamp, seq and pose."""
    return len(a) == len(b) and a[0] is b[0] and a[1:] == b[1:]


def _select_world(cloud: CameraCloud, xyz_cam: np.ndarray, rgb: np.ndarray | None, colour_used: bool,
                  cfg: PerceptionConfig) -> _Selected:  # fmt: skip
    log = _Log(prefix=f"{cloud.vehicle}:")
    idx, why = _select(xyz_cam, rgb if colour_used else None, cfg, log)
    T = cloud.T_world_camera.to_matrix()
    xyz = xyz_cam[idx] @ T[:3, :3].T + T[:3, 3] if not why else np.zeros((0, 3))
    colours = rgb[idx] if colour_used and rgb is not None and not why else np.zeros((xyz.shape[0], 3), np.uint8)
    return _Selected((), colour_used, xyz, colours, why, log.stages, log.warnings)


def perceive_clouds(
    clouds: list[CameraCloud], config: PerceptionConfig | None = None, memo: SelectionMemo | None = None
) -> PipeCloud:
    """Fuse organised camera clouds in the world frame and segment the pipe (see the module doc for what
    raises). Per-point stages run on each cloud in its own camera frame; the survivors are moved by the
    cloud's ``T_world_camera`` and fused for the geometric stages. Stamp: the newest source stamp; seq 0
    (the publisher sets its own). Points of the result are world-frame float32 with colours when known.
    With ``memo`` (one per stream of clouds and config), a cloud's per-point pass is done once."""
    cfg = config or PerceptionConfig()
    memo_hits: dict[int, _Selected] = {}
    for i, cloud in enumerate(clouds):
        last = memo.by_vehicle.get(cloud.vehicle) if memo is not None and isinstance(cloud, CameraCloud) else None
        if last is not None and _same_cloud(last.key, _memo_key(cloud)):
            memo_hits[i] = last
    # decoded before any work, so a malformed message raises first (a remembered cloud was read before)
    arrays = {i: _cloud_arrays(c) for i, c in enumerate(clouds) if i not in memo_hits}
    has_rgb = [{"red", "green", "blue"} <= set(c.points.field_names()) for c in clouds]
    log = _Log()
    parts_xyz, parts_rgb, reasons = [], [], []
    colour_used = bool(clouds) and all(has_rgb) and cfg.colour.mode != "none"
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
            xyz_cam, rgb = arrays[i] if i in arrays else _cloud_arrays(cloud)
            part = _select_world(cloud, xyz_cam, rgb, colour_used, cfg)
            part.key, part.colour_used = _memo_key(cloud), colour_used
            log.stages.extend(part.stages)
            if memo is not None:
                memo.by_vehicle[cloud.vehicle] = part
        log.warnings.extend(part.warnings)
        if part.why:
            reasons.append(f"{cloud.vehicle}: {part.why}")
            continue
        parts_xyz.append(part.xyz_world)
        parts_rgb.append(part.rgb)
    log.prefix = ""
    if not clouds:
        reasons.append("no camera clouds to fuse")
    points = np.zeros((0, 3))
    colours: np.ndarray | None = None
    if parts_xyz:
        fused = np.concatenate(parts_xyz)
        sel, why = _geometry(fused, colour_used, cfg, log)
        if why:
            reasons.append(why)
            sel = sel[:0]
        points = fused[sel]
        colours = np.concatenate(parts_rgb)[sel] if colour_used else None
    found = points.shape[0] > 0
    if found and reasons:  # some clouds were refused but others gave the pipe
        log.warnings.extend(reasons)
    return PipeCloud(
        stamp=max((c.stamp for c in clouds), default=0),
        sources=tuple(c.vehicle for c in clouds),
        source_stamps=tuple(c.stamp for c in clouds),
        found=found,
        reason="" if found else "; ".join(reasons),
        points=PackedPoints.from_xyz_rgb(points, colours),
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
