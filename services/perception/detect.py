"""Full detection: the geometric stages that find the pipe in a fused cloud.

voxel -> planes (support and background peeled one by one, RANSAC, noise-aware band) -> outliers -> cluster
-> shape (each cluster's cylinder evidence against the priors, :mod:`.objects`) -> the pieces on the chosen
cylinder's axis -> every input point inside its band.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from schemas.messages import PipeModel, ShapeKind, StageReport
from services.perception import objects
from services.perception import stages as st
from services.perception.config import PerceptionConfig
from services.perception.points import in_box
from services.planner.config import PlannerConfig
from services.planner.cylinder import Cylinder
from services.planner.fit import fit_pipe, subset_ray_step
from services.planner.noise import ray_residuals


class StageLog:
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


_VOXEL_POINTS = 40_000  # the plane and cluster stages see at most this many points (an even subsample)


def image_thinning(pixels: np.ndarray, width: int, n_total: int) -> np.ndarray:
    """(M,) bool over the points at flat ``pixels`` indices of an organised image ``width`` wide: every s-th
    row and column, s chosen so that at most about _VOXEL_POINTS of the ``n_total`` points remain. A regular
    grid in the image keeps far surfaces connected where a random subsample leaves holes."""
    s = int(np.ceil(np.sqrt(n_total / _VOXEL_POINTS))) if n_total > _VOXEL_POINTS else 1
    if s <= 1 or pixels.size == 0:
        return np.ones(pixels.shape[0], dtype=bool)
    return _grid_mask(width, int(pixels.max()) // width + 1, s)[pixels]


Stereo = tuple[np.ndarray, float]
"""(the stereo baseline of each input point's camera (N,) [m], 0: not a matcher's; how many pixels apart the
rays of the points the clusters are made of lie: the thinning's step)"""


@lru_cache(maxsize=8)
def _grid_mask(width: int, height: int, s: int) -> np.ndarray:
    """(height * width,) bool: pixels on every s-th row and column (cached: one per image size)."""
    rows = np.zeros(height, dtype=bool)
    cols = np.zeros(width, dtype=bool)
    rows[::s] = True
    cols[::s] = True
    return (rows[:, None] & cols[None, :]).reshape(-1)


def detect(
    xyz: np.ndarray, origins: np.ndarray | None, colour: np.ndarray | None, cfg: PerceptionConfig, log: StageLog,
    thin: np.ndarray | None = None, baselines: np.ndarray | None = None,
) -> tuple[np.ndarray, str]:  # fmt: skip
    """Indices (into xyz, (N, 3)) of the pipe, and a reason when there is none. ``origins`` (N, 3): the
    sensor position of each point (None: unknown, a map frame); ``colour`` (N,) bool: in the colour window;
    ``thin`` (N,) bool: the points the plane and cluster stages use (None: an even random subsample);
    ``baselines`` (N,): the stereo baseline of each point's camera [m] (0 or None: not a stereo matcher's)."""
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
    pts = np.take(xyz, sub, axis=0).astype(np.float64, copy=False)  # np.take: 3-4x faster than xyz[sub] here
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
        outcome = _attempt(xyz, origins, colour, sub, vox, inverse, alive_k, list(planes), cfg, baselines)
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
    baselines: np.ndarray | None = None,
) -> tuple[np.ndarray, str, list[StageReport], PipeModel | None]:  # fmt: skip
    """Outliers, clusters and the choice on the voxels still ``alive``: (indices, reason, stage reports)."""
    log = StageLog()
    none = np.zeros(0, dtype=np.int64)
    alive = alive.copy()
    oc = cfg.outliers
    if oc.enabled:
        live = np.flatnonzero(alive)
        m = live.size
        alive[live[~st.statistical_inliers(np.take(vox, live, axis=0), oc.neighbours, oc.std_ratio)]] = False
        log.done("outliers", m, int(alive.sum()), f"k={oc.neighbours}, std_ratio={oc.std_ratio}")

    live = np.flatnonzero(alive)
    tol = max(cfg.cluster.tolerance, 2.5 * cfg.voxel_size())
    labels = st.euclidean_clusters(np.take(vox, live, axis=0), tol)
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
    clusters = big[: cfg.shape.max_clusters]
    # the clusters' points are the thinned grid: neighbouring rays about this many pixels apart
    stereo = None if baselines is None else (baselines, float(np.sqrt(xyz.shape[0] / max(sub.size, 1))))
    sel, why = _choose(xyz, origins, colour, sub, point_label, clusters, planes, cfg, log, stereo)
    return sel, why, log.stages, log.model


def _choose(
    xyz: np.ndarray, origins: np.ndarray | None, colour: np.ndarray | None, sub: np.ndarray,
    point_label: np.ndarray, clusters: np.ndarray, planes: list[_Background], cfg: PerceptionConfig, log: StageLog,
    stereo: Stereo | None = None,
) -> tuple[np.ndarray, str]:  # fmt: skip
    """The pipe among ``clusters`` (labels of the subsampled points ``sub``), by :func:`objects.judge`; then
    the pieces on its axis, and the input points inside its band."""
    pcfg = objects.fit_config(cfg)
    members = {int(k): sub[point_label == k] for k in clusters}
    shares = {k: None if colour is None else float(colour[idx].mean()) for k, idx in members.items()}
    # A cluster's score is at most its point count times its colour factor: clusters are judged from the
    # highest such bound down, and the rest stay unjudged once an accepted one scores above all their bounds.
    bound = {k: idx.size * objects.score_factor(shares[k], cfg) for k, idx in members.items()}
    pending = sorted(members, key=lambda k: -bound[k])
    verdicts: list[objects.ClusterVerdict] = []
    accepted: list[objects.ClusterVerdict] = []
    best_why = ""
    while True:
        ceiling = bound[pending[0]] if pending else -np.inf
        if accepted and accepted[0].score >= ceiling:
            best = accepted.pop(0)
            sel, why, model = _collect(xyz, origins, members, best, cfg, stereo)
            if sel.size:
                log.model = model
                note = f"pipe {best.describe()} from {why}; clusters: {_summary(verdicts, pending, bound)}"
                log.done("shape", int(sum(i.size for i in members.values())), sel.size, note)
                return sel, ""
            best_why = why
            log.warnings.append(f"cluster #{best.label}: {why}")
            continue
        if not pending:
            break
        k = pending.pop(0)
        verdict = _verdict(k, xyz, origins, members[k], shares[k], planes, cfg, pcfg, stereo)
        verdicts.append(verdict)
        if not verdict.why:
            accepted.append(verdict)
            accepted.sort(key=lambda v: -v.score)
    summary = _summary(verdicts, pending, bound)
    if best_why:
        reason = f"no accepted cluster makes a pipe of the expected length ({best_why}); clusters: {summary}"
    else:
        reason = f"{len(verdicts)} clusters, none is the pipe: {summary}"
    log.done("shape", int(sum(i.size for i in members.values())), 0, reason)
    return np.zeros(0, dtype=np.int64), reason


def _verdict(
    k: int, xyz: np.ndarray, origins: np.ndarray | None, idx: np.ndarray, share: float | None,
    planes: list[_Background], cfg: PerceptionConfig, pcfg: PlannerConfig, stereo: Stereo | None = None,
) -> objects.ClusterVerdict:  # fmt: skip
    """One cluster's verdict; its own random stream, so it does not depend on which others were judged."""
    o = None if origins is None else np.take(origins, idx, axis=0)
    p = np.take(xyz, idx, axis=0).astype(np.float64)
    residue = max((bg.residue_share(p, o) for bg in planes), default=0.0)
    if residue >= 0.5:
        why = f"{100 * residue:.0f}% of its points lie within twice the band of a removed plane: its residue"
        return objects.ClusterVerdict(k, idx.size, None, 0.0, why)
    rays = None if stereo is None else (stereo[0][idx], stereo[1])
    return objects.judge(k, p, o, share, cfg, pcfg, np.random.default_rng([cfg.seed, k]), rays)


def _summary(verdicts: list[objects.ClusterVerdict], pending: list[int], bound: dict[int, float]) -> str:
    """The first verdicts, and how many clusters were left unjudged (none of them could have scored higher)."""
    text = "; ".join(v.describe() for v in verdicts[:6])
    if pending:
        text += f"; {len(pending)} smaller not judged (score at most {max(bound[k] for k in pending):.0f})"
    return text


def _collect(
    xyz: np.ndarray, origins: np.ndarray | None, members: dict[int, np.ndarray], best: objects.ClusterVerdict,
    cfg: PerceptionConfig, stereo: Stereo | None = None,
) -> tuple[np.ndarray, str, PipeModel]:  # fmt: skip
    """(indices of the pipe's points, a note, the model) from the best cluster and the pieces on its axis, or
    ([], why, the model).

    Pieces join by :func:`_pieces`; the cylinder is then fitted again on all of them and the pieces gathered
    once more, since a short first piece (a far pipe split by its noise, one vehicle's end of it) extrapolates
    its axis poorly. The refit (:func:`_refit`) first takes a piece only partly on the first cylinder whole:
    another vehicle's view of the pipe that the extrapolated axis cuts through at an angle is then fitted with the
    best piece, where its on-band part alone pulls the refit off both (seed 1 mission 57: 10 % of the far piece
    in the band, a refit on it 4 deg off with a 4 mm band, the pipe cut to one piece). When that is no cylinder
    the best piece lies on (a mixed cluster: the pipe lying on its bar), the on-band parts are refitted."""
    model = best.model
    assert model is not None
    floor = 0.002
    group: list[np.ndarray] = []
    lo = hi = 0.0
    for round_ in range(2):
        group, fit_on, lo, hi = _pieces(xyz, origins, members, best.label, model, cfg, floor)
        if round_ == 1 or len(group) == 1:
            break
        refit = _refit(xyz, origins, group[0], model, [fit_on, group], cfg, floor, stereo)
        if refit is None:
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
    cand = in_box(xyz, box_lo, box_hi)
    c, d = model.axis_point.to_numpy(), model.axis_direction.to_numpy()
    t = (np.take(xyz, cand, axis=0) - c) @ d
    cand = cand[(t >= lo - cfg.voxel_size()) & (t <= hi + cfg.voxel_size())]
    on = on_surface(
        model, np.take(xyz, cand, axis=0), None if origins is None else np.take(origins, cand, axis=0), floor
    )
    return cand[on], f"{len(group)} piece(s), {length:.2f} m", model


def _refit(
    xyz: np.ndarray, origins: np.ndarray | None, best: np.ndarray, model: PipeModel, choices: list[list[np.ndarray]],
    cfg: PerceptionConfig, floor: float, stereo: Stereo | None = None,
) -> PipeModel | None:  # fmt: skip
    """The cylinder fitted on the first of ``choices`` (lists of point indices) that gives one the pieces can be
    gathered on, or None: a cylinder on which the best cluster's points on the first ``model`` (indices ``best``)
    still lie (``merge_share`` of them in its band), with a band at least half the first model's at the same range
    (the same points are not less noisy together than apart)."""
    tried: list[np.ndarray] = []
    for choice in choices:
        union = np.concatenate(choice)
        if any(np.array_equal(union, t) for t in tried):
            continue
        tried.append(union)
        pick = union if union.size <= 3000 else np.random.default_rng(cfg.seed).choice(union, 3000, replace=False)
        refit = fit_pipe(
            xyz[pick], objects.fit_config(cfg), origins=None if origins is None else origins[pick],
            baselines=None if stereo is None or origins is None else stereo[0][pick],
            ray_step=1.0 if stereo is None else subset_ray_step(stereo[1], union.size, pick.size),
        )  # fmt: skip
        if refit.shape != ShapeKind.CYLINDER or refit.inlier_band < 0.5 * _band_at_range(model, refit.noise_range):
            continue
        on = on_surface(refit, xyz[best], None if origins is None else origins[best], floor)
        if on.mean() >= cfg.shape.merge_share:
            return refit
    return None


def _band_at_range(model: PipeModel, r: float) -> float:
    """The model's inlier band at range ``r`` from the sensor [m] (its band when it has no noise range)."""
    return float(objects.band_at(model, np.array([r]), 0.0)[0]) if r > 0 else model.inlier_band


def _pieces(
    xyz: np.ndarray, origins: np.ndarray | None, members: dict[int, np.ndarray], best: int, model: PipeModel,
    cfg: PerceptionConfig, floor: float,
) -> tuple[list[np.ndarray], list[np.ndarray], float, float]:  # fmt: skip
    """The on-surface points of the best cluster and of each piece that joins it, the points to refit them on
    (a partly-on piece whole), and their axial span.

    A piece that lies on the cylinder (``merge_share`` of its points in the band, however far along the axis)
    is aligned with it: it joins across any gap that keeps the pipe within the prior's longest length, since
    the extrapolated band it lies in already tests its alignment (two vehicles at a long pipe's ends see pieces
    over a metre apart). A piece only partly on it (a mixed cluster, or a piece the extrapolated axis cuts
    through at an angle) joins within ``merge_gap``."""
    first = members[best]
    on_best = on_surface(model, xyz[first], None if origins is None else origins[first], floor)
    parts = [first[on_best]] if on_best.any() else [first]
    fit_on = [parts[0]]
    lo, hi = objects.axial_span(model, xyz[parts[0]])
    longest = 1.2 * cfg.prior.length[1]
    pending: list[tuple[np.ndarray, np.ndarray, bool]] = []  # (on-surface points, refit points, aligned)
    for k, idx in members.items():
        if k == best:
            continue
        o = None if origins is None else np.take(origins, idx, axis=0)
        on = on_surface(model, np.take(xyz, idx, axis=0), o, floor)
        if on.mean() >= cfg.shape.merge_share:
            pending.append((idx[on], idx[on], True))
        elif on.sum() >= max(30, 0.02 * first.size):
            pending.append((idx[on], idx, False))  # the part of a mixed cluster that lies on the pipe
    while pending:  # nearest along the axis first, so a chain of pieces joins across its gaps
        spans = [objects.axial_span(model, xyz[piece]) for piece, _, _ in pending]
        gaps = [max(a - hi, lo - b, 0.0) for a, b in spans]
        joinable = [
            k for k, (_, _, aligned) in enumerate(pending)
            if (max(hi, spans[k][1]) - min(lo, spans[k][0]) <= longest if aligned else gaps[k] <= cfg.shape.merge_gap)
        ]  # fmt: skip
        if not joinable:
            break
        k = min(joinable, key=lambda j: gaps[j])
        piece, refit_points, _ = pending.pop(k)
        parts.append(piece)
        fit_on.append(refit_points)
        lo, hi = min(lo, spans[k][0]), max(hi, spans[k][1])
    return parts, fit_on, lo, hi


def on_surface(model: PipeModel, p: np.ndarray, o: np.ndarray | None, floor: float) -> np.ndarray:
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
        plane = st.ransac_plane(np.take(vox, live, axis=0), pc, rng)
        if plane is None or plane.inliers.size < max(pc.min_inliers, pc.min_share * int(alive.sum())):
            break
        e0, e1 = plane.extents
        on_plane = np.take(vox, live[plane.inliers], axis=0)
        cover = _coverage(on_plane, plane.normal)
        flat = _flatness(on_plane, plane.normal, rng) if cover >= pc.min_coverage else 0.0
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
        dist = np.take(vox, band_idx, axis=0) @ plane.normal + plane.d
        near = np.abs(dist) < pc.max_band
        o_near = None if vox_origin is None else vox_origin[band_idx[near]]
        in_band = np.take(vox, band_idx[near], axis=0)
        bg = _background(plane.normal, plane.d, dist[near], o_near, in_band, cfg)
        band = bg.band(in_band, o_near)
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


def _plane_axes(normal: np.ndarray) -> np.ndarray:
    """(2, 3) unit axes spanning the plane of unit ``normal``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(normal, helper)
    a /= np.linalg.norm(a)
    return np.stack([a, np.cross(normal, a)])


def _coverage(p: np.ndarray, normal: np.ndarray, cells: int = 10) -> float:
    """Share of a coarse cells x cells grid over the (1st-99th percentile) extent of (K, 3) in-plane points
    that holds any of them: near 1 for a wall or a table with things on it, low for a plane that only cuts
    through other surfaces (lines of intersection, scattered noise)."""
    axes = _plane_axes(normal)
    uv = np.column_stack([p @ axes[0], p @ axes[1]])
    lo, hi = np.percentile(uv, 1, axis=0), np.percentile(uv, 99, axis=0)
    ij = np.floor((uv - lo) / np.maximum(hi - lo, 1e-9) * cells).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < cells), axis=1)
    return float(np.unique(ij[ok, 0] * cells + ij[ok, 1]).size / (cells * cells))


@dataclass(frozen=True)
class _CellBands:
    """A plane's removal band measured cell by cell over the plane, for a cloud with no sensor positions: its
    thickness cannot be scaled by range there, and one band for the whole plane is the far, noisy part's (a
    table seen from 0.5 to 3 m, whose band would swallow a canister lying on its near end)."""

    axes: np.ndarray  # (2, 3) unit in-plane axes
    corner: np.ndarray  # (2,) the grid's lower corner in in-plane coordinates [m]
    size: float  # side of a cell [m]
    shape: tuple[int, int]  # cells along each axis
    widths: np.ndarray  # (shape[0] * shape[1],) band of each cell [m]

    def cell_of(self, p: np.ndarray) -> np.ndarray:
        """(N,) flat cell index of (N, 3) points (beyond the grid: its nearest edge cell)."""
        ij = np.floor((p @ self.axes.T - self.corner) / self.size).astype(np.int64)
        i = np.clip(ij[:, 0], 0, self.shape[0] - 1)
        return i * self.shape[1] + np.clip(ij[:, 1], 0, self.shape[1] - 1)


@dataclass(frozen=True)
class _Background:
    """A removed background plane n . p + d = 0 and its removal band: ``width`` [m] at range ``r_ref`` from
    the sensor, growing with range squared (``r_ref`` 0: the same everywhere); without sensor positions,
    ``cells`` holds it cell by cell over the plane."""

    normal: np.ndarray  # (3,)
    d: float
    width: float
    r_ref: float
    cfg_min: float
    cfg_max: float
    cells: _CellBands | None = None

    def band(self, p: np.ndarray, origins: np.ndarray | None) -> np.ndarray:
        if origins is None or self.r_ref <= 0:
            if self.cells is not None:
                return self.cells.widths[self.cells.cell_of(p)]
            return np.full(p.shape[0], self.width)
        scale = (np.linalg.norm(p - origins, axis=1) / self.r_ref) ** 2
        return np.clip(self.width * scale, self.cfg_min, self.cfg_max)

    def residue_share(self, p: np.ndarray, origins: np.ndarray | None) -> float:
        """Share of (K, 3) points within twice the band of the plane: the leftovers of a thick, noisy wall."""
        if p.shape[0] == 0:
            return 0.0
        return float((np.abs(p @ self.normal + self.d) < 2.0 * self.band(p, origins)).mean())


CELL_VOXELS = 30  # a cell of a plane with fewer voxels near the plane takes the whole plane's band


def _cell_bands(normal: np.ndarray, dist: np.ndarray, p: np.ndarray, size: float, width: float,
                lo: float, hi: float, cfg: PerceptionConfig) -> _CellBands:  # fmt: skip
    """The band of each ``size`` cell over the plane, from the (K,) distances ``dist`` of the (K, 3) voxels
    ``p`` near it (band_sigmas x their robust thickness in that cell, clipped to [lo, hi]); ``width`` where a
    cell holds fewer than CELL_VOXELS."""
    axes = _plane_axes(normal)
    uv = p @ axes.T
    corner = uv.min(axis=0)
    size = max(size, float(np.max(uv.max(axis=0) - corner)) / 1000.0)  # at most 1000 x 1000 cells
    shape = tuple(int(k) for k in np.floor((uv.max(axis=0) - corner) / size).astype(np.int64) + 1)
    grid = _CellBands(axes, corner, size, (shape[0], shape[1]), np.full(shape[0] * shape[1], width))
    cell = grid.cell_of(p)
    order = np.argsort(cell, kind="stable")
    cells, starts, counts = np.unique(cell[order], return_index=True, return_counts=True)
    absd = np.abs(dist[order])
    for c, s0, n in zip(cells, starts, counts, strict=True):
        if n >= CELL_VOXELS:
            grid.widths[c] = np.clip(cfg.planes.band_sigmas * 1.4826 * float(np.median(absd[s0 : s0 + n])), lo, hi)
    return grid


def _background(
    normal: np.ndarray, d: float, dist: np.ndarray, origins: np.ndarray | None, p: np.ndarray, cfg: PerceptionConfig
) -> _Background:
    """The removal band of a plane from the (K,) distances ``dist`` of the voxels near it: band_sigmas x their
    robust thickness (MAD) within ``max_band``, scaled by (range / median range)^2 when the sensor positions
    are known, else measured cell by cell over the plane (cells of the smallest background plane's side);
    never below the RANSAC distance's half nor above ``max_band``."""
    pc = cfg.planes
    lo, hi = pc.distance / 2, pc.max_band
    core = np.abs(dist) < pc.max_band
    if core.sum() < 10:
        return _Background(normal, d, pc.distance, 0.0, lo, hi)
    if origins is None:
        mad = float(np.median(np.abs(dist[core])))
        width = float(np.clip(pc.band_sigmas * 1.4826 * mad, lo, hi))
        side = pc.span_factor * 2.0 * cfg.prior.radius[1]
        cells = _cell_bands(normal, dist[core], p[core], side, width, lo, hi, cfg)
        return _Background(normal, d, width, 0.0, lo, hi, cells)
    r = np.linalg.norm(p - origins, axis=1)
    r_ref = max(float(np.median(r[core])), 1e-6)
    mad = float(np.median(np.abs(dist[core]) / np.maximum((r[core] / r_ref) ** 2, 1e-9)))
    return _Background(normal, d, pc.band_sigmas * 1.4826 * mad, r_ref, lo, hi)
