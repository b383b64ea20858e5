"""Fit a pipe model to segmented points: the thesis' PCA baseline and a robust cylinder fit.

``method="pca"`` is the baseline of the thesis (section 3.5): the principal axis of the points through their
centroid, radius the mean distance of the points from that axis. On a pipe seen from one side the centroid
lies 0.64-0.79 R off the true axis towards the camera (``reference/vehicle_facts.md``): a biased axis.

``method="fit"``: PCA, then RANSAC hypotheses from point-normal pairs (kNN-PCA normals) on a random subset, plus
a circle fit about the PCA axis; a short local refinement of the best few (LO-RANSAC); geometric least squares
(Gauss-Newton, Huber weights) on the inliers of a larger random subset; then a comparison with plane, sphere and
box models (:mod:`services.planner.shapes`). With the rays' origins the fit is made along them and its radius
checked against the silhouette (:mod:`services.planner.silhouette`); with each point's stereo baseline too, a
stereo matcher's pipe beyond ``baseline / stereo_relief_error`` takes the silhouette's radius (its depth relief,
a fraction of a pixel of disparity, says less about the radius than its outline). Each model says how far its
radius may be off (``radius_doubt``: :func:`outline_doubt` for a radius read off the outline,
:func:`depth_radius_doubt` for one from the depth). Only ``shape == cylinder`` is planned on. Extent, residual
and inlier ratio are measured on every point. Subsets are prefixes of one seeded random draw
(:func:`draw_pool`), so the same input always gives the same model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from schemas.geometry import Vector3
from schemas.messages import PipeModel, ShapeKind
from services.planner import shapes
from services.planner.config import PlannerConfig
from services.planner.cylinder import (
    Cylinder,
    basis_perpendicular,
    circle_hypothesis,
    knn_pca,
    msac_cost,
    radial_distance,
    ransac_cylinder,
    refine_cylinder,
)
from services.planner.errors import PointArrayError
from services.planner.noise import (
    NoiseModel,
    noise_from_ray_residuals,
    noise_from_spread,
    ray_jacobian,
    ray_residuals,
    refine_along_rays,
)
from services.planner.silhouette import pixel_angles, silhouette
from services.planner.strip import STEREO_SHARE, disparity_per_metre, strip_evidence

Method = Literal["fit", "pca"]
_DEGENERATE = 1e-4  # [m] spread below which a direction of the cloud counts as absent
_FAR = 1e6  # [m] coordinates this large are treated like NaN (their squares would overflow the fit)


def clean_points(points: np.ndarray) -> tuple[np.ndarray, int]:
    """(N, 3) finite float64 rows of ``points`` and the number of rows dropped as NaN/inf (or beyond 1e6 m)."""
    arr, keep = _finite_rows(points)
    return (arr if keep is None else arr[keep]), (0 if keep is None else int((~keep).sum()))


def _finite_rows(points: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float array and the (N,) mask of its usable rows (None: every row)."""
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PointArrayError(f"points must be an (N, 3) array of numbers: {exc}") from exc
    if arr.size == 0:
        return np.zeros((0, 3)), None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PointArrayError(f"points must have shape (N, 3), got {arr.shape}")
    with np.errstate(invalid="ignore"):
        if float(np.abs(arr).max()) < _FAR:  # fast path: every row is usable (NaN fails the comparison)
            return arr, None
        return arr, (np.abs(arr) < _FAR).all(axis=1)  # False for NaN and inf too


def _origins(origins: np.ndarray | None, n_rows: int, keep: np.ndarray | None) -> np.ndarray | None:
    """(N, 3) ray origins for the kept rows, from None, one (3,) origin or (n_rows, 3) of them."""
    if origins is None:
        return None
    o = np.asarray(origins, dtype=float)
    if o.shape == (3,):
        o = np.broadcast_to(o, (n_rows, 3))
    if o.shape != (n_rows, 3) or not np.isfinite(o).all():
        raise PointArrayError(f"origins must be one finite (3,) point or ({n_rows}, 3) of them, got {o.shape}")
    return np.ascontiguousarray(o if keep is None else o[keep])


def _baselines(baselines: np.ndarray | float | None, n_rows: int, keep: np.ndarray | None) -> np.ndarray | None:
    """(N,) stereo baselines [m] for the kept rows (0: not a stereo matcher's point), from None, one for all rows or
    (n_rows,) of them; None when no row is a stereo matcher's."""
    if baselines is None:
        return None
    b = np.asarray(baselines, dtype=float)
    if b.ndim == 0:
        b = np.full(n_rows, float(b))
    if b.shape != (n_rows,) or not np.isfinite(b).all() or (b < 0).any():
        raise PointArrayError(f"baselines must be one finite value >= 0 or ({n_rows},) of them, got {b.shape}")
    if not (b > 0).any():
        return None
    return b if keep is None else b[keep]


def pca_axes(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid (3,), eigenvalues (3,) descending and eigenvectors (3, 3) as columns, of (N, 3) points."""
    centroid = p.mean(axis=0)
    cov = (p - centroid).T @ (p - centroid) / p.shape[0]
    vals, vecs = np.linalg.eigh(cov)
    return centroid, vals[::-1].clip(min=0.0), vecs[:, ::-1]


def axial_extent(t: np.ndarray, gap: float, bin_size: float = 0.01) -> tuple[float, float]:
    """(lo, hi) of the densest run of axial coordinates, bridging empty stretches shorter than ``gap``.

    Bins holding fewer than a tenth of the typical bin count (sparse outliers beyond the ends) are ignored.
    """
    lo0 = float(t.min())
    bins = np.floor((t - lo0) / bin_size).astype(np.int64)
    counts = np.bincount(bins)
    occupied = np.flatnonzero(counts >= max(2.0, 0.1 * float(np.median(counts[counts > 0]))))
    if occupied.size == 0:
        return lo0, float(t.max())
    splits = np.flatnonzero(np.diff(occupied) > max(1, round(gap / bin_size))) + 1
    runs = np.split(occupied, splits)
    best = max(runs, key=lambda run: int(counts[run].sum()))
    keep = (bins >= best[0]) & (bins <= best[-1])
    return float(t[keep].min()), float(t[keep].max())


def visible_arc(p: np.ndarray, cyl: Cylinder, bin_deg: float) -> float:
    """Angle of the circumference covered by (N, 3) surface points [rad], counted in bins of ``bin_deg``."""
    e1, e2 = basis_perpendicular(cyl.d)
    w = p - cyl.c
    phi = np.arctan2(w @ e2, w @ e1)
    nbins = max(1, round(360.0 / bin_deg))
    counts = np.bincount(((phi + np.pi) / (2 * np.pi) * nbins).astype(np.int64) % nbins, minlength=nbins)
    if counts.max() == 0:
        return 0.0
    covered = counts >= max(1.0, 0.1 * float(np.median(counts[counts > 0])))
    return float(covered.sum() * 2 * np.pi / nbins)


def _signed(d: np.ndarray, reference: tuple[float, float, float]) -> np.ndarray:
    """d signed to point along the first of (reference, y, z) that it is not nearly perpendicular to."""
    for ref in (np.asarray(reference, dtype=float), np.eye(3)[1], np.eye(3)[2]):
        s = float(d @ ref) / max(float(np.linalg.norm(ref)), 1e-12)
        if abs(s) > 0.1:
            return d if s > 0 else -d
    return d


def _model(
    kind: ShapeKind,
    method: Method,
    cyl: Cylinder,
    extent: tuple[float, float],
    config: PlannerConfig,
    *,
    arc: float = 0.0,
    residual: float = 0.0,
    inlier_ratio: float = 0.0,
    count: int = 0,
    note: str = "",
    noise: NoiseModel | None = None,
    band: float = 0.0,
    ray_fit: bool = False,
    doubt: float = 0.0,
) -> PipeModel:
    d = _signed(cyl.d / np.linalg.norm(cyl.d), config.axis_reference)
    t0, t1 = (extent[0], extent[1]) if d @ cyl.d > 0 else (-extent[1], -extent[0])
    ends = (cyl.c + t0 * d, cyl.c + t1 * d)
    return PipeModel(
        shape=kind,
        method=method,
        axis_point=Vector3.of(0.5 * (ends[0] + ends[1])),
        axis_direction=Vector3.of(d),
        radius=float(cyl.r),
        radius_doubt=float(doubt),
        length=float(t1 - t0),
        ends=(Vector3.of(ends[0]), Vector3.of(ends[1])),
        center_of_mass=Vector3.of(ends[0] + config.com_fraction * (ends[1] - ends[0])),
        visible_arc=float(min(arc, 2 * np.pi)),
        residual=float(residual),
        inlier_ratio=float(np.clip(inlier_ratio, 0.0, 1.0)),
        point_count=count,
        noise_sigma=0.0 if noise is None else float(noise.sigma_ref),
        noise_range=0.0 if noise is None else float(noise.r_ref),
        inlier_band=float(band),
        ray_fit=ray_fit,
        note=note,
    )


def _empty(method: Method, config: PlannerConfig, count: int, note: str, p: np.ndarray | None = None) -> PipeModel:
    c = p.mean(axis=0) if p is not None and p.size else np.zeros(3)
    cyl = Cylinder(c, np.array([1.0, 0.0, 0.0]), 0.0)
    return _model(ShapeKind.UNKNOWN, method, cyl, (0.0, 0.0), config, count=count, note=note)


def pool_indices(n: int, config: PlannerConfig, rng: np.random.Generator) -> np.ndarray:
    """Up to ``pool_size`` of range(n) in random order: every subset the fit uses is a prefix of it."""
    return rng.choice(n, size=config.pool_size, replace=False) if n > config.pool_size else rng.permutation(n)


def draw_pool(p: np.ndarray, config: PlannerConfig, rng: np.random.Generator) -> np.ndarray:
    """Up to ``pool_size`` of the (N, 3) points in random order (see :func:`pool_indices`)."""
    return p[pool_indices(p.shape[0], config, rng)]


def inlier_band(noise: NoiseModel, config: PlannerConfig) -> float:
    """|distance to surface| of an inlier [m] at the noise model's reference range."""
    if config.inlier_threshold is not None:
        return config.inlier_threshold
    return float(min(config.max_inlier_threshold, config.inlier_sigmas * noise.sigma_ref))


@dataclass(frozen=True)
class FitDetail:
    """What the fit computed on the way, reused by the candidate generator inside :func:`plan`."""

    points: np.ndarray  # (N, 3) the finite input points
    residuals: np.ndarray  # (N,) signed distance to the fitted surface [m]
    pool: np.ndarray  # (M, 3) random subset (see draw_pool), the neighbours of normals and projections
    tree: cKDTree  # over the pool
    threshold: float = 0.01  # the inlier band at the noise's reference range [m]


def _surface_model(
    kind: ShapeKind, method: Method, p: np.ndarray, along: np.ndarray, e: np.ndarray, cyl: Cylinder,
    arc_points: np.ndarray, config: PlannerConfig, note: str, band: np.ndarray | float, noise: NoiseModel | None,
    ray_fit: bool, doubt: float = 0.0,
) -> PipeModel:  # fmt: skip
    """The PipeModel of cylinder ``cyl`` on all points ``p`` (axial coordinates ``along``, residuals ``e``,
    inlier band per point or one for all): inliers, extent, arc; ``doubt``: its radius_doubt."""
    inl = np.abs(e) < band
    extent = axial_extent(along[inl] if inl.sum() >= 2 else along, config.extent_gap)
    rms = float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else float(np.sqrt(np.mean(e**2)))
    arc_e = cyl.residuals(arc_points)
    band_ref = float(np.median(band)) if np.ndim(band) else float(band)
    arc_pts = arc_points[np.abs(arc_e) < band_ref]
    arc = visible_arc(arc_pts if arc_pts.shape[0] >= 2 else arc_points, cyl, config.arc_bin_deg)
    return _model(
        kind, method, cyl, extent, config, arc=arc, residual=rms, inlier_ratio=float(inl.mean()),
        count=p.shape[0], note=note, noise=noise, band=band_ref, ray_fit=ray_fit, doubt=doubt,
    )  # fmt: skip


def _robust_cylinder(
    pool: np.ndarray, normals: np.ndarray, config: PlannerConfig, rng: np.random.Generator, thr: float
) -> Cylinder | None:
    """RANSAC on pool points with their kNN normals (point-normal pairs plus a PCA-axis circle fit; the
    normals (M, 3) of the pool's first M points), a short local refinement of the best few hypotheses, then
    two rounds of least squares on a larger prefix of the pool; ``thr`` is the inlier band [m]."""
    sample = pool[: min(config.ransac_points, normals.shape[0])]
    normals = normals[: sample.shape[0]]
    _, _, vecs = pca_axes(sample)
    pca = circle_hypothesis(sample, vecs[:, 0], thr)
    tops = ransac_cylinder(
        sample, normals, rng, config.ransac_hypotheses, config.ransac_score_points, thr,
        float(np.cos(np.radians(config.normal_threshold_deg))), (config.min_radius, config.max_radius),
        extra=() if pca is None else (pca,),
    )  # fmt: skip
    if pca is not None and all(x is not pca for x in tops):
        tops.append(pca)  # long thin pipes: the PCA axis is often better than every sampled pair
    if not tops:
        return None
    local = pool[: config.ransac_points]
    refined = []
    for cyl in tops:  # locally optimised RANSAC: refine each of the best few before choosing
        inl = local[np.abs(cyl.residuals(local)) < thr]
        new = refine_cylinder(inl, cyl, 4, huber=0.5 * thr) if inl.shape[0] >= 6 else cyl
        refined.append(new if _valid(new, config) else cyl)
    costs = msac_cost(
        local, np.array([x.c for x in refined]), np.array([x.d for x in refined]),
        np.array([x.r for x in refined]), thr,
    )  # fmt: skip
    cyl = refined[int(np.argmin(costs))]
    subset = pool[: config.refine_points]
    for iterations in (config.refine_iterations, max(3, config.refine_iterations // 3)):
        inl = subset[np.abs(cyl.residuals(subset)) < thr]
        if inl.shape[0] < 6:
            break
        new = refine_cylinder(inl, cyl, iterations, huber=0.5 * thr)
        if not _valid(new, config):
            break
        cyl = new
    return cyl


def _valid(cyl: Cylinder, config: PlannerConfig) -> bool:
    finite = bool(np.isfinite(cyl.c).all() and np.isfinite(cyl.d).all() and np.isfinite(cyl.r))
    return finite and config.min_radius <= cyl.r <= config.max_radius


def _along_rays(
    cyl: Cylinder, p: np.ndarray, o: np.ndarray, noise: NoiseModel, band: float, config: PlannerConfig
) -> tuple[Cylinder, NoiseModel] | None:
    """The geometric fit ``cyl`` refined along the rays from origins ``o`` to points ``p`` (both (M, 3)),
    twice: with the local-plane noise, then with the noise its own range residuals show. None when it fails
    or strays (axis turned more than 10 deg, radius out of the configured range)."""
    near = np.abs(cyl.residuals(p)) < 2.0 * band
    if near.sum() < 20:
        return None
    p, o = p[near], o[near]
    ranges = np.linalg.norm(p - o, axis=1)
    current, model = cyl, noise
    for _ in range(2):
        new, res = refine_along_rays(p, o, current, model)
        if _strays(new, cyl, config):
            return None
        inl = _ray_inliers(res, ranges, model, config)
        if inl.sum() < 20:
            return None
        current, model = new, noise_from_ray_residuals(res[inl], ranges[inl], config.noise_floor)
    return current, model


def _strays(new: Cylinder, start: Cylinder, config: PlannerConfig) -> bool:
    """A refit not to use: not finite, radius out of the configured range, or axis turned > 10 deg from start's."""
    return not _valid(new, config) or abs(float(new.d @ start.d)) < np.cos(np.radians(10.0))


def _ray_inliers(res: np.ndarray, ranges: np.ndarray, noise: NoiseModel, config: PlannerConfig) -> np.ndarray:
    """(N,) bool: range residuals ``res`` within ``inlier_sigmas`` of the noise at their ``ranges``."""
    return np.abs(res) < config.inlier_sigmas * noise.sigma(ranges, res.size)


def _away_from_cameras(p: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(3,) unit direction across the axis ``d`` along the mean line of sight from origins ``o`` to points ``p``."""
    view = np.mean(p - o, axis=0)
    view -= (view @ d) * d
    return view / max(float(np.linalg.norm(view)), 1e-12)


def outline_doubt(
    p: np.ndarray, o: np.ndarray, b: np.ndarray | None, config: PlannerConfig, ray_step: float = 1.0
) -> float:
    """How far a radius read off the outline of (N, 3) points seen from ``o`` may be from the true one [m]: the
    outline's edge error (``outline_edge_error`` pixels, ``stereo_outline_edge_error`` when most points are a
    stereo matcher's, baselines ``b`` > 0) times one pixel's width at the points' range, their median (the
    points every ``ray_step``-th pixel of their images: see :func:`~services.planner.silhouette.pixel_angles`)."""
    stereo = b is not None and bool((b > 0).mean() >= STEREO_SHARE)
    edge = config.stereo_outline_edge_error if stereo else config.outline_edge_error
    width = pixel_angles(p, o, ray_step) * np.linalg.norm(p - o, axis=1)
    return edge * float(np.median(width))


def depth_radius_doubt(
    cyl: Cylinder, p: np.ndarray, o: np.ndarray, noise: NoiseModel, silhouette_radius: float | None = None
) -> float:
    """How far the radius of a fit along the rays to (N, 3) points seen from ``o`` may be off [m]: three standard
    errors from the Gauss-Newton normal matrix of the range residuals of the points within 3 sigmas (``noise``),
    as if their errors were independent, and at least how far the silhouette's radius, measured whole, lies from
    it. Real depth errs in steps and in patches (quantised, correlated over a matcher's window), which the
    standard error does not see: on the RGB-D and Kinect real scans it is about 0.3 mm where the radius is off
    by 0.4-1.5 mm, and the silhouette's disagreement, 2.2-6.8 mm, covers that (not on the pyRANSAC-3D tube:
    1.5 mm where the fit is 8.3 mm off a reference of 6 mm spread itself). A camera inside the bore sees no
    silhouette: only the standard error is left (0.2 mm in the sewer scans, off by 0.3 and 1.5 mm). 0 when
    neither can be computed."""
    gap = abs(cyl.r - silhouette_radius) if silhouette_radius is not None else 0.0
    v = p - o
    t = np.linalg.norm(v, axis=1)
    keep = t > 1e-6
    if keep.sum() < 10:
        return gap
    p, o, t = p[keep], o[keep], t[keep]
    res, J = ray_jacobian(cyl, o, v[keep] / t[:, None], t)
    sig = np.maximum(noise.sigma(t, t.size), 1e-6)
    inl = np.abs(res) < 3.0 * sig
    if inl.sum() < 10:
        return gap
    Jw = J[inl] / sig[inl, None]
    try:
        cov = np.linalg.inv(Jw.T @ Jw)
    except np.linalg.LinAlgError:
        return gap
    var = float(cov[4, 4])
    standard = 3.0 * float(np.sqrt(var)) if np.isfinite(var) and var > 0 else 0.0
    return max(standard, gap)


def subset_ray_step(ray_step: float, n_points: int, n_used: int) -> float:
    """The ``ray_step`` of ``n_used`` points drawn at random from ``n_points`` that were every ray_step-th pixel
    of their images: the rays of the subset lie sqrt(n_points / n_used) times further apart again."""
    return ray_step * (float(np.sqrt(n_points / n_used)) if 0 < n_used < n_points else 1.0)


_AGREED_STEPS = 3  # Gauss-Newton steps of the refit with a silhouette radius inside the check's tolerance


def outline_first(p: np.ndarray, o: np.ndarray, b: np.ndarray | None, config: PlannerConfig) -> str:
    """Why the outline of (M, 3) points seen from ``o`` (M, 3) says more about the radius than their depth relief
    ('' when it does not): most of them are a stereo matcher's (baselines ``b`` (M,) > 0) beyond the range where
    its relief is the surer. A matcher errs in depth by some share of a pixel of disparity, z^2 / (fx B) each,
    and in the outline by some pixels, z / fx each, both correlated over its window: the radius from the relief
    is off by about z^2 e_d / (fx B), the silhouette's by about z e_o / fx, so the outline wins beyond
    z = B e_o / e_d (``stereo_relief_error`` = e_d / e_o), whatever the focal length and the object."""
    if b is None or config.stereo_relief_error is None:
        return ""
    stereo = b > 0
    if stereo.mean() < STEREO_SHARE:
        return ""
    z = float(np.median(np.linalg.norm(p[stereo] - o[stereo], axis=1)))
    base = float(np.median(b[stereo]))
    beyond = base / config.stereo_relief_error
    if z <= beyond:
        return ""
    return (
        f"stereo depth at {z:.2f} m on a {base:.2f} m baseline, whose relief is less sure than its outline "
        f"beyond {beyond:.2f} m"
    )


def _silhouette_check(
    cyl: Cylinder, p: np.ndarray, o: np.ndarray, noise: NoiseModel, band: float, config: PlannerConfig,
    b: np.ndarray | None = None,
) -> tuple[Cylinder, NoiseModel, str, float | None]:  # fmt: skip
    """The ray fit ``cyl`` checked against the radius its points (M, 3) near the surface show across the lines
    of sight from ``o`` (:mod:`.silhouette`): kept when they agree, else the axis fitted again along the rays
    with the silhouette's radius (a stereo matcher's depth profile flattened across a pipe, or depth noise
    as large as the radius, makes the ray fit's radius wrong while the silhouette stays). Stereo points
    (baselines ``b`` (M,) > 0) beyond the range where their relief is surer than their outline
    (:func:`outline_first`) take the silhouette's radius whenever it is whole, agreeing or not. Returns the
    cylinder, its noise model, a note ('' when the fit was kept) and the silhouette's radius when it was measured
    whole (centred on the axis; else None): a second measure of the radius for :func:`depth_radius_doubt`."""
    near = np.abs(cyl.residuals(p)) < 2.0 * band
    if config.silhouette_tolerance is None or near.sum() < 30:
        return cyl, noise, "", None
    p, o = p[near], o[near]
    outline = outline_first(p, o, None if b is None else b[near], config)
    sil = silhouette(cyl.c, cyl.d, cyl.r, p, o)
    agree = sil is not None and sil.agrees(cyl.r, config.silhouette_tolerance)
    whole = sil.radius if sil is not None and sil.whole else None
    if sil is None or (agree and not outline):
        return cyl, noise, "", whole
    r_sil = sil.radius
    # off-centre: part of the pipe's width is hidden (or the points are not one cylinder): the depth fit stays
    if whole is None or not config.min_radius <= r_sil <= config.max_radius:
        return cyl, noise, "", whole
    # start with the near surface where the depth fit put it: the axis moved towards the cameras by the change
    start = Cylinder(cyl.c - (cyl.r - r_sil) * _away_from_cameras(p, o, cyl.d), cyl.d, r_sil)
    # a radius that agrees needs only a few steps from there (the fit is over its time budget already)
    new, res = refine_along_rays(p, o, start, noise, iterations=_AGREED_STEPS if agree else 12, fixed_radius=True)
    if _strays(new, cyl, config) or res.size < 30:
        return cyl, noise, "", whole
    ranges = np.linalg.norm(p - o, axis=1)[: res.size]
    inl = _ray_inliers(res, ranges, noise, config)
    if inl.sum() >= 20:
        noise = noise_from_ray_residuals(res[inl], ranges[inl], config.noise_floor)
    why = f" ({outline})" if outline else ""
    note = (
        f"radius {1000 * r_sil:.1f} mm from the silhouette{why}: the depth profile along the rays gave "
        f"{1000 * cyl.r:.1f} mm"
    )
    return new, noise, note, whole


_ELONGATION = 4.0  # a strip promoted to a pipe is at least this many of its silhouette's diameters long


def _pipe_by_outline(
    p: np.ndarray, o: np.ndarray, noise: NoiseModel, config: PlannerConfig, axis: np.ndarray | None,
    relief_per_metre: float | None = None,
) -> tuple[Cylinder | None, str]:  # fmt: skip
    """A strip of (M, 3) points seen from ``o`` (M, 3) that the depth calls a plane, judged by what depth noise
    does not enter (:mod:`.strip`): when its ranges curve away from the cameras across the lines of sight, or
    their noise at the object's scale cannot show whether they do, and its silhouette is as wide as the
    expected radius and it is elongated, it is the pipe: the cylinder of the silhouette's radius fitted along
    the rays; ``axis``: the depth fit's axis direction (None: the strip's own); ``relief_per_metre``: a stereo
    matcher's disparity per metre of radius (:func:`~services.planner.strip.disparity_per_metre`), whose relief
    under ``stereo_resolvable_relief`` it cannot show. Where the silhouette about ``axis`` is outside the priors,
    the strip's own main axis is measured too and the narrower kept. Returns (that cylinder or None, what was
    found)."""
    ev = strip_evidence(p, o, axis, relief_per_metre=relief_per_metre, resolvable=config.stereo_resolvable_relief)
    r0, r1 = config.expect_radius
    lo, hi = r0 * (1 - config.radius_tolerance), r1 * (1 + config.radius_tolerance)
    if axis is not None and (ev is None or not lo <= ev.radius <= hi):
        # the depth fit that sent the strip here may have tilted its axis too (a few points of a bar beside the pipe
        # do), and about a tilted axis the silhouette widens past the priors: then the strip's own main axis is
        # asked, and kept where its silhouette is narrower. Only then: the main axis minimises the spread across
        # it, so the narrower of the two every time ran radii 5-6 mm short in marine snow at 2.5 m
        own = strip_evidence(p, o, None, relief_per_metre=relief_per_metre, resolvable=config.stereo_resolvable_relief)
        if own is not None and (ev is None or own.radius < ev.radius):
            ev = own
    if ev is None:
        return None, ""
    why = []
    if ev.profile == "flat":
        why.append("its depth shows a flat strip")
    elif ev.short and ev.profile != "curved":  # a short strip is taken for a pipe only when it is seen to curve
        why.append(f"a {ev.length:.2f} m strip whose depth does not show it curve")
    if not lo <= ev.radius <= hi:
        why.append(f"its silhouette radius is outside the expected {1000 * r0:.0f}-{1000 * r1:.0f} mm")
    shortest = max(config.expect_length[0], 2 * _ELONGATION * ev.radius)
    if ev.length < shortest:
        why.append(f"{ev.length:.2f} m long < {shortest:.2f} m")
    text = ev.text()
    if why or not config.min_radius <= ev.radius <= config.max_radius:
        return None, f"{text}: not a pipe by its outline ({', '.join(why) or 'radius out of range'})"
    away = _away_from_cameras(p, o, ev.direction)
    start = Cylinder(ev.centre + ev.radius * away, ev.direction, ev.radius)  # the strip is its near side
    new, res = refine_along_rays(p, o, start, noise, fixed_radius=True)
    if _strays(new, start, config) or res.size < 30:
        return None, f"{text}: the cylinder of its silhouette does not fit along the rays"
    return new, text


def relief_hidden(relief_per_metre: float | None, r: float, config: PlannerConfig) -> bool:
    """A stereo matcher's points (their disparity per metre of radius given,
    :func:`~services.planner.strip.disparity_per_metre`) on which a cylinder of radius ``r`` would span less
    disparity than the matcher shows (``stereo_resolvable_relief``)."""
    return relief_per_metre is not None and relief_per_metre * r < config.stereo_resolvable_relief


def fit_detailed(
    points: np.ndarray, config: PlannerConfig, method: Method = "fit", origins: np.ndarray | None = None,
    baselines: np.ndarray | float | None = None, ray_step: float = 1.0,
) -> tuple[PipeModel, FitDetail | None]:  # fmt: skip
    """:func:`fit_pipe` plus the intermediate arrays (None when the cloud is empty or degenerate)."""
    if method not in ("fit", "pca"):
        raise PointArrayError(f"method must be 'fit' or 'pca', got {method!r}")
    arr, keep = _finite_rows(points)
    o_all = _origins(origins, arr.shape[0], keep)
    b_all = None if o_all is None else _baselines(baselines, arr.shape[0], keep)
    p = arr if keep is None else arr[keep]
    dropped = 0 if keep is None else int((~keep).sum())
    n = p.shape[0]
    if n < config.min_points:
        why = "empty cloud" if n == 0 and dropped == 0 else f"too few points: {n} valid"
        extra = f" ({dropped} NaN/inf rows dropped)" if dropped else ""
        return _empty(method, config, n, f"{why}{extra}; need at least {config.min_points}", p), None
    rng = np.random.default_rng(config.seed)
    idx = pool_indices(n, config, rng)
    pool = p[idx]
    o_pool = None if o_all is None else o_all[idx]
    b_pool = None if b_all is None else b_all[idx]
    sample = pool[: config.sample_size]
    centroid, vals, vecs = pca_axes(p if method == "pca" else sample)
    spread = np.sqrt(vals)
    if spread[0] < _DEGENERATE or spread[1] < _DEGENERATE:
        what = "coincide" if spread[0] < _DEGENERATE else "are collinear"
        note = f"points {what}: spread {1000 * spread[0]:.3f} / {1000 * spread[1]:.3f} mm on the main axes"
        return _empty(method, config, n, note, p), None
    tree = cKDTree(pool)
    ranges_sample = None if o_pool is None else np.linalg.norm(sample - o_pool[: sample.shape[0]], axis=1)
    # one kNN PCA for both the noise (the spread of the sample's neighbourhoods) and RANSAC's normals
    m = max(config.sample_size, config.ransac_points)
    spread_knn, normals = knn_pca(pool[:m], config.normal_neighbours, pool, tree)
    noise = noise_from_spread(spread_knn[: sample.shape[0]], ranges_sample, config.noise_floor)
    band = inlier_band(noise, config)
    rayed, radius_note, outlined, sil_radius = False, "", False, None
    if method == "pca":
        d = vecs[:, 0]
        cyl: Cylinder | None = Cylinder(centroid, d, float(radial_distance(p, centroid, d).mean()))
        kind, note = (
            ShapeKind.CYLINDER,
            "thesis PCA baseline: axis through the centroid, radius = mean distance",
        )
    else:
        cyl = _robust_cylinder(pool, normals, config, rng, band)
        shape_cyl, shape_noise = cyl, noise  # what the shape is judged on: the depth fit
        if cyl is not None and o_pool is not None and config.ray_fit:
            sub = slice(0, config.refine_points)
            refined = _along_rays(cyl, pool[sub], o_pool[sub], noise, band, config)
            if refined is not None:
                cyl, noise = refined
                band, rayed = inlier_band(noise, config), True
                shape_cyl, shape_noise = cyl, noise
                # the depth profile says whether the points curve; the silhouette may say by how much
                b_sub = None if b_pool is None else b_pool[sub]
                cyl, noise, radius_note, sil_radius = _silhouette_check(
                    cyl, pool[sub], o_pool[sub], noise, band, config, b_sub
                )
                band = inlier_band(noise, config)
        shape_band = inlier_band(shape_noise, config)
        sigma = shape_band / config.inlier_sigmas if config.inlier_threshold is None else shape_noise.sigma_ref
        dist, rays = (None if shape_cyl is None else shape_cyl.residuals(sample)), None
        if rayed and shape_cyl is not None and o_pool is not None:
            v = sample - o_pool[: sample.shape[0]]
            t = np.linalg.norm(v, axis=1)
            rays = v / np.maximum(t, 1e-12)[:, None]
            dist = ray_residuals(shape_cyl, o_pool[: sample.shape[0]], rays, t)
        kind, note = shapes.classify(
            sample, dist, rng, shape_band, sigma, config.min_inlier_ratio, config.max_residual, config.model_penalty,
            config.box_plane_share, rays,
        )  # fmt: skip
        note = radius_note if kind == ShapeKind.CYLINDER else note
        sub = slice(0, config.refine_points)
        # measured once for both uses below (None without a stereo matcher's points)
        per_metre = None
        if o_pool is not None and b_pool is not None:
            per_metre = disparity_per_metre(pool[sub], o_pool[sub], b_pool[sub], ray_step)
        # a matcher's depth that cannot show a pipe's relief cannot show its arc either: the outline decides
        flattened = (
            config.outline_when_flattened and kind == ShapeKind.CYLINDER and shape_cyl is not None
            and relief_hidden(per_metre, min(shape_cyl.r, config.expect_radius[1]), config)
        )  # fmt: skip
        if (kind in (ShapeKind.PLANE, ShapeKind.UNKNOWN) or flattened) and o_pool is not None:
            axis = None if shape_cyl is None else shape_cyl.d
            outline, why = _pipe_by_outline(pool[sub], o_pool[sub], shape_noise, config, axis, per_metre)
            if outline is not None:
                cyl, kind, rayed, outlined = outline, ShapeKind.CYLINDER, True, True
                note = f"a pipe by its outline, where depth alone cannot say so: {why}; the depth's verdict: {note}"
            elif why:
                note = f"{note}; {why}"
    if cyl is None:
        cyl = Cylinder(centroid, vecs[:, 0], float(radial_distance(sample, centroid, vecs[:, 0]).mean()))
    along, e = cyl.coordinates(p)
    per_point: np.ndarray | float = band
    if o_all is not None and noise.r_ref > 0 and config.inlier_threshold is None:
        ranges = np.linalg.norm(p - o_all, axis=1)
        per_point = np.minimum(config.max_inlier_threshold, config.inlier_sigmas * noise.sigma(ranges, n))
    doubt = 0.0
    if rayed and o_all is not None and o_pool is not None and kind == ShapeKind.CYLINDER:
        if outlined or radius_note:
            doubt = outline_doubt(p, o_all, b_all, config, ray_step)
        else:
            sub = slice(0, config.refine_points)
            doubt = depth_radius_doubt(cyl, pool[sub], o_pool[sub], noise, sil_radius)
    pipe = _surface_model(kind, method, p, along, e, cyl, sample, config, note, per_point, noise, rayed, doubt)
    return pipe, FitDetail(p, e, pool, tree, band)


def fit_pipe(
    points: np.ndarray, config: PlannerConfig, method: Method = "fit", origins: np.ndarray | None = None,
    baselines: np.ndarray | float | None = None, ray_step: float = 1.0,
) -> PipeModel:  # fmt: skip
    """Fit the pipe to (N, 3) points [m, any frame]; raises only for a malformed array, not for bad geometry.

    Empty, too few, coincident or collinear points give ``shape=unknown`` with the reason in ``note``; a
    plane, sphere or box gives that shape with the fit numbers in ``note``. NaN/inf rows are dropped.
    ``origins``: where each point's ray started (the camera position, one (3,) or (N, 3)); the fit is then
    made along the rays with range-dependent noise (see :mod:`services.planner.noise`). ``baselines``: the
    stereo baseline of the camera that saw each point [m] (one for all or (N,); 0: not a stereo matcher's), used
    with ``origins`` to weigh the depth relief against the outline (:func:`outline_first`). ``ray_step``: the
    points are every ray_step-th pixel of their images along each axis (a thinned cloud: perception judges its
    clusters on a grid of every few pixels), so that one pixel read off the rays is that many times smaller.
    Raises :class:`~services.planner.errors.PointArrayError` for an array that is not (N, 3) numbers.
    """
    return fit_detailed(points, config, method, origins, baselines, ray_step)[0]
