"""A strip that the depth calls a plane: is it a pipe whose curvature the depth cannot show?

A pipe seen from outside curves away from its camera across the line of sight: along each ray the range to a
cylinder of radius r grows towards its silhouette's edges, and a quadratic in the lateral coordinate s fitted to
the ranges of points spread evenly over [-r, r] has the coefficient ``0.736 / r`` (45 pi / 192 / r). A plane
strip has none. Whether the data can show it is a matter of the noise at the scale of the object, not per
point: a stereo matcher's errors are correlated over its matching window and its smoothing paths (a pipe's
whole relief is half a pixel of disparity at 2 m with a 12 cm baseline, and the matcher pulls it towards the
whole pixel), so the pipe's relief may come out flattened or erased while every point is "within the noise".

So the range residuals about the strip's best plane are fitted, in cells along the strip's main axis (each
``cell_radii`` x the silhouette radius long, longer than any matching window), with a + b s + c s^2 per cell,
and the cells' spread of c measures the noise of the curvature on the data's own scale. Three answers:

- ``curved``: the mean c is positive beyond 3 standard errors: the strip curves away from its cameras like a
  convex surface does (perhaps less than its silhouette says, as a matcher's flattened relief does);
- ``flat``: a cylinder of the silhouette's radius would have shown c beyond 3 standard errors above what the
  data show: the strip is flat, whatever its outline;
- ``unresolved``: the curvature's noise is as large as a cylinder of that width would show, or the points are a
  stereo matcher's and a cylinder of that width would span less than ``resolvable`` pixels of disparity from
  its near side to its silhouette (``fx B r / z^2``: a matcher's sub-pixel estimate locks towards whole
  pixels and its smoothing flattens what is less, so such a strip's flatness says nothing): the depth cannot
  tell a pipe from a plane strip, and only the outline against the priors can.

The outline (:mod:`.silhouette`: the width across the lines of sight, which depth noise does not enter) and the
length along the axis are then weighed against the priors by the caller (:func:`services.planner.fit`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.planner.silhouette import camera_views, lateral_coordinates, pixel_angles, silhouette

Profile = Literal["curved", "flat", "unresolved"]
_QUADRATIC = 45.0 * np.pi / 192.0  # c x r of -sqrt(r^2 - s^2) fitted with a + c s^2 over uniform s in [-r, r]
_CELL_POINTS = 8  # points a cell needs for its quadratic
_MIN_CELLS = 4
_SHORTEST_CELL = 2.0  # [radii] the shortest cell along the axis a short strip is measured in
_SIGNIFICANT = 3.0  # standard errors


@dataclass(frozen=True)
class StripEvidence:
    """What a plane-like strip's points show across and along their lines of sight."""

    radius: float  # [m] the silhouette's radius (half the width across the lines of sight)
    length: float  # [m] extent along the main axis (1st-99th percentile)
    curvature: float  # [1/m] mean quadratic coefficient of the range residuals across the lines of sight
    error: float  # [1/m] its standard error over the cells
    expected: float  # [1/m] what a cylinder of ``radius`` shows
    cells: int
    direction: np.ndarray  # (3,) the main axis
    centre: np.ndarray  # (3,) the points' centroid
    relief_px: float | None = None  # a stereo matcher's points: the relief of such a cylinder [px of disparity]
    resolvable: float = 0.0  # the least relief [px of disparity] a matcher shows (0: any)
    short: bool = False  # measured in cells shorter than the usual, the strip being too short for four of them

    @property
    def profile(self) -> Profile:
        if _SIGNIFICANT * self.error >= self.expected:
            return "unresolved"
        if self.relief_px is not None and self.relief_px < self.resolvable:
            return "unresolved"
        if self.curvature > _SIGNIFICANT * self.error:
            return "curved"
        if self.expected - self.curvature > _SIGNIFICANT * self.error:
            return "flat"
        return "unresolved"  # neither a plane's nor the cylinder's curvature is ruled out

    def text(self) -> str:
        relief = ""
        if self.relief_px is not None:
            relief = f", {self.relief_px:.2f} px of stereo disparity from its near side to its silhouette"
            if self.relief_px < self.resolvable:
                relief += f" (a matcher shows {self.resolvable:.2f} px)"
        return (
            f"across the lines of sight its ranges curve by {self.curvature:+.1f} +- {self.error:.1f} /m over "
            f"{self.cells} cells where a cylinder of its silhouette's radius {1000 * self.radius:.1f} mm shows "
            f"{self.expected:.1f} /m{relief} ({self.profile}); {self.length:.2f} m long"
        )


def _main_axis(p: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, main axis) of (M, 3) points seen from ``o`` (M, 3): the axis across the mean line of sight
    by PCA of the points projected along it (range noise does not enter), its slope in range by a trimmed
    line fit (wrong matches metres off would turn a plain PCA towards the rays)."""
    view = np.mean(p - o, axis=0)
    view /= max(float(np.linalg.norm(view)), 1e-12)
    centre = np.median(p, axis=0)
    q = p - centre
    depth = q @ view
    flat = q - np.outer(depth, view)
    _, vecs = np.linalg.eigh(flat.T @ flat)
    a = vecs[:, 2]
    t = flat @ a
    use = np.ones(p.shape[0], bool)
    slope = 0.0
    for _ in range(3):
        A = np.column_stack([np.ones(int(use.sum())), t[use]])
        sol, *_ = np.linalg.lstsq(A, depth[use], rcond=None)
        slope = float(sol[1])
        res = np.abs(depth - sol[0] - slope * t)
        keep = res < 3.0 * 1.4826 * max(float(np.median(res)), 1e-6)
        if keep.sum() < 10:
            break
        use = keep
    d = a + slope * view
    return centre, d / np.linalg.norm(d)


def _quadratics(cell: np.ndarray, s: np.ndarray, e: np.ndarray, min_span: float) -> np.ndarray:
    """c of e = a + b s + c s^2 in every cell (labels ``cell`` (K,) >= 0 of (K,) lateral coordinates ``s`` and
    range residuals ``e``), fitted again without the residuals beyond 3 robust sigmas (their median over all
    cells); only cells of at least _CELL_POINTS points whose s spans ``min_span``. All cells at once: the
    sums of their normal equations by bincount, one batched 3 x 3 solve."""
    n_cells = int(cell.max()) + 1 if cell.size else 0
    if n_cells == 0:
        return np.zeros(0)
    count = np.bincount(cell, minlength=n_cells).astype(float)
    s = s - (np.bincount(cell, weights=s, minlength=n_cells) / np.maximum(count, 1))[cell]  # centred per cell
    lo = np.full(n_cells, np.inf)
    hi = np.full(n_cells, -np.inf)
    np.minimum.at(lo, cell, s)
    np.maximum.at(hi, cell, s)
    use = np.ones(s.size, bool)
    sol = np.zeros((n_cells, 3))
    good = np.zeros(n_cells, bool)
    for _ in range(2):
        powers = [np.bincount(cell[use], weights=s[use] ** k, minlength=n_cells) for k in range(5)]
        rhs = [np.bincount(cell[use], weights=e[use] * s[use] ** k, minlength=n_cells) for k in range(3)]
        M = np.stack([np.stack([powers[i + j] for j in range(3)], axis=-1) for i in range(3)], axis=-2)
        b = np.stack(rhs, axis=-1)
        good = (powers[0] >= _CELL_POINTS) & (hi - lo >= min_span) & (np.abs(np.linalg.det(M)) > 1e-30)
        if not good.any():
            return np.zeros(0)
        sol[good] = np.linalg.solve(M[good], b[good][..., None])[..., 0]
        res = np.abs(e - (sol[cell, 0] + sol[cell, 1] * s + sol[cell, 2] * s * s))
        keep = res < 3.0 * 1.4826 * max(float(np.median(res[good[cell]])), 1e-6)
        if np.bincount(cell[keep], minlength=n_cells)[good].min() < _CELL_POINTS:
            break
        use = keep
    return sol[good, 2]


def strip_evidence(
    p: np.ndarray, o: np.ndarray, d: np.ndarray | None = None, cell_radii: float = 4.0,
    relief_per_metre: float | None = None, resolvable: float = 0.0,
) -> StripEvidence | None:  # fmt: skip
    """The curvature evidence of (M, 3) points seen from ray origins ``o`` (M, 3) about the main axis ``d``
    (None: the points' own); None when they show no silhouette (a camera in a bore, too few points) or fill
    fewer than four cells. ``relief_per_metre``: for a stereo matcher's points, the disparity [px] a cylinder's
    relief spans per metre of its radius (:func:`disparity_per_metre`; None: not a matcher's); the relief of a
    cylinder of the silhouette's radius is then weighed against ``resolvable`` px."""
    centre, main = _main_axis(p, o)
    d = main if d is None else d / np.linalg.norm(d)
    q = p - centre
    sil = silhouette(centre, d, 0.0, p, o)
    if sil is None or sil.radius <= 0:
        return None
    r = sil.radius
    v = p - o
    t_ray = np.linalg.norm(v, axis=1)
    u = v / np.maximum(t_ray, 1e-12)[:, None]
    lateral, _ = lateral_coordinates(centre, d, p, o)
    along = q @ d
    lo, hi = np.percentile(along, [1, 99])
    views, which = camera_views(o)

    def cells_of(step: float) -> np.ndarray:
        """The quadratic coefficient of each cell ``step`` long along the axis, every camera's."""
        cell = np.floor((along - lo) / step).astype(np.int64)
        coefficients = []
        for k in range(views.shape[0]):
            mine = which == k
            # the reference: the plane through the axis that faces this camera; each ray's range beyond it
            normal = u[mine].mean(axis=0)
            normal -= (normal @ d) * d
            normal /= max(float(np.linalg.norm(normal)), 1e-12)
            cos = u @ normal
            ok = mine & (np.abs(cos) > 0.25) & (cell >= 0)  # cell < 0: beyond the 1st percentile along the axis
            e = (q[ok] @ normal) / cos[ok]
            # a cell must span most of the strip's width (r of its 2 r)
            coefficients.append(_quadratics(cell[ok], lateral[ok], e, r))
        return np.concatenate(coefficients) if coefficients else np.zeros(0)

    # cells of cell_radii radii along the axis; a strip too short to fill _MIN_CELLS of them is measured again in
    # shorter cells, down to _SHORTEST_CELL radii (each still spans the strip's width with points to spare)
    c, short = cells_of(cell_radii * r), False
    shorter = max(_SHORTEST_CELL * r, (hi - lo) / _MIN_CELLS)
    if c.size < _MIN_CELLS and shorter < cell_radii * r:
        c, short = cells_of(shorter), True
    if c.size < _MIN_CELLS:
        return None
    return StripEvidence(
        radius=r, length=float(hi - lo), curvature=float(c.mean()), error=float(c.std(ddof=1) / np.sqrt(c.size)),
        expected=_QUADRATIC / r, cells=int(c.size), direction=d, centre=centre,
        relief_px=None if relief_per_metre is None else relief_per_metre * r, resolvable=resolvable,
        short=short,
    )  # fmt: skip


STEREO_SHARE = 0.5  # points are a stereo matcher's when at least this share of them are (the outline then decides)


def disparity_per_metre(
    p: np.ndarray, o: np.ndarray, baselines: np.ndarray | None, ray_step: float = 1.0
) -> float | None:
    """The disparity [px] between a cylinder's near side and its silhouette per metre of its radius, seen from
    the stereo cameras of (M, 3) points ``p`` (origins ``o``, baselines (M,)): B / (z^2 a), a the pixel angle
    (1 / fx) read off the rays (every ``ray_step``-th pixel of their images), at the points' median range; a
    cylinder of radius r spans r times this. None when most points are not a matcher's."""
    if baselines is None:
        return None
    stereo = baselines > 0
    if stereo.mean() < STEREO_SHARE:
        return None
    ps, os_ = p[stereo], o[stereo]
    z = float(np.median(np.linalg.norm(ps - os_, axis=1)))
    angle = float(np.median(pixel_angles(ps, os_, ray_step)))
    if z <= 0 or angle <= 0:
        return None
    return float(np.median(baselines[stereo])) / (z * z * angle)
