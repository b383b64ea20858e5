"""Which cluster is the pipe: cylinder evidence of each cluster, weighed against the priors.

Every cluster left after the background planes are gone is fitted with the planner's robust cylinder fit
(noise measured in the cluster itself, along the camera rays when the sensor positions are known) on a random
subset of its points, and judged:

- refused with its numbers when the fit calls it a plane, a box or a sphere, or no model fits; when the radius
  misses the prior's range (with a tolerance); when it shows less than ``min_arc_deg`` of circumference or
  fewer than ``min_inlier_ratio`` of its points lie on the cylinder; when it is longer than the prior allows;
  when its points go round more of the circumference than its cameras can see and over ``max_hidden_share``
  of them lie beyond every camera's silhouette by more than its noise can turn them (:func:`hidden_share`:
  noise, not a surface);
- otherwise scored: points on the cylinder x min(1, length / the prior's shortest) x the colour factor
  (:func:`colour_factor`: 1 - w when under 20 % of its points lie in the colour window, 1 + w over 80 %; 1
  without colours). Colour moves the score; it never accepts a cluster the geometry refuses.

The best cluster's cylinder then collects the pieces on its axis (a pipe cut in two by a post, the halves
two vehicles see) and keeps, of all of them, the points inside its inlier band: the bar it lies on, ropes and
flying pixels at its silhouette fall away. The pipe's length over all pieces must fit the prior too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.messages import PipeModel, ShapeKind
from services.perception.config import PerceptionConfig
from services.perception.stages import dominant_line, shape_stats
from services.planner.config import PlannerConfig
from services.planner.cylinder import Cylinder, basis_perpendicular
from services.planner.fit import fit_pipe, outline_first, relief_hidden, subset_ray_step
from services.planner.silhouette import camera_views, silhouette
from services.planner.strip import disparity_per_metre


@dataclass(frozen=True)
class ClusterVerdict:
    """One cluster's judgement."""

    label: int
    points: int  # points of the cluster (input resolution)
    model: PipeModel | None
    score: float  # 0 when refused
    why: str  # '' when accepted, else the reason with numbers
    one_object: bool = False  # refused as one cylinder too wide, its depth fit and outline agreeing (see judge)

    def describe(self) -> str:
        m = self.model
        geo = "" if m is None else (
            f"{m.shape.value} r {1000 * m.radius:.1f} mm, {m.length:.2f} m, arc {np.degrees(m.visible_arc):.0f} deg, "
            f"inliers {100 * m.inlier_ratio:.0f}%"
        )  # fmt: skip
        verdict = self.why or f"score {self.score:.0f}"
        return f"#{self.label} ({self.points} pts{', ' + geo if geo else ''}): {verdict}"


def fit_config(cfg: PerceptionConfig) -> PlannerConfig:
    """The planner's fit, sized for judging clusters: a smaller pool, radii the prior allows (widened)."""
    r0, r1 = cfg.prior.radius
    tol = cfg.shape.radius_tolerance
    n = cfg.shape.score_points
    return PlannerConfig(
        min_points=30,
        seed=cfg.seed,
        pool_size=n,
        sample_size=min(400, n),
        ransac_points=min(400, n),
        ransac_hypotheses=128,
        normal_neighbours=12,
        ransac_score_points=min(200, n),
        refine_points=n,
        refine_iterations=6,
        min_radius=r0 * (1 - tol) * 0.9,
        max_radius=r1 * (1 + tol) * 1.1,
        min_inlier_ratio=cfg.shape.min_inlier_ratio,
        silhouette_tolerance=None,
        expect_radius=cfg.prior.radius,
        expect_length=cfg.prior.length,
        radius_tolerance=tol,
        outline_when_flattened=False,
    )


def judge(
    label: int, xyz: np.ndarray, origins: np.ndarray | None, colour_share: float | None, cfg: PerceptionConfig,
    pcfg: PlannerConfig, rng: np.random.Generator, stereo: tuple[np.ndarray, float] | None = None,
) -> ClusterVerdict:  # fmt: skip
    """The verdict on one cluster of (K, 3) points (ray origins (K, 3) or None; colour share or None; ``stereo``:
    the stereo baselines (K,) and how many pixels apart the points' rays lie, or None).

    A refused cluster wider than the object may hold it together with what it touches (a pipe lying on its
    bar, ropes): its dominant straight line (RANSAC) is judged again on its own. Not when the cluster is one
    object too wide for the prior, its depth fit and its outline agreeing on that radius (a thick post): a
    stretch cut out of it along a line is narrower than the object only by the cut."""
    r0 = cfg.prior.radius[0]
    spread = shape_stats(xyz).extents if xyz.shape[0] >= 3 else np.zeros(3)
    if spread[1] < 0.8 * r0 or spread[0] < r0:  # a rope, a speck: no fit needed to refuse it
        return ClusterVerdict(label, xyz.shape[0], None, 0.0, (
            f"{spread[0]:.2f} x {1000 * spread[1]:.0f} mm across: thinner than the smallest expected radius "
            f"{1000 * r0:.0f} mm"
        ))  # fmt: skip
    first = _judge(label, xyz, origins, colour_share, cfg, pcfg, rng, stereo)
    if not first.why or first.one_object or xyz.shape[0] < 60:
        return first
    if spread[1] <= 4.0 * cfg.prior.radius[1]:
        return first
    line = dominant_line(xyz, 1.5 * cfg.prior.radius[1], cfg.cluster.tolerance, rng)
    if line.size < 60:
        return first
    second = _judge(
        label, xyz[line], None if origins is None else origins[line], colour_share, cfg, pcfg, rng,
        None if stereo is None else (stereo[0][line], stereo[1]),
    )  # fmt: skip
    return second if not second.why else first


def _judge(
    label: int, xyz: np.ndarray, origins: np.ndarray | None, colour_share: float | None, cfg: PerceptionConfig,
    pcfg: PlannerConfig, rng: np.random.Generator, stereo: tuple[np.ndarray, float] | None = None,
) -> ClusterVerdict:  # fmt: skip
    k = xyz.shape[0]
    baselines, step = (None, 1.0) if stereo is None else stereo
    pick = rng.choice(k, size=cfg.shape.score_points, replace=False) if k > cfg.shape.score_points else slice(None)
    model = fit_pipe(
        xyz[pick], pcfg, origins=None if origins is None else origins[pick],
        baselines=None if baselines is None or origins is None else baselines[pick],
        ray_step=subset_ray_step(step, k, min(k, cfg.shape.score_points)),
    )  # fmt: skip
    sc, pr = cfg.shape, cfg.prior
    r0, r1 = pr.radius
    tol = sc.radius_tolerance
    fails = []
    one_object = False
    if model.shape != ShapeKind.CYLINDER:
        fails.append(f"{model.shape.value}: {model.note}")
    else:
        sil, outline = None, ""
        if origins is not None:
            c, d = model.axis_point.to_numpy(), model.axis_direction.to_numpy()
            # of the points near its surface, as the planner measures it: a stereo matcher's fattened edges, and
            # what the cluster holds beside the object (the bar it lies on), are no part of its outline
            near = np.abs(Cylinder(c, d, model.radius).residuals(xyz)) < 2.0 * max(model.inlier_band, _NEAR_FLOOR)
            if near.sum() >= 30:
                sil = silhouette(c, d, model.radius, xyz[near], origins[near])
                b_near = None if baselines is None else baselines[near]
                outline = outline_first(xyz[near], origins[near], b_near, pcfg)
        radius, which = model.radius, "radius"
        one_object = (
            sil is not None and sil.whole and sil.agrees(model.radius, tol)
            and model.inlier_ratio >= sc.min_inlier_ratio and min(model.radius, sil.radius) > r1 * (1 + tol)
        )  # fmt: skip
        if outline and sil is not None and sil.whole:
            # a stereo matcher's depth relief says less about the radius than its outline (as in the planner)
            radius, which = sil.radius, f"silhouette radius ({outline})"
        if not r0 * (1 - tol) <= radius <= r1 * (1 + tol):
            fails.append(f"{which} {1000 * radius:.1f} mm outside the prior {1000 * r0:.0f}-{1000 * r1:.0f} mm")
        elif sil is not None and sil.radius > r1 * (1 + tol):
            # depth noise can bring a thicker post's fit into the prior; its outline cannot (narrower can be a
            # partly hidden pipe: only wider)
            fails.append(
                f"its silhouette shows a radius of {1000 * sil.radius:.1f} mm (the depth fit "
                f"{1000 * model.radius:.1f} mm), wider than the prior's {1000 * r1:.0f} mm"
            )
        if one_object:
            fails.append("one object: its outline agrees with its depth fit, so no stretch of it is judged alone")
        arc = float(np.degrees(model.visible_arc))
        most = _most_visible_arc(model, origins)
        few, all_round = arc < sc.min_arc_deg, arc > most and model.inlier_band < model.radius  # (above the noise)
        # a stereo matcher's depth that cannot show the relief of a cylinder this wide shows no arc either
        # (measured only when an arc would refuse the cluster)
        if (few or all_round) and origins is not None:
            per_metre = disparity_per_metre(xyz, origins, baselines, step)
            if relief_hidden(per_metre, min(model.radius, r1), pcfg):
                few = all_round = False
        if few:
            fails.append(f"arc {arc:.0f} deg < {sc.min_arc_deg:.0f} deg")
        if all_round:
            hidden = hidden_share(model, xyz, origins)
            if hidden > sc.max_hidden_share:
                fails.append(
                    f"points all round ({arc:.0f} deg of arc) where its camera(s) can see at most {most:.0f} deg, "
                    f"{100 * hidden:.0f}% of them beyond what its noise turns round the silhouettes "
                    f"(> {100 * sc.max_hidden_share:.0f}%): noise, not a surface"
                )
        if model.inlier_ratio < sc.min_inlier_ratio:
            fails.append(f"inliers {100 * model.inlier_ratio:.0f}% < {100 * sc.min_inlier_ratio:.0f}%")
        if model.length > 1.2 * pr.length[1]:
            fails.append(f"length {model.length:.2f} m > the prior's {pr.length[1]:.2f} m")
    if fails:
        return ClusterVerdict(label, k, model, 0.0, "; ".join(fails), one_object)
    score = model.inlier_ratio * k * min(1.0, model.length / pr.length[0]) * score_factor(colour_share, cfg)
    return ClusterVerdict(label, k, model, float(score), "")


_NEAR_FLOOR = 0.002  # [m] the least half-width of the band whose points measure a cluster's silhouette


def score_factor(colour_share: float | None, cfg: PerceptionConfig) -> float:
    """What multiplies a cluster's point count at most in its score: its colour factor (1 without colours)."""
    return 1.0 if colour_share is None else colour_factor(colour_share, cfg.prior.colour_weight)


def _most_visible_arc(model: PipeModel, origins: np.ndarray | None, slack_deg: float = 40.0) -> float:
    """The most of a cylinder's circumference [deg] that its cameras can see: about 180 deg from each
    position outside it (plus ``slack_deg`` for noise at the silhouettes), all of it from inside (a bore);
    360 when the positions are unknown."""
    if origins is None or origins.shape[0] == 0:
        return 360.0
    c, d = model.axis_point.to_numpy(), model.axis_direction.to_numpy()
    views, _ = camera_views(origins, decimals=1)  # camera positions, to 0.1 m
    w = views - c
    radial = np.linalg.norm(w - np.outer(w @ d, d), axis=1)
    if (radial < model.radius).any():
        return 360.0
    return float(min(360.0, views.shape[0] * 180.0 + slack_deg))


def hidden_share(model: PipeModel, xyz: np.ndarray, origins: np.ndarray | None) -> float:
    """Share of the (K, 3) points inside the model's inlier band that no camera (ray origins (K, 3)) can have
    seen there: beyond every camera's silhouette by more than the angle its noise turns a point round it.

    A camera at distance D from the axis sees the arc within arccos(r / D) of its line of sight; at the
    silhouette its rays graze the surface, so an error of e along such a ray moves the point round the axis by
    atan(e / r) and off the surface by only sqrt(r^2 + e^2) - r, well inside the band. A stereo matcher's
    ranges at the limb err by about the band, so the points it puts past the silhouette lie within atan(band / r)
    of it (in the campaign's stereo missions up to 9 % of a pipe's points beyond the silhouette, under 5 % beyond
    that angle, which its 10 deg bins count as up to 320 deg of arc); a cloud of noise fills the circle (15-54 %
    beyond it). 0 without origins or from inside the cylinder (a bore)."""
    if origins is None or origins.shape[0] == 0 or model.radius <= 0:
        return 0.0
    c, d, r = model.axis_point.to_numpy(), model.axis_direction.to_numpy(), model.radius
    w = xyz - c
    along = w @ d
    radial = w - np.outer(along, d)
    on = np.abs(np.linalg.norm(radial, axis=1) - r) < model.inlier_band
    if not on.any():
        return 0.0
    e1, e2 = basis_perpendicular(d)
    phi = np.arctan2(radial[on] @ e2, radial[on] @ e1)
    views, which = camera_views(origins, decimals=1)  # as _most_visible_arc counts them
    hidden = np.ones(int(on.sum()), dtype=bool)
    for k, view in enumerate(views):
        wv = view - c
        wv = wv - (wv @ d) * d
        dist = float(np.linalg.norm(wv))
        if dist <= r:
            return 0.0
        mine = which == k
        ranges = np.linalg.norm(xyz[mine] - origins[mine], axis=1)
        band = float(np.median(band_at(model, ranges, 0.0)))
        limit = np.arccos(r / dist) + np.arctan(band / r)
        off = np.abs((phi - np.arctan2(wv @ e2, wv @ e1) + np.pi) % (2 * np.pi) - np.pi)
        hidden &= off > limit
    return float(hidden.mean())


def colour_factor(share: float, weight: float) -> float:
    """Score factor of a cluster with ``share`` of its points in the colour window: 1 - w below 20 %, 1 + w
    above 80 %, linear between. A small matching part (a yellow cap on a blue bottle, a label) moves nothing."""
    evidence = float(np.clip((share - 0.2) / 0.6, 0.0, 1.0))
    return 1.0 + weight * (2.0 * evidence - 1.0)


def band_at(model: PipeModel, ranges: np.ndarray, floor: float) -> np.ndarray:
    """(N,) inlier band [m] of points at (N,) ranges from their sensor: the model's band, grown with range
    squared from its noise range (constant without one), never below ``floor``."""
    if model.noise_range > 0:
        return np.maximum(model.inlier_band * (ranges / model.noise_range) ** 2, floor)
    return np.full(ranges.shape[0], max(model.inlier_band, floor))


def axial_span(model: PipeModel, xyz: np.ndarray) -> tuple[float, float]:
    """Robust (1st, 99th percentile) axial coordinates of (N, 3) points along the model's axis [m]."""
    t = (xyz - model.axis_point.to_numpy()) @ model.axis_direction.to_numpy()
    lo, hi = np.percentile(t, [1, 99]) if t.size else (0.0, 0.0)
    return float(lo), float(hi)
