"""Grasp candidates on a fitted pipe: stations along the axis, approach directions around it, scores.

Grasp frame (``schemas.candidates``): origin at the tool point, x along the axis, z the approach (towards the
axis), y = z x x the jaw's closing direction. The tool point lies on the axis, or short of it along the
approach on a pipe so wide that the jaw's palm would come near it (:func:`grasp_depth`). Angles about the axis
are measured from ``e_ref``, the part of the configured ``up`` perpendicular to the axis (any perpendicular
when the axis is vertical): at angle theta the gripper sits on the side u = cos(theta) e_ref + sin(theta) (d x
e_ref) and approaches along -u. Stations lie on a lattice along the axis, ``axial_spacing`` apart and anchored
at the foot of the frame's origin on the axis (station k sits at axial coordinate ``k * axial_spacing``, the
coordinate of a point x being ``x . d``), at least ``end_margin`` from either end of the visible extent; ids
are ``(k + 1_000_000) * bins + j`` for angle bin j. Where the lattice stops more than a millimetre short of
``end_margin`` from an end, one more station sits there, on a millimetre lattice with ids of its own
(``END_OFFSET``), so that the whole extent is used. So a station and its id stay put from one fit to the next
while the axis does: they do not follow the ends, which move with what each frame happens to see (in the clean
tank the ends move ~0.8 mm a frame, the axis ~0.3 mm), and a pipe seen longer or shorter keeps them.

Reachable side: a gripper direction u is kept when it lies within ``reach_window_deg / 2`` of the reference
side: the direction from the axis towards the viewpoint (the camera; an arm mounted under its vehicle comes
from the camera's side), or ``e_ref`` (from above) when no viewpoint is given. The default window of 180 deg
is the half-space facing that side.

Scores, each in [0, 1]: ``support`` is the share of footprint cells (1 cm x 7.5 deg over the patch facing the
jaw: ``finger_width`` along the axis, +-``footprint_half_angle_deg`` around the approach) holding an inlier;
``fit`` is 1 - RMS residual of the 30 nearest neighbours of the surface point under the jaw (the thesis'
projection, section 3.5) / ``fit_tolerance``; ``com`` is 1 - |axial distance to the centre of mass| / half
length; ``normal`` is |n . approach| for n the PCA normal of those neighbours (the surface patch under the
jaw), so a grasp at the edge of the seen side, where the patch is one-sided and tilted, scores lower.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from schemas.candidates import MAX_ID, CandidateArrays
from schemas.geometry import matrix_to_xyzw
from schemas.messages import PipeModel, ShapeKind
from services.planner.config import PlannerConfig
from services.planner.cylinder import basis_perpendicular, knn_query, smallest_eigenvectors
from services.planner.errors import PlannerError
from services.planner.fit import FitDetail, clean_points, draw_pool

ID_OFFSET = 1_000_000  # added to the signed lattice index so that ids are >= 0 (50 km either side at 5 cm)
_END_STEP = 0.001  # [m] the lattice of the end stations
END_OFFSET = 2 * ID_OFFSET + 1 + 50_000_000  # slots of the end stations: this + their millimetre (50 km either side)
_AXIAL_CELL = 0.01  # [m] footprint cell along the axis
_ANGLE_CELL = np.radians(7.5)  # [rad] footprint cell around the axis


def reference_frame(pipe: PipeModel, config: PlannerConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d, e_ref, e2) of the angle convention: unit axis, reference side (from ``up``), d x e_ref."""
    d = pipe.axis_direction.to_numpy()
    up = np.asarray(config.up, dtype=float)
    e_ref = up - (up @ d) * d
    n = np.linalg.norm(e_ref)
    e_ref = e_ref / n if n > 1e-6 else basis_perpendicular(d)[0]
    return d, e_ref, np.cross(d, e_ref)


def _needed_width(pipe: PipeModel, config: PlannerConfig) -> float:
    """Opening the pipe needs as measured: its diameter plus the clearance [m]."""
    return 2.0 * pipe.radius + config.jaw_clearance


def jaw_width(pipe: PipeModel, config: PlannerConfig) -> float:
    """Opening needed on this pipe: its diameter plus the clearance [m], at most the jaw's widest."""
    return min(_needed_width(pipe, config), config.jaw_max_opening)


def grasp_depth(pipe: PipeModel, config: PlannerConfig) -> float:
    """How far short of the axis, along the approach, the tool point is placed [m]: the axis may sit from
    ``palm_distance - radius`` behind the tool point (the pipe touches the palm) to ``finger_reach`` ahead of it
    (the fingers' tips); the middle of that span when it lies ahead of the tool point, else 0 (on the axis)."""
    return max(0.0, 0.5 * (config.finger_reach - (config.palm_distance - pipe.radius)))


def narrowest_width(pipe: PipeModel, config: PlannerConfig) -> float:
    """Opening the pipe needs if it is as narrow as its fit allows: the diameter less twice its radius doubt,
    plus the clearance [m]. A pipe measured no wider than the open jaw is refused only when even this exceeds
    the jaw's widest opening: a fit's radius is only known to its doubt, and refusing every pipe measured a
    little wide would refuse pipes that fit (the jaw, opened fully and closing, is the final judge). A pipe
    measured wider than the open jaw is refused whatever its doubt (a fit that unsure is no plan)."""
    return 2.0 * max(pipe.radius - pipe.radius_doubt, 0.0) + config.jaw_clearance


def width_warning(pipe: PipeModel, config: PlannerConfig) -> str:
    """A note for a pipe planned on although its measured diameter needs more than the jaw opens ('' else)."""
    need = _needed_width(pipe, config)
    if need <= config.jaw_max_opening:
        return ""
    return (
        f"the jaw may not take this pipe: diameter {2000 * pipe.radius:.1f} mm + clearance "
        f"{1000 * config.jaw_clearance:.1f} mm = {1000 * need:.1f} mm is over its {1000 * config.jaw_max_opening:.1f}"
        f" mm, within the fit's radius doubt ({1000 * pipe.radius_doubt:.1f} mm)"
    )


def _quat_mul(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product of xyzw quaternions, (4,) x (M, 4) -> (M, 4)."""
    x1, y1, z1, w1 = q
    x2, y2, z2, w2 = r.T
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=1,
    )


def _footprint_support(t: np.ndarray, phi: np.ndarray, s: np.ndarray, theta: np.ndarray, config: PlannerConfig):
    """(M,) share of occupied footprint cells at stations s (M,), angles theta (M,); inliers at (t, phi)."""
    n_ang = round(2 * np.pi / _ANGLE_CELL)
    length = max(float(t.max()), float(s.max())) + config.finger_width
    n_ax = int(length / _AXIAL_CELL) + 2
    ia = np.clip((t / _AXIAL_CELL).astype(np.int64), 0, n_ax - 1)
    ip = ((phi % (2 * np.pi)) / _ANGLE_CELL).astype(np.int64) % n_ang
    occ = np.zeros(n_ax * n_ang, bool)
    occ[ia * n_ang + ip] = True
    occ = occ.reshape(n_ax, n_ang)
    half_ax = max(1, round(config.finger_width / 2 / _AXIAL_CELL))
    half_ang = max(1, round(np.radians(config.footprint_half_angle_deg) / _ANGLE_CELL))
    # Summed-area table over the grid padded by half_ax empty rows each side and wrapped 2 half_ang columns.
    padded = np.zeros((n_ax + 2 * half_ax, n_ang + 2 * half_ang), np.int32)
    padded[half_ax : half_ax + n_ax, :n_ang] = occ
    padded[half_ax : half_ax + n_ax, n_ang:] = occ[:, : 2 * half_ang]
    table = np.zeros((padded.shape[0] + 1, padded.shape[1] + 1), np.int32)
    table[1:, 1:] = padded.cumsum(axis=0).cumsum(axis=1)
    r0 = np.clip(np.floor(s / _AXIAL_CELL).astype(np.int64), 0, n_ax - 1)  # rows r0 - half_ax .. + half_ax
    c0 = (np.round((theta % (2 * np.pi)) / _ANGLE_CELL).astype(np.int64) - half_ang) % n_ang
    r1, c1 = r0 + 2 * half_ax, c0 + 2 * half_ang
    hits = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
    return hits / (4 * half_ax * half_ang)


def surface_projection(
    tree: cKDTree,
    pool: np.ndarray,
    pipe: PipeModel,
    axis_points: np.ndarray,
    outward: np.ndarray,
    k: int,
    threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The thesis' surface projection (section 3.5) at (M, 3) ``axis_points``, gripper on ``outward``.

    The k nearest pool points to the nominal surface point under the jaw (axis point + radius * outward)
    are found; those within max(8 cm, 2 radii) count ("near"). The projected surface point is the axis point
    pushed out along ``outward`` to the mean radial distance of the near inliers (|residual| < threshold).
    Returns projected points (M, 3), the neighbours (M, k, 3), near mask (M, k), radial residuals (M, k).
    """
    k = min(k, pool.shape[0])
    dist, idx = knn_query(tree, axis_points + pipe.radius * outward, k)
    dist, idx = dist.reshape(-1, k), idx.reshape(-1, k)
    d = pipe.axis_direction.to_numpy()
    nb = pool[idx]  # (M, k, 3)
    w = nb - axis_points[:, None, :]
    along = w @ d
    rho = np.sqrt(np.maximum(np.einsum("mki,mki->mk", w, w) - along * along, 0.0))
    res = rho - pipe.radius
    near = dist < max(0.08, 2 * pipe.radius)
    use = near & (np.abs(res) < threshold)
    n_use = use.sum(axis=1)
    mean_rho = np.where(n_use > 0, (rho * use).sum(axis=1) / np.maximum(n_use, 1), pipe.radius)
    return axis_points + outward * mean_rho[:, None], nb, near, res


def patch_normals(nb: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(M, 3) unit normals (unoriented) of M patches of (M, k, 3) points, PCA over the ``use`` (M, k) ones."""
    wgt = use.astype(float)
    n = np.maximum(wgt.sum(axis=1), 1.0)
    mean = (nb * wgt[:, :, None]).sum(axis=1) / n[:, None]
    x = (nb - mean[:, None, :]) * np.sqrt(wgt)[:, :, None]
    return smallest_eigenvectors(x.transpose(0, 2, 1) @ x)


def _orientations(d: np.ndarray, e_ref: np.ndarray, e2: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(B, 4) xyzw grasp orientations at angles theta: R(theta) = [d, e2, -e_ref] . Rx(theta)."""
    q0 = matrix_to_xyzw(np.column_stack([d, e2, -e_ref]))
    half = theta / 2
    zero = np.zeros_like(half)
    return _quat_mul(q0, np.column_stack([np.sin(half), zero, zero, np.cos(half)]))


def _why_none(pipe: PipeModel, config: PlannerConfig) -> str:
    """Why no candidate can exist on this pipe at all, or ''."""
    if pipe.shape != ShapeKind.CYLINDER:
        return f"no candidates: the points are not a cylinder (shape {pipe.shape.value})"
    if 2.0 * pipe.radius > config.jaw_max_opening:  # wider than the open jaw as measured: no doubt helps
        return (
            f"no candidates: pipe diameter {2000 * pipe.radius:.1f} mm exceeds the jaw's maximum opening "
            f"{1000 * config.jaw_max_opening:.1f} mm"
        )
    least = narrowest_width(pipe, config)
    if least > config.jaw_max_opening:
        doubt = f" (radius doubt {1000 * pipe.radius_doubt:.1f} mm taken off)" if pipe.radius_doubt > 0 else ""
        return (
            f"no candidates: pipe diameter {2000 * pipe.radius:.1f} mm{doubt} + clearance "
            f"{1000 * config.jaw_clearance:.1f} mm = {1000 * least:.1f} mm exceeds the jaw's maximum opening "
            f"{1000 * config.jaw_max_opening:.1f} mm"
        )
    if pipe.length / 2 - config.end_margin < 0:
        return (
            f"no candidates: visible length {1000 * pipe.length:.0f} mm is shorter than twice the end margin"
            f" {1000 * config.end_margin:.0f} mm"
        )
    return ""


def _detail(points: np.ndarray, pipe: PipeModel, config: PlannerConfig) -> FitDetail:
    """What the scoring needs when no fit detail is at hand: clean points, residuals, the pool and its tree."""
    p, _ = clean_points(points)
    pool = draw_pool(p, config, np.random.default_rng(config.seed))
    c, d = pipe.axis_point.to_numpy(), pipe.axis_direction.to_numpy()
    w = p - c
    e = np.linalg.norm(w - (w @ d)[:, None] * d, axis=1) - pipe.radius
    band = pipe.inlier_band or config.inlier_threshold or min(config.max_inlier_threshold, 3.0 * pipe.residual)
    return FitDetail(p, e, pool, cKDTree(pool), max(band, config.noise_floor))


def candidate_set(
    points: np.ndarray,
    pipe: PipeModel,
    config: PlannerConfig,
    viewpoint: np.ndarray | None = None,
    detail: FitDetail | None = None,
) -> tuple[CandidateArrays, str]:
    """Candidates and, when there are none, why (with some, what to watch on them, or ''); ``detail`` (from
    :func:`fit_detailed`) saves recomputing."""
    why = _why_none(pipe, config)
    if why:
        return CandidateArrays.empty(), why
    det = detail if detail is not None else _detail(points, pipe, config)
    if det.points.shape[0] == 0:
        return CandidateArrays.empty(), "no candidates: no points to score the grasps on"
    d, e_ref, e2 = reference_frame(pipe, config)
    end0 = pipe.ends[0].to_numpy()
    # Angle bins on the full circle, kept where the gripper side lies in the reachable window.
    n_bins = max(1, round(360.0 / config.angle_step_deg))
    theta_b = np.arange(n_bins) * (2 * np.pi / n_bins)
    u_b = np.outer(np.cos(theta_b), e_ref) + np.outer(np.sin(theta_b), e2)  # (B, 3) gripper sides
    side = e_ref
    if viewpoint is not None:
        v = np.asarray(viewpoint, dtype=float).reshape(3) - pipe.axis_point.to_numpy()
        v = v - (v @ d) * d
        if np.linalg.norm(v) > 1e-9:
            side = v / np.linalg.norm(v)
    bins = np.flatnonzero(u_b @ side >= np.cos(np.radians(config.reach_window_deg / 2)) - 1e-9)
    # Stations on the lattice k * spacing of axial coordinates x . d, within the margins of the extent.
    a0 = float(end0 @ d)
    k_lo = int(np.ceil((a0 + config.end_margin) / config.axial_spacing - 1e-9))
    k_hi = int(np.floor((a0 + pipe.length - config.end_margin) / config.axial_spacing + 1e-9))
    if k_hi < k_lo:
        return CandidateArrays.empty(), (
            f"no candidates: no station {config.end_margin:.2f} m clear of both ends "
            f"(extent {pipe.length:.3f} m, stations every {config.axial_spacing:.3f} m)"
        )
    if k_lo + ID_OFFSET < 0 or k_hi > ID_OFFSET:
        raise PlannerError(
            f"the pipe is {abs(a0):.0f} m along its axis from the frame origin: too far for candidate ids"
        )
    slots, at = _stations(a0, pipe.length, k_lo, k_hi, config)
    if (int(slots.max()) + 1) * n_bins > MAX_ID:
        raise PlannerError(
            f"candidate ids of {n_bins} angle bins at the pipe's stations exceed {MAX_ID} (uint32): the pipe is "
            f"{abs(a0):.0f} m along its axis from the frame origin, or angle_step_deg {config.angle_step_deg} is "
            "too fine"
        )
    K2, J2 = np.meshgrid(np.arange(slots.size), bins, indexing="ij")
    K, J = slots[K2.ravel()], J2.ravel()
    S = at[K2.ravel()] - a0  # (M,) axial position from ends[0]
    centres = end0 + np.outer(S, d)  # (M, 3) grasp origins on the axis
    u = u_b[J]
    # Scores.
    thr = det.threshold
    inl = np.abs(det.residuals) < thr
    w = det.points[inl] - end0
    phi = np.arctan2(w @ e2, w @ e_ref)
    support = _footprint_support(w @ d, phi, S, theta_b[J], config) if w.size else np.zeros(S.size)
    _, nb, near, res = surface_projection(
        det.tree, det.pool, pipe, centres, u, config.surface_neighbours, thr
    )
    n_near = np.maximum(near.sum(axis=1), 1)
    clipped = np.minimum(res * res, thr**2)
    rms = np.sqrt((clipped * near).sum(axis=1) / n_near)
    fit = np.where(near.any(axis=1), np.clip(1 - rms / config.fit_tolerance, 0, 1), 0.0)
    use = near & (np.abs(res) < thr)
    enough = use.sum(axis=1) >= 3
    normal = np.where(enough, np.abs(np.einsum("mi,mi->m", patch_normals(nb, use), u)), 0.0)
    s_com = float((pipe.center_of_mass.to_numpy() - end0) @ d)
    com = np.clip(1 - np.abs(S - s_com) / max(pipe.length / 2, 1e-9), 0, 1)
    weights = np.array([config.weight_support, config.weight_fit, config.weight_com, config.weight_normal])
    scores = np.clip(np.column_stack([support, fit, com, normal]), 0, 1)
    total = np.clip(scores @ weights / max(weights.sum(), 1e-12), 0, 1)
    keep = np.flatnonzero(support >= config.min_support)
    if keep.size == 0:
        return CandidateArrays.empty(), (
            f"no candidates: none of {S.size} grasps ({k_hi - k_lo + 1} stations x {bins.size} angles) has "
            f"support >= {config.min_support:.2f} (best {support.max(initial=0.0):.2f})"
        )
    return _build(pipe, config, d, e_ref, e2, theta_b, u_b, n_bins, K[keep], J[keep], S[keep],
                  centres[keep], np.column_stack([scores[keep], total[keep]])), \
        width_warning(pipe, config)  # fmt: skip


def _stations(a0: float, length: float, k_lo: int, k_hi: int, config: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(id slots, axial coordinates x . d [m]) of the stations: the lattice k_lo..k_hi (slot k + ID_OFFSET) and,
    where the lattice stops short of ``end_margin`` from an end by more than a millimetre, one more station there,
    on a millimetre lattice with slots of their own (from END_OFFSET): without them up to two lattice spacings of
    the pipe would go unused, and on a pipe little longer than two grasps' separation that decides whether a pair
    fits. An end station's slot names its position to the millimetre, so a slot means one pose from a fit to the
    next, as a lattice station's does."""
    k = np.arange(k_lo, k_hi + 1)
    slots: list[int] = [int(x) for x in k + ID_OFFSET]
    at: list[float] = [float(x) for x in k * config.axial_spacing]
    lo_mm = int(np.ceil((a0 + config.end_margin) / _END_STEP - 1e-9))
    hi_mm = int(np.floor((a0 + length - config.end_margin) / _END_STEP + 1e-9))
    if lo_mm * _END_STEP < k_lo * config.axial_spacing - _END_STEP:
        slots.insert(0, END_OFFSET + lo_mm)
        at.insert(0, lo_mm * _END_STEP)
    if hi_mm * _END_STEP > k_hi * config.axial_spacing + _END_STEP:
        slots.append(END_OFFSET + hi_mm)
        at.append(hi_mm * _END_STEP)
    return np.asarray(slots, dtype=np.int64), np.asarray(at)


def _build(
    pipe: PipeModel, config: PlannerConfig, d: np.ndarray, e_ref: np.ndarray, e2: np.ndarray,
    theta_b: np.ndarray, u_b: np.ndarray, n_bins: int, K: np.ndarray, J: np.ndarray, S: np.ndarray,
    centres: np.ndarray, scores: np.ndarray,
) -> CandidateArrays:  # fmt: skip
    """The candidate columns: orientations depend only on the angle bin, the tool point :func:`grasp_depth` short
    of the axis, pre-grasps back off from it along -approach."""
    q = _orientations(d, e_ref, e2, theta_b)[J]
    tool = centres + grasp_depth(pipe, config) * u_b[J]
    return CandidateArrays.of(
        ids=K * n_bins + J,
        grasp_xyz=tool,
        grasp_q_xyzw=q,
        pregrasp_xyz=tool + config.standoff * u_b[J],
        pregrasp_q_xyzw=q,
        axial=S,
        angle=theta_b[J],
        width=np.full(S.shape, jaw_width(pipe, config)),
        support=scores[:, 0],
        fit=scores[:, 1],
        com=scores[:, 2],
        normal=scores[:, 3],
        total=scores[:, 4],
    )


def generate_candidates(
    points: np.ndarray, pipe: PipeModel, config: PlannerConfig, viewpoint: np.ndarray | None = None
) -> CandidateArrays:
    """6-DoF grasp candidates on ``pipe`` scored against (N, 3) ``points`` (same frame); none when none apply.

    ``viewpoint`` (3,), the camera position in the same frame, centres the reachable window; without it the
    window faces ``config.up``. :func:`candidate_set` also says why there are none.
    """
    return candidate_set(points, pipe, config, viewpoint)[0]


def contact_points(candidates: CandidateArrays, radius: float, depth: float = 0.0) -> np.ndarray:
    """(M, 3, 3) surface points of each grasp on a pipe of ``radius`` whose tool points lie ``depth`` short of
    the axis (:func:`grasp_depth`): [palm, finger +y, finger -y].

    The axis point is origin + depth * z; the palm point is where the approach meets the surface (axis point -
    radius * z); the fingers close along +-y and touch at axis point +- radius * y.
    """
    T = candidates.matrices("grasp")
    o, y, z = T[:, :3, 3], T[:, :3, 1], T[:, :3, 2]
    a = o + depth * z
    return np.stack([a - radius * z, a + radius * y, a - radius * y], axis=1)
