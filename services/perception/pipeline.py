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
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from schemas.arrays import PackedPoints
from schemas.geometry import Vector3
from schemas.messages import CameraCloud, PipeCloud, PipeModel, ShapeKind, StageReport
from services.perception import objects
from services.perception import stages as st
from services.perception.config import PerceptionConfig
from services.perception.errors import MalformedCloudError
from services.planner.cylinder import Cylinder
from services.planner.fit import fit_pipe
from services.planner.noise import ray_residuals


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
        self.model: PipeModel | None = None  # the cylinder whose band gave the pipe's points, when found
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


_VOXEL_POINTS = 40_000  # the plane and cluster stages see at most this many points (an even subsample)


def image_thinning(pixels: np.ndarray, width: int, n_total: int) -> np.ndarray:
    """(M,) bool over the points at flat ``pixels`` indices of an organised image ``width`` wide: every s-th
    row and column, s chosen so that at most about _VOXEL_POINTS of the ``n_total`` points remain. A regular
    grid in the image keeps far surfaces connected where a random subsample leaves holes."""
    s = int(np.ceil(np.sqrt(n_total / _VOXEL_POINTS))) if n_total > _VOXEL_POINTS else 1
    if s <= 1 or pixels.size == 0:
        return np.ones(pixels.shape[0], dtype=bool)
    return _grid_mask(width, int(pixels.max()) // width + 1, s)[pixels]


@lru_cache(maxsize=8)
def _grid_mask(width: int, height: int, s: int) -> np.ndarray:
    """(height * width,) bool: pixels on every s-th row and column (cached: one per image size)."""
    rows = np.zeros(height, dtype=bool)
    cols = np.zeros(width, dtype=bool)
    rows[::s] = True
    cols[::s] = True
    return (rows[:, None] & cols[None, :]).reshape(-1)


def _geometry(
    xyz: np.ndarray, origins: np.ndarray | None, colour: np.ndarray | None, cfg: PerceptionConfig, log: _Log,
    thin: np.ndarray | None = None,
) -> tuple[np.ndarray, str]:  # fmt: skip
    """Indices (into xyz, (N, 3)) of the pipe, and a reason when there is none. ``origins`` (N, 3): the
    sensor position of each point (None: unknown, a map frame); ``colour`` (N,) bool: in the colour window;
    ``thin`` (N,) bool: the points the plane and cluster stages use (None: an even random subsample)."""
    none = np.zeros(0, dtype=np.int64)
    n = xyz.shape[0]
    log.start()
    if n == 0:
        return none, "no points left for the geometric stages"
    if thin is not None:
        sub = np.flatnonzero(thin)
        step = max(1, round(n / max(sub.size, 1)))
    else:
        step = max(1, -(-n // _VOXEL_POINTS))
        rng = np.random.default_rng(cfg.seed)
        sub = np.sort(rng.choice(n, size=n // step, replace=False)) if step > 1 else np.arange(n)
    pts = xyz[sub].astype(np.float64)
    size = cfg.voxel_size()
    if cfg.voxel.enabled:
        grid = st.voxel_grid(pts, size)
        vox, inverse = grid.centroids, grid.inverse
        note = f"{size:.3f} m voxels" + (f" of about 1/{step} of the points" if step > 1 else "")
        log.done("voxel", n, vox.shape[0], note)
    else:
        vox, inverse = pts, np.arange(sub.size)
    vox_origin = None
    if origins is not None:
        o = origins[sub]
        cnt = np.bincount(inverse, minlength=vox.shape[0])[:, None]
        sums = np.stack([np.bincount(inverse, weights=o[:, k], minlength=vox.shape[0]) for k in range(3)], 1)
        vox_origin = sums / np.maximum(cnt, 1)
    alive = np.ones(vox.shape[0], dtype=bool)

    # Peel background planes one by one; after each, look for the pipe among the clusters left, and stop at
    # the first accepted one: a pipe that lies in one slab with other things (a bar, specks in the water)
    # is found before a later, spurious plane through that slab can take it away.
    notes: list[str] = []
    outcome: tuple[np.ndarray, str, list[StageReport], PipeModel | None] = (none, "no points left", [], None)
    t_planes = 0.0
    peel = _peel_planes(vox, vox_origin, alive, cfg) if cfg.planes.apply == "always" else iter([(alive, [], "check")])
    while True:
        t0 = time.perf_counter()
        step_state = next(peel, None)
        t_planes += time.perf_counter() - t0
        if step_state is None:
            break
        alive_k, planes, note = step_state
        if note != "check":
            notes.append(note)
            continue
        outcome = _attempt(xyz, origins, colour, sub, vox, inverse, alive_k, list(planes), cfg)
        if not outcome[1]:
            break
    if cfg.planes.apply == "always":
        log.stages.append(StageReport(name="planes", points_in=vox.shape[0], points_out=int(alive_k.sum()),
                                      seconds=t_planes, note="; ".join(notes) or "no plane found"))  # fmt: skip
    log.stages.extend(outcome[2])
    log.model = outcome[3]
    log.start()
    return outcome[0], outcome[1]


def _attempt(
    xyz: np.ndarray, origins: np.ndarray | None, colour: np.ndarray | None, sub: np.ndarray, vox: np.ndarray,
    inverse: np.ndarray, alive: np.ndarray, planes: list[_Background], cfg: PerceptionConfig,
) -> tuple[np.ndarray, str, list[StageReport], PipeModel | None]:  # fmt: skip
    """Outliers, clusters and the choice on the voxels still ``alive``: (indices, reason, stage reports)."""
    log = _Log()
    none = np.zeros(0, dtype=np.int64)
    alive = alive.copy()
    oc = cfg.outliers
    if oc.enabled:
        live = np.flatnonzero(alive)
        m = live.size
        alive[live[~st.statistical_inliers(vox[live], oc.neighbours, oc.std_ratio)]] = False
        log.done("outliers", m, int(alive.sum()), f"k={oc.neighbours}, std_ratio={oc.std_ratio}")

    live = np.flatnonzero(alive)
    tol = max(cfg.cluster.tolerance, 2.5 * cfg.voxel_size())
    labels = st.euclidean_clusters(vox[live], tol)
    sizes = np.bincount(labels) if labels.size else np.zeros(0, dtype=np.int64)
    big = np.flatnonzero(sizes >= cfg.cluster.min_points)
    log.done("cluster", live.size, int(sizes[big].sum()), f"{big.size} clusters of >= {cfg.cluster.min_points} voxels")
    if big.size == 0:
        return none, (
            f"no cluster of >= {cfg.cluster.min_points} voxels among {live.size} voxels (largest "
            f"{int(sizes.max()) if sizes.size else 0}) at tolerance {tol:.3f} m"
        ), log.stages, None
    vox_label = np.full(vox.shape[0], -1, dtype=np.int64)
    vox_label[live] = labels
    point_label = vox_label[inverse]  # label of each subsampled point (-1: removed)
    if cfg.shape.select == "all":
        keep_vox = np.zeros(vox.shape[0], dtype=bool)
        keep_vox[live[np.isin(labels, big)]] = True
        sel = sub[keep_vox[inverse]]
        note = f"kept all {big.size} clusters (shape.select='all')"
        log.done("shape", int(sizes[big].sum()), int(keep_vox.sum()), note)
        return sel, "", log.stages, None
    sel, why = _choose(xyz, origins, colour, sub, point_label, big[: cfg.shape.max_clusters], planes, cfg, log)
    return sel, why, log.stages, log.model


def _choose(
    xyz: np.ndarray, origins: np.ndarray | None, colour: np.ndarray | None, sub: np.ndarray,
    point_label: np.ndarray, clusters: np.ndarray, planes: list[_Background], cfg: PerceptionConfig, log: _Log,
) -> tuple[np.ndarray, str]:  # fmt: skip
    """The pipe among ``clusters`` (labels of the subsampled points ``sub``), by :func:`objects.judge`; then
    the pieces on its axis, and the input points inside its band."""
    rng = np.random.default_rng(cfg.seed)
    pcfg = objects.fit_config(cfg)
    members = {int(k): sub[point_label == k] for k in clusters}
    verdicts = []
    for k, idx in members.items():
        share = None if colour is None else float(colour[idx].mean())
        o = None if origins is None else origins[idx]
        p = xyz[idx].astype(np.float64)
        residue = max((bg.residue_share(p, o) for bg in planes), default=0.0)
        if residue >= 0.5:
            why = f"{100 * residue:.0f}% of its points lie within twice the band of a removed plane: its residue"
            verdicts.append(objects.ClusterVerdict(k, idx.size, None, 0.0, why))
            continue
        verdicts.append(objects.judge(k, p, o, share, cfg, pcfg, rng))
    ranked = sorted((v for v in verdicts if not v.why), key=lambda v: -v.score)
    summary = "; ".join(v.describe() for v in verdicts[:6])
    for best in ranked:
        sel, why, model = _collect(xyz, origins, members, best, cfg)
        if sel.size:
            log.model = model
            note = f"pipe {best.describe()} from {why}; clusters: {summary}"
            log.done("shape", int(sum(i.size for i in members.values())), sel.size, note)
            return sel, ""
        best_why = why
        log.warnings.append(f"cluster #{best.label}: {why}")
    if ranked:
        reason = f"no accepted cluster makes a pipe of the expected length ({best_why}); clusters: {summary}"
    else:
        reason = f"{len(verdicts)} clusters, none is the pipe: {summary}"
    log.done("shape", int(sum(i.size for i in members.values())), 0, reason)
    return np.zeros(0, dtype=np.int64), reason


def _collect(
    xyz: np.ndarray, origins: np.ndarray | None, members: dict[int, np.ndarray], best: objects.ClusterVerdict,
    cfg: PerceptionConfig,
) -> tuple[np.ndarray, str, PipeModel]:  # fmt: skip
    """(indices of the pipe's points, a note, the model) from the best cluster and the pieces on its axis, or
    ([], why, the model).

    Pieces join when enough of their points lie on the cylinder and within ``merge_gap`` of it along the
    axis; the cylinder is then fitted again on all of them and the pieces gathered once more, since a short
    first piece (a far pipe split by its noise) extrapolates its axis poorly."""
    model = best.model
    assert model is not None
    floor = 0.002
    group: list[np.ndarray] = []
    lo = hi = 0.0
    for round_ in range(2):
        group, lo, hi = _pieces(xyz, origins, members, best.label, model, cfg, floor)
        if round_ == 1 or len(group) == 1:
            break
        union = np.concatenate(group)
        pick = union if union.size <= 3000 else np.random.default_rng(cfg.seed).choice(union, 3000, replace=False)
        refit = fit_pipe(xyz[pick], objects.fit_config(cfg), origins=None if origins is None else origins[pick])
        if refit.shape != ShapeKind.CYLINDER:
            break
        model = refit
    length = hi - lo
    l0, l1 = cfg.prior.length
    if not l0 <= length <= 1.2 * l1:
        return np.zeros(0, dtype=np.int64), (
            f"length {length:.2f} m over {len(group)} piece(s) outside the prior {l0:.2f}-{l1:.2f} m"
        ), model
    # every input point in the group's box, inside the band and the axial span
    pts = xyz[np.concatenate(group)]
    margin = 4.0 * max(model.inlier_band, floor) + cfg.voxel_size()
    box_lo, box_hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    cand = _in_box(xyz, box_lo, box_hi)
    c, d = model.axis_point.to_numpy(), model.axis_direction.to_numpy()
    t = (xyz[cand] - c) @ d
    cand = cand[(t >= lo - cfg.voxel_size()) & (t <= hi + cfg.voxel_size())]
    on = _on_surface(model, xyz[cand], None if origins is None else origins[cand], floor)
    return cand[on], f"{len(group)} piece(s), {length:.2f} m", model


def _pieces(
    xyz: np.ndarray, origins: np.ndarray | None, members: dict[int, np.ndarray], best: int, model: PipeModel,
    cfg: PerceptionConfig, floor: float,
) -> tuple[list[np.ndarray], float, float]:  # fmt: skip
    """The on-surface points of the best cluster and of each piece that joins it, and their axial span."""
    first = members[best]
    on_best = _on_surface(model, xyz[first], None if origins is None else origins[first], floor)
    parts = [first[on_best]] if on_best.any() else [first]
    lo, hi = objects.axial_span(model, xyz[parts[0]])
    others = []
    for k, idx in members.items():
        if k == best:
            continue
        on = _on_surface(model, xyz[idx], None if origins is None else origins[idx], floor)
        if on.mean() >= cfg.shape.merge_share or on.sum() >= max(30, 0.02 * first.size):
            others.append(idx[on])  # the whole piece, or the part of a mixed cluster that lies on the pipe
    pending = others
    while pending:  # nearest along the axis first, so a chain of pieces joins across its gaps
        spans = [objects.axial_span(model, xyz[piece]) for piece in pending]
        gaps = [max(a - hi, lo - b, 0.0) for a, b in spans]
        k = int(np.argmin(gaps))
        if gaps[k] > cfg.shape.merge_gap:
            break
        parts.append(pending.pop(k))
        lo, hi = min(lo, spans[k][0]), max(hi, spans[k][1])
    return parts, lo, hi


def _on_surface(model: PipeModel, p: np.ndarray, o: np.ndarray | None, floor: float) -> np.ndarray:
    """(N,) bool: (N, 3) points inside the model's inlier band, measured along their rays when the sensor
    positions ``o`` are known (a point beside the pipe whose ray misses it is not on it)."""
    cyl = Cylinder(model.axis_point.to_numpy(), model.axis_direction.to_numpy(), model.radius)
    if o is None:
        return np.abs(cyl.residuals(p)) < max(model.inlier_band, floor)
    v = p - o
    rng_m = np.sqrt(np.einsum("ij,ij->i", v, v))
    band = objects.band_at(model, rng_m, floor)
    if not model.ray_fit:
        return np.abs(cyl.residuals(p)) < band
    res = ray_residuals(cyl, o, (v.T / np.maximum(rng_m, 1e-12)).T, rng_m)
    return np.abs(res) < band


def _peel_planes(
    vox: np.ndarray, vox_origin: np.ndarray | None, alive: np.ndarray, cfg: PerceptionConfig
) -> Iterator[tuple[np.ndarray, list[_Background], str]]:
    """Remove support and background planes from the (V, 3) voxels still ``alive``, one at a time: yields
    (the voxels left, the planes removed, a note) after each plane found (a note starting 'kept' for one
    that is not background), and a 'check' -- time to look for the pipe -- once the big planes (each holding
    ``big_share`` of the voxels) are gone and before any smaller one goes, and at the end.

    A plane is background when its inliers span ``span_factor`` x the largest expected diameter in both
    directions (no side of the object can), cover a coarse grid over their extent and are locally flat
    along it, whatever their fill. Its thickness is measured from the voxels near it (robust scale, growing
    with range squared when the sensor positions are known), and voxels within ``band_sigmas`` of that go
    with it: thin next to a pipe lying on a table, thick on a far wall."""
    pc = cfg.planes
    rng = np.random.default_rng(cfg.seed)
    alive = alive.copy()
    sampling = alive.copy()
    span = pc.span_factor * 2.0 * cfg.prior.radius[1]
    removed = 0
    checked = False
    removed_planes: list[_Background] = []
    for _ in range(pc.max_planes):
        live = np.flatnonzero(sampling)
        plane = st.ransac_plane(vox[live], pc, rng)
        if plane is None or plane.inliers.size < max(pc.min_inliers, pc.min_share * int(alive.sum())):
            break
        e0, e1 = plane.extents
        cover = _coverage(vox[live[plane.inliers]], plane.normal)
        flat = _flatness(vox[live[plane.inliers]], plane.normal, rng) if cover >= pc.min_coverage else 0.0
        if min(e0, e1) < span or cover < pc.min_coverage or flat < pc.min_flat_share:
            sampling[live[plane.inliers]] = False
            if min(e0, e1) < span:
                what = f"narrower than {span:.2f} m"
            elif cover < pc.min_coverage:
                what = f"covers {cover:.2f} < {pc.min_coverage}"
            else:
                what = f"{100 * flat:.0f}% of its points locally flat along it < {100 * pc.min_flat_share:.0f}%"
            yield alive, removed_planes, f"kept a {e0:.2f} x {e1:.2f} m plane ({what}: not background)"
            continue
        if plane.inliers.size < pc.big_share * vox.shape[0] and not checked:
            checked = True  # the big planes are gone: look for the pipe before any small one is taken away
            yield alive, removed_planes, "check"
        band_idx = np.flatnonzero(alive)
        dist = vox[band_idx] @ plane.normal + plane.d
        near = np.abs(dist) < pc.max_band
        o_near = None if vox_origin is None else vox_origin[band_idx[near]]
        bg = _background(plane.normal, plane.d, dist[near], o_near, vox[band_idx[near]], cfg)
        band = bg.band(vox[band_idx[near]], o_near)
        gone = band_idx[near][np.abs(dist[near]) < band]
        removed_planes.append(bg)
        alive = alive.copy()
        alive[gone] = False
        sampling[gone] = False
        sampling[live[plane.inliers]] = False
        removed += 1
        yield alive, removed_planes, (
            f"n={np.round(plane.normal, 2).tolist()} {e0:.2f} x {e1:.2f} m, covers {cover:.2f}, {gone.size} voxels "
            f"within {1000 * float(np.median(band)):.0f} mm (median band)"
        )
    yield alive, removed_planes, "check"


def _flatness(p: np.ndarray, normal: np.ndarray, rng: np.random.Generator, k: int = 10, m: int = 300) -> float:
    """Share of up to ``m`` of the (K, 3) inliers whose own neighbourhood (k nearest inliers) is a plane along
    ``normal`` (|cos| > 0.85): high on a wall or a table, low on a plane that only gathers specks (marine
    snow) and objects cut through (a pipe and its bar lying in one horizontal slab)."""
    from scipy.spatial import cKDTree

    from services.planner.cylinder import knn_normals

    if p.shape[0] <= k:
        return 0.0
    pool = p[rng.choice(p.shape[0], size=min(p.shape[0], 4000), replace=False)]
    probe = pool[: min(m, pool.shape[0])]
    n = knn_normals(probe, k, pool, cKDTree(pool))
    return float((np.abs(n @ normal) > 0.85).mean())


def _coverage(p: np.ndarray, normal: np.ndarray, cells: int = 10) -> float:
    """Share of a coarse cells x cells grid over the (1st-99th percentile) extent of (K, 3) in-plane points
    that holds any of them: near 1 for a wall or a table with things on it, low for a plane that only cuts
    through other surfaces (lines of intersection, scattered noise)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(normal, helper)
    a /= np.linalg.norm(a)
    uv = np.column_stack([p @ a, p @ np.cross(normal, a)])
    lo, hi = np.percentile(uv, 1, axis=0), np.percentile(uv, 99, axis=0)
    ij = np.floor((uv - lo) / np.maximum(hi - lo, 1e-9) * cells).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < cells), axis=1)
    return float(np.unique(ij[ok, 0] * cells + ij[ok, 1]).size / (cells * cells))


@dataclass(frozen=True)
class _Background:
    """A removed background plane n . p + d = 0 and its removal band: ``width`` [m] at range ``r_ref`` from
    the sensor, growing with range squared (``r_ref`` 0: the same everywhere)."""

    normal: np.ndarray  # (3,)
    d: float
    width: float
    r_ref: float
    cfg_min: float
    cfg_max: float

    def band(self, p: np.ndarray, origins: np.ndarray | None) -> np.ndarray:
        if origins is None or self.r_ref <= 0:
            return np.full(p.shape[0], self.width)
        scale = (np.linalg.norm(p - origins, axis=1) / self.r_ref) ** 2
        return np.clip(self.width * scale, self.cfg_min, self.cfg_max)

    def residue_share(self, p: np.ndarray, origins: np.ndarray | None) -> float:
        """Share of (K, 3) points within twice the band of the plane: the leftovers of a thick, noisy wall."""
        if p.shape[0] == 0:
            return 0.0
        return float((np.abs(p @ self.normal + self.d) < 2.0 * self.band(p, origins)).mean())


def _background(
    normal: np.ndarray, d: float, dist: np.ndarray, origins: np.ndarray | None, p: np.ndarray, cfg: PerceptionConfig
) -> _Background:
    """The removal band of a plane from the (K,) distances ``dist`` of the voxels near it: band_sigmas x their
    robust thickness (MAD) within ``max_band``, scaled by (range / median range)^2 when the sensor positions
    are known; never below the RANSAC distance's half nor above ``max_band``."""
    pc = cfg.planes
    lo, hi = pc.distance / 2, pc.max_band
    core = np.abs(dist) < pc.max_band
    if core.sum() < 10:
        return _Background(normal, d, pc.distance, 0.0, lo, hi)
    if origins is None:
        mad = float(np.median(np.abs(dist[core])))
        return _Background(normal, d, float(np.clip(pc.band_sigmas * 1.4826 * mad, lo, hi)), 0.0, lo, hi)
    r = np.linalg.norm(p - origins, axis=1)
    r_ref = max(float(np.median(r[core])), 1e-6)
    mad = float(np.median(np.abs(dist[core]) / np.maximum((r[core] / r_ref) ** 2, 1e-9)))
    return _Background(normal, d, pc.band_sigmas * 1.4826 * mad, r_ref, lo, hi)


def segment(
    xyz: np.ndarray, rgb: np.ndarray | None, config: PerceptionConfig | None = None, sensor_frame: bool | None = None,
    organised: tuple[int, int] | None = None,
) -> SegmentResult:
    """Find the pipe in one cloud. ``xyz`` (N, 3) (or organised (H, W, 3), flattened row-major) [m];
    ``rgb`` (N, 3) uint8 (floats in [0, 1] are scaled) or None. ``sensor_frame``: the sensor sits at the
    origin (ranges are measured from it and the fit is made along its rays); None takes the config's
    ``range.enabled``. ``organised`` (H, W): the flat cloud is an image of that size (an (H, W, 3) ``xyz``
    says so itself). Raises MalformedCloudError only for non-cloud arrays."""
    cfg = config or PerceptionConfig()
    width = int(np.asarray(xyz).shape[1]) if np.ndim(xyz) == 3 else (organised[1] if organised else 0)
    a, c = _check_arrays(xyz, rgb)
    at_origin = cfg.range.enabled if sensor_frame is None else sensor_frame
    log = _Log()
    idx, reason = _select(a, c, cfg, log)
    if not reason:
        pts = a[idx].astype(np.float64)
        colour = _colour_stage(None if c is None else c[idx], cfg, log)
        origins = np.zeros_like(pts) if at_origin else None
        thin = image_thinning(idx, width, idx.size) if width > 0 and a.shape[0] % width == 0 else None
        sub, reason = _geometry(pts, origins, colour, cfg, log, thin)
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


def _colour_stage(rgb: np.ndarray | None, cfg: PerceptionConfig, log: _Log) -> np.ndarray | None:
    """The colour window on the points' colours, logged as a stage (it scores clusters, it removes nothing)."""
    if rgb is None and cfg.colour.mode != "none":
        log.warnings.append("the cloud has no colours: the clusters are judged by shape alone")
    log.start()
    mask = colour_scores(rgb, cfg)
    if mask is not None:
        k = int(mask.sum())
        log.done("colour", mask.size, mask.size, f"{cfg.colour.mode}: {k} of {mask.size} points match (a prior)")
    return mask


def _cloud_arrays(cloud: CameraCloud) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 camera-frame positions and (N, 3) uint8 colours or None (after :func:`_cloud_view`)."""
    try:
        return cloud.points.xyz(), cloud.points.rgb()
    except (KeyError, ValueError) as exc:
        raise MalformedCloudError(f"cloud from {cloud.vehicle!r} has unreadable points: {exc}") from exc


def _cloud_view(cloud: object) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 camera-frame positions (a view of the decoded message, no copy) and its records;
    raises MalformedCloudError for anything but a readable CameraCloud."""
    if not isinstance(cloud, CameraCloud):
        raise MalformedCloudError(f"perceive_clouds takes CameraCloud messages, got {type(cloud).__name__}")
    try:
        return cloud.points.xyz32(), cloud.points.to_records()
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
    thin: np.ndarray  # (M,) bool: the points the plane and cluster stages use (see image_thinning)


@dataclass
class SelectionMemo:
    """Each vehicle's last per-point pass, so a cloud fused again with a newer one is not filtered twice.

    Keyed by the very message (its points' data object), stamp, seq, pose and the colour decision; a reused
    pass reports its stages with 0 s and says so in the note.
    """

    by_vehicle: dict[str, _Selected] = field(default_factory=dict)
    near: dict[str, _Near] = field(default_factory=dict)  # each vehicle's last cloud near the tracked pipe
    reused: int = 0
    track: PipeModel | None = None  # the last pipe found: the next frames look for it there first
    track_sources: tuple[str, ...] = ()  # the vehicles whose clouds it was found in
    tracked_points: dict[str, int] = field(default_factory=dict)  # how many of its points each vehicle saw
    detected_stamp: int = 0  # the newest source stamp of the last full detection [ns]
    tracked: int = 0  # frames answered by tracking


def _memo_key(cloud: CameraCloud) -> tuple[object, ...]:
    return (cloud.points.data, cloud.stamp, cloud.seq, cloud.T_world_camera)


def _same_cloud(a: tuple[object, ...], b: tuple[object, ...]) -> bool:
    """The same message: the very same data object (no string comparison of 6 MB), same stamp, seq and pose."""
    return len(a) == len(b) and a[0] is b[0] and a[1:] == b[1:]


def _in_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the (N, 3) points inside the axis-aligned box [lo, hi], one column at a time."""
    x = p[:, 0]
    keep = (x >= lo[0]) & (x <= hi[0])
    idx = np.flatnonzero(keep)
    for k in (1, 2):
        c = p[idx, k]
        idx = idx[(c >= lo[k]) & (c <= hi[k])]
    return idx


def _to_world(p: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points moved by the (4, 4) pose T, column by column (no BLAS call: a matrix product
    on a loaded machine spends more time spinning up its threads than computing)."""
    out = np.empty((p.shape[0], 3))
    x, y, z = (p[:, k].astype(np.float64) for k in range(3))
    for k in range(3):
        out[:, k] = T[k, 0] * x + T[k, 1] * y + T[k, 2] * z + T[k, 3]
    return out


def _select_world(cloud: CameraCloud, xyz_cam: np.ndarray, rgb: np.ndarray | None, colour_used: bool,
                  cfg: PerceptionConfig) -> _Selected:  # fmt: skip
    log = _Log(prefix=f"{cloud.vehicle}:")
    idx, why = _select(xyz_cam, rgb, cfg, log)
    xyz = _to_world(xyz_cam[idx], cloud.T_world_camera.to_matrix()) if not why else np.zeros((0, 3))
    colours = rgb[idx] if colour_used and rgb is not None and not why else np.zeros((xyz.shape[0], 3), np.uint8)
    thin = image_thinning(idx, cloud.intrinsics.width, idx.size) if not why else np.zeros(0, dtype=bool)
    return _Selected((), colour_used, xyz, colours, why, log.stages, log.warnings, thin)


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
    # decoded before any work, so a malformed message raises first (a remembered cloud was read before);
    # the float64 arrays of the per-point pass are made only when a full detection needs them
    for i, c in enumerate(clouds):
        if i not in memo_hits:
            _cloud_view(c)
    has_rgb = [{"red", "green", "blue"} <= set(c.points.field_names()) for c in clouds]
    log = _Log()
    parts_xyz, parts_rgb, parts_origin, parts_thin, reasons = [], [], [], [], []
    used: list[str] = []
    colour_used = bool(clouds) and all(has_rgb) and cfg.colour.mode != "none"
    # a vehicle that joins may see another stretch of the pipe: tracked only within the detection's views
    seen_before = memo is not None and {c.vehicle for c in clouds} <= set(memo.track_sources)
    if memo is not None and clouds and seen_before and _tracking_due(memo, cfg, max(c.stamp for c in clouds)):
        tracked = _perceive_tracked(clouds, colour_used, cfg, memo, log)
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
            xyz_cam, rgb = _cloud_arrays(cloud)
            part = _select_world(cloud, xyz_cam, rgb, colour_used, cfg)
            part.key, part.colour_used = _memo_key(cloud), colour_used
            log.stages.extend(part.stages)
            if memo is not None:
                memo.by_vehicle[cloud.vehicle] = part
        log.warnings.extend(part.warnings)
        if part.why:
            reasons.append(f"{cloud.vehicle}: {part.why}")
            continue
        used.append(cloud.vehicle)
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
        fused = np.concatenate(parts_xyz)
        origins = np.concatenate(parts_origin)
        colour = _colour_stage(np.concatenate(parts_rgb) if colour_used else None, cfg, log)
        sel, why = _geometry(fused, origins, colour, cfg, log, np.concatenate(parts_thin))
        part_of = _part_index(parts_xyz)
        if memo is not None:
            memo.track = log.model if not why else None
            memo.detected_stamp = max(c.stamp for c in clouds)
            per_source = np.bincount(part_of[sel], minlength=len(used))
            memo.tracked_points = {v: int(n) for v, n in zip(used, per_source, strict=True)} if not why else {}
            memo.track_sources = tuple(sorted(used)) if not why else ()
        if why:
            reasons.append(why)
            sel = sel[:0]
        points = fused[sel]
        colours = np.concatenate(parts_rgb)[sel] if colour_used else None
        source = part_of[sel]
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
        points=_pack(points, colours, source),
        viewpoints=tuple(viewpoints),
        stages=tuple(log.stages),
        warnings=tuple(log.warnings),
    )


def _part_index(parts: list[np.ndarray]) -> np.ndarray:
    """(sum N_i,) uint8: for each row of the concatenated (N_i, 3) parts, the index of the part it came from."""
    return np.concatenate([np.full(x.shape[0], i, dtype=np.uint8) for i, x in enumerate(parts)])


def _tracking_due(memo: SelectionMemo, cfg: PerceptionConfig, newest: int) -> bool:
    """A pipe to track, and not yet time for the periodic full detection: the clouds' newest stamp
    ``newest`` [ns] within ``redetect_seconds`` after the detection's (stamps, not the clock, so a replay
    decides as the mission did; a stamp older than the detection's starts a new stream)."""
    period = int(cfg.shape.redetect_seconds * 1e9)
    return memo.track is not None and period > 0 and memo.detected_stamp <= newest < memo.detected_stamp + period


def _track_box(model: PipeModel, reach: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """World box around the tracked pipe: its extent lengthened by ``reach`` at both ends (so that it can grow
    as more of it comes into view), widened by its radius, 4 bands and 0.1 m."""
    a, b = (e.to_numpy() for e in model.ends)
    d = model.axis_direction.to_numpy()
    a, b = a - reach * d, b + reach * d
    margin = 4.0 * max(model.inlier_band, 0.002) + model.radius + 0.1
    return np.minimum(a, b) - margin, np.maximum(a, b) + margin


def _perceive_tracked(
    clouds: list[CameraCloud], colour_used: bool, cfg: PerceptionConfig, memo: SelectionMemo, log: _Log
) -> PipeCloud | None:
    """The stream's fast path: each cloud's points inside the tracked pipe's box (tested in the camera's own
    frame, so only those are moved to the world), then :func:`_track`. None when tracking fails (the full
    detection runs instead). Only for vehicles that were in the detection: one that joins may see another
    stretch of the pipe, so its first cloud is detected in full."""
    assert memo.track is not None
    log.start()
    lo, hi = _track_box(memo.track)
    xyz_parts, rgb_parts, origin_parts, n_in, reused = [], [], [], 0, 0
    for cloud in clouds:
        near = memo.near.get(cloud.vehicle)
        fits = near is not None and _same_cloud(near.key, _memo_key(cloud)) and near.colour_used == colour_used
        if near is None or not fits or (lo < near.lo).any() or (hi > near.hi).any():
            near = _near_box(cloud, lo - _BOX_SLACK, hi + _BOX_SLACK, colour_used)
            memo.near[cloud.vehicle] = near
        else:
            reused += 1
        n_in += near.n_in
        xyz_parts.append(near.xyz)
        rgb_parts.append(near.rgb)
        origin_parts.append(np.broadcast_to(near.origin, near.xyz.shape))
    fused = np.concatenate(xyz_parts)
    note = "points near the tracked pipe, each cloud in its own frame"
    note += f" ({reused} cloud(s) as in their last frame)" if reused else ""
    log.done("track box", n_in, fused.shape[0], note)
    expected = sum(memo.tracked_points.get(c.vehicle, 0) for c in clouds)
    sel, _ = _track(fused, np.concatenate(origin_parts), cfg, memo, log, expected)
    if sel is None:
        return None
    source = _part_index(xyz_parts)[sel]
    colours = np.concatenate(rgb_parts)[sel] if colour_used else None
    return PipeCloud(
        stamp=max(c.stamp for c in clouds),
        sources=tuple(c.vehicle for c in clouds),
        source_stamps=tuple(c.stamp for c in clouds),
        found=True,
        points=_pack(fused[sel], colours, source),
        viewpoints=tuple(Vector3.of(c.T_world_camera.to_matrix()[:3, 3]) for c in clouds),
        stages=tuple(log.stages),
        warnings=tuple(log.warnings),
    )


_BOX_SLACK = 0.05  # [m] a cloud's box points are kept this much wider, so the next frames' boxes fit inside


@dataclass
class _Near:
    """One cloud's points inside a world box around the tracked pipe (moved to the world), for reuse while
    the same message is fused again and the pipe's box stays inside ``lo``-``hi``."""

    key: tuple[object, ...]  # see _memo_key
    colour_used: bool
    lo: np.ndarray  # (3,) world box the points were taken from
    hi: np.ndarray
    xyz: np.ndarray  # (M, 3) world
    rgb: np.ndarray  # (M, 3) uint8 (zeros without colours)
    origin: np.ndarray  # (3,) the camera position
    n_in: int  # points of the cloud


def _near_box(cloud: CameraCloud, lo: np.ndarray, hi: np.ndarray, colour_used: bool) -> _Near:
    """The cloud's points inside the world box [lo, hi], tested in the camera's own frame (against the box's
    bounding box there, then in the world), so only those few are moved."""
    xyz_cam, records = _cloud_view(cloud)
    T = cloud.T_world_camera.to_matrix()
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    c_cam = (corners - T[:3, 3]) @ T[:3, :3]  # the box's corners in the camera frame
    idx = _in_box(xyz_cam, c_cam.min(axis=0), c_cam.max(axis=0))  # NaN points fail every comparison
    world = _to_world(xyz_cam[idx], T)
    inside = _in_box(world, lo, hi)
    idx, world = idx[inside], world[inside]
    if colour_used:
        rec = records[idx]
        rgb = np.column_stack([rec["red"], rec["green"], rec["blue"]]).astype(np.uint8)
    else:
        rgb = np.zeros((idx.size, 3), np.uint8)
    return _Near(_memo_key(cloud), colour_used, lo, hi, world, rgb, T[:3, 3].copy(), xyz_cam.shape[0])


def _track(
    xyz: np.ndarray, origins: np.ndarray, cfg: PerceptionConfig, memo: SelectionMemo, log: _Log, expected: int
) -> tuple[np.ndarray | None, str]:
    """The pipe where it was last found: the points in the band of the last cylinder (within its extent and
    a margin), refitted; (indices, '') when that still holds, (None, '') to run the full detection -- when
    the band holds under ``track_share`` of ``expected`` (what the detection found in these vehicles'
    clouds) or the refit strays (axis > 5 deg, radius out of the prior)."""
    model = memo.track
    sc = cfg.shape
    if model is None:
        return None, ""
    log.start()
    floor = 0.002
    box_lo, box_hi = _track_box(model)
    cand = _in_box(xyz, box_lo, box_hi)
    on = _on_surface(model, xyz[cand], origins[cand], floor)
    sel = cand[on]
    if sel.size < sc.track_share * expected or sel.size < 30:
        log.done("track", cand.size, sel.size, f"lost: {sel.size} points in the band, detected {expected}")
        memo.track = None
        return None, ""
    pick = sel if sel.size <= 1500 else np.random.default_rng(cfg.seed).choice(sel, 1500, replace=False)
    refit = _refine_track(model, xyz[pick], origins[pick])
    d0, d1 = model.axis_direction.to_numpy(), refit.axis_direction.to_numpy()
    r0, r1 = cfg.prior.radius
    tol = sc.radius_tolerance
    if abs(float(d0 @ d1)) < np.cos(np.radians(5.0)) or not r0 * (1 - tol) <= refit.radius <= r1 * (1 + tol):
        log.done("track", cand.size, 0, f"lost: the refit turned or left the prior (r {1000 * refit.radius:.1f} mm)")
        memo.track = None
        return None, ""
    # keep the full extent found by detection (a refit on part of the view may see less of it); the band is
    # drawn again only if the refit moved the surface by more than a quarter of it anywhere in the box (the
    # band is 3 sigma wide each side: a shift under 0.75 sigma moves only points in the tails across its edge)
    if _surface_shift(model, refit, box_hi - box_lo) > 0.25 * max(model.inlier_band, floor):
        on = _on_surface(refit, xyz[cand], origins[cand], floor)
        sel = cand[on]
    refit = _grown(refit, xyz[sel])
    length = float(np.linalg.norm(refit.ends[1].to_numpy() - refit.ends[0].to_numpy()))
    if length > 1.2 * cfg.prior.length[1]:
        log.done("track", cand.size, 0, f"lost: the band grew to {length:.2f} m, beyond the length prior")
        memo.track = None
        return None, ""
    memo.tracked += 1
    memo.track = refit
    log.model = refit
    log.done("track", cand.size, sel.size, (
        f"tracked the last pipe: r {1000 * refit.radius:.1f} mm, {sel.size} points in its band "
        f"(full detection every {sc.redetect_seconds:g} s of stamps)"
    ))  # fmt: skip
    return sel, ""


def _grown(model: PipeModel, p: np.ndarray) -> PipeModel:
    """The model's extent widened to the axial span (0.5th to 99.5th percentile) of its band's points ``p``
    (N, 3) where they reach past its ends: a pipe coming into view is followed, 0.3 m per frame at most (the
    track box), and never shrinks between detections (a subset of the views may see less of it)."""
    c, d = model.axis_point.to_numpy(), model.axis_direction.to_numpy()
    t_ends = [float((e.to_numpy() - c) @ d) for e in model.ends]
    lo, hi = min(t_ends), max(t_ends)
    if p.shape[0] >= 30:
        a, b = np.percentile((p - c) @ d, [0.5, 99.5])
        lo, hi = min(lo, float(a)), max(hi, float(b))
    return model.model_copy(update={"ends": (Vector3.of(c + lo * d), Vector3.of(c + hi * d))})


def _surface_shift(a: PipeModel, b: PipeModel, size: np.ndarray) -> float:
    """A bound [m] on how far the surface of ``b`` lies from that of ``a`` within a box of diagonal ``size``
    around them: radius change, plus the axis' shift, plus its turn times the box's diagonal."""
    da, db = a.axis_direction.to_numpy(), b.axis_direction.to_numpy()
    turn = float(np.linalg.norm(np.cross(da, db)))
    w = b.axis_point.to_numpy() - a.axis_point.to_numpy()
    shift = float(np.linalg.norm(w - (w @ da) * da))
    return abs(b.radius - a.radius) + shift + turn * float(np.linalg.norm(size))


def _refine_track(model: PipeModel, p: np.ndarray, o: np.ndarray) -> PipeModel:
    """The tracked model moved to (N, 3) points ``p`` seen from origins ``o``: a few Gauss-Newton steps along
    the rays from where it was (or geometric ones without a ray fit), extent and noise kept."""
    from services.planner.cylinder import refine_cylinder
    from services.planner.noise import NoiseModel, refine_along_rays

    cyl = Cylinder(model.axis_point.to_numpy(), model.axis_direction.to_numpy(), model.radius)
    if model.ray_fit and model.noise_range > 0:
        noise = NoiseModel(model.noise_sigma, model.noise_range, "the tracked model")
        new, _ = refine_along_rays(p, o, cyl, noise, iterations=4)
    else:
        new = refine_cylinder(p, cyl, 4, huber=0.5 * max(model.inlier_band, 1e-3))
    d = new.d if float(new.d @ cyl.d) >= 0 else -new.d
    shift = float((model.axis_point.to_numpy() - new.c) @ d)
    return model.model_copy(
        update={"axis_point": Vector3.of(new.c + shift * d), "axis_direction": Vector3.of(d), "radius": new.r}
    )


def _pack(points: np.ndarray, colours: np.ndarray | None, source: np.ndarray) -> PackedPoints:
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


def precision_recall(indices: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Precision and recall of selected ``indices`` against a (N,) bool ground truth (e.g. label == pipe among
    the points with valid depth). Precision is NaN when nothing is selected, recall NaN when truth is
    empty."""
    truth = np.asarray(truth, dtype=bool)
    tp = int(truth[indices].sum())
    p = tp / indices.size if indices.size else float("nan")
    r = tp / int(truth.sum()) if truth.any() else float("nan")
    return p, r
