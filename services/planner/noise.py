"""The data's own noise scale, and a cylinder fit that respects where the noise is (along the camera rays).

A depth camera measures the direction of each pixel's ray exactly and its range with an error that grows
with the range (stereo: sigma ~ z**2 / (focal * baseline); time of flight and structured light grow too). A
geometric least-squares cylinder fit treats that error as isotropic; on a pipe seen from one side the error
along the rays pulls the surface towards the camera and the radius comes out short (3-8 mm on the simulated
tank's 37.5 mm pipe at 2.2 m). :func:`refine_along_rays` fits instead the range at which each pixel's ray
meets the cylinder, each residual weighted by its own sigma.

:class:`NoiseModel` is ``sigma(r) = sigma_ref * (r / r_ref) ** 2`` when the rays' origins are known (range
dependent), a constant otherwise. It is estimated from the points themselves: the spread of each point's
neighbourhood about its local plane (kNN PCA), then, after a ray fit, from the ray residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.planner.cylinder import Cylinder, basis_perpendicular

_MAD = 1.4826  # MAD to sigma for a normal distribution


@dataclass(frozen=True)
class NoiseModel:
    """Per-point noise sigma [m]: ``sigma_ref * (r / r_ref) ** 2`` with ranges, else ``sigma_ref``."""

    sigma_ref: float  # [m] at r_ref
    r_ref: float  # [m]; 0 when the noise is taken as isotropic (no ray origins)
    source: str  # how it was estimated, for notes

    def sigma(self, ranges: np.ndarray | None, n: int) -> np.ndarray:
        """(N,) sigma of points at ``ranges`` (N,) from their ray origins (None: constant)."""
        if ranges is None or self.r_ref <= 0:
            return np.full(n, self.sigma_ref)
        return self.sigma_ref * (ranges / self.r_ref) ** 2

    def describe(self) -> str:
        at = f" at {self.r_ref:.2f} m range, growing with range squared" if self.r_ref > 0 else ""
        return f"noise sigma {1000 * self.sigma_ref:.1f} mm{at} ({self.source})"


def noise_from_spread(s: np.ndarray, ranges: np.ndarray | None, floor: float) -> NoiseModel:
    """The noise model of sample points from their local plane spreads ``s`` (M,) [m] (see
    :func:`services.planner.cylinder.knn_pca`); ``ranges`` (M,) from the ray origins make it range dependent.
    Never below ``floor`` [m] (quantisation of float32 clouds, say)."""
    if ranges is None:
        return NoiseModel(max(float(np.median(s)), floor), 0.0, "local plane spread")
    r_ref = float(np.median(ranges))
    ratio = s / np.maximum((ranges / r_ref) ** 2, 1e-12)
    return NoiseModel(max(float(np.median(ratio)), floor), r_ref, "local plane spread")


def _frame(cyl_c: np.ndarray, d: np.ndarray, o: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins relative to c and ray directions, each (N, 3), in the cylinder's frame (e1, e2, d): two
    (N, 3) x (3, 3) products, after which every quantity is a column (numpy's row-of-three loops are slow)."""
    e1, e2 = basis_perpendicular(d)
    B = np.column_stack([e1, e2, d])
    return o @ B - cyl_c @ B, u @ B


def _ranges_in_frame(W: np.ndarray, U: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ray_ranges` with origins W and directions U already in the cylinder's frame."""
    w1, w2, u1, u2 = W[:, 0], W[:, 1], U[:, 0], U[:, 1]
    a = np.maximum(u1 * u1 + u2 * u2, 1e-12)
    b = w1 * u1 + w2 * u2
    cc = w1 * w1 + w2 * w2 - r * r
    disc = b * b - a * cc
    hit = disc >= 0
    root = np.sqrt(np.maximum(disc, 0.0))
    t = np.where(cc < 0, (-b + root) / a, (-b - root) / a)
    return np.where(hit, t, -b / a), hit


def ray_ranges(c: np.ndarray, d: np.ndarray, r: float, o: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where rays o + t u (each (N, 3), u unit) meet the cylinder (c, d, r): (t (N,), hit (N,) bool).

    Rays from outside take the near intersection, rays from inside (a camera in a bore) the far one. A ray
    that misses gets the range of its closest approach to the axis and ``hit`` False."""
    W, U = _frame(c, d, o, u)
    return _ranges_in_frame(W, U, r)


def ray_residuals(cyl: Cylinder, o: np.ndarray, u: np.ndarray, t_meas: np.ndarray) -> np.ndarray:
    """(N,) measured range minus the range where each ray meets ``cyl`` [m]; rays that miss it get the
    geometric distance of their point to the surface, tripled (they pull the surface out to meet them)."""
    W, U = _frame(cyl.c, cyl.d, o, u)
    t, hit = _ranges_in_frame(W, U, cyl.r)
    if hit.all():
        return t_meas - t
    geo = np.hypot(W[:, 0] + U[:, 0] * t_meas, W[:, 1] + U[:, 1] * t_meas) - cyl.r
    return np.where(hit, t_meas - t, 3.0 * geo)


def ray_jacobian(cyl: Cylinder, o: np.ndarray, u: np.ndarray, t_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) range residuals (as :func:`ray_residuals`) and their (N, 5) Jacobian with respect to the axis
    tilt (a, b) along (e1, e2) about ``cyl.c``, the axis shift (s1, s2) along (e1, e2) and the radius.

    The ray range t solves F(t) = |q|^2 - r^2 = 0 with q the hit point's radial vector; by the implicit
    function theorem dt/dx = -(dF/dx) / (dF/dt), dF/dt = 2 q.u: tilt (q.e)(d.x) / (q.u), shift (q.e) / (q.u),
    radius r / (q.u), with x the hit point from c. The residual is t_meas - t, so J = -dt/dx. Rays that miss
    take the geometric residual's Jacobian, tripled like the residual."""
    r = cyl.r
    W, U = _frame(cyl.c, cyl.d, o, u)
    t, hit = _ranges_in_frame(W, U, r)
    s = np.where(hit, t, t_meas)  # the hit point (or the measured point, for a miss)
    u1, u2 = U[:, 0], U[:, 1]
    qe1, qe2 = W[:, 0] + u1 * s, W[:, 1] + u2 * s
    along = W[:, 2] + U[:, 2] * s
    J = np.empty((o.shape[0], 5))
    qu = qe1 * u1 + qe2 * u2
    floor = 0.1 * r * np.where(qu < 0, -1.0, 1.0)
    inv = 1.0 / np.where(np.abs(qu) < 0.1 * r, floor, qu)  # grazing rays: bounded, they weigh little anyway
    J[:, 2] = -qe1 * inv
    J[:, 3] = -qe2 * inv
    J[:, 0] = J[:, 2] * along
    J[:, 1] = J[:, 3] * along
    J[:, 4] = -r * inv
    res = t_meas - t
    if not hit.all():
        miss = ~hit
        rho = np.maximum(np.hypot(qe1[miss], qe2[miss]), 1e-12)
        g1, g2 = -qe1[miss] / rho, -qe2[miss] / rho
        J[miss] = 3.0 * np.column_stack([g1 * along[miss], g2 * along[miss], g1, g2, -np.ones(rho.size)])
        res = np.where(hit, res, 3.0 * (np.hypot(qe1, qe2) - r))
    return res, J


def _step(cyl: Cylinder, x: np.ndarray) -> Cylinder:
    """The cylinder moved by parameters x = (tilt a, b, shift s1, s2, radius change)."""
    e1, e2 = basis_perpendicular(cyl.d)
    d = cyl.d + x[0] * e1 + x[1] * e2
    return Cylinder(cyl.c + x[2] * e1 + x[3] * e2, d / np.linalg.norm(d), float(cyl.r + x[4]))


def refine_along_rays(
    p: np.ndarray, o: np.ndarray, cyl: Cylinder, noise: NoiseModel, iterations: int = 12, huber: float = 2.0,
    cutoff: float = 5.0, fixed_radius: bool = False,
) -> tuple[Cylinder, np.ndarray]:  # fmt: skip
    """Gauss-Newton on the range residuals of (N, 3) points ``p`` seen from (N, 3) ray origins ``o``, each
    weighted by its sigma (``noise``), Huber weights beyond ``huber`` sigmas, points beyond ``cutoff`` sigmas
    left out. Parameters: axis tilt and shift in the plane perpendicular to the axis, and the radius unless
    ``fixed_radius`` (:func:`ray_jacobian`). Points at zero range are left out. Returns the cylinder and the
    final range residuals [m] of the points used (all of them unless some sat at their camera)."""
    n_par = 4 if fixed_radius else 5
    v = p - o
    t_meas = np.linalg.norm(v, axis=1)
    keep = t_meas > 1e-6  # a point at its own camera has no ray
    if not keep.all():
        p, o, v, t_meas = p[keep], o[keep], v[keep], t_meas[keep]
    if p.shape[0] < 6:
        return cyl, np.zeros(0)
    u = v / t_meas[:, None]
    sigma = np.maximum(noise.sigma(t_meas, p.shape[0]), 1e-6)
    mid = float(np.median((p - cyl.c) @ cyl.d))
    current = Cylinder(cyl.c + mid * cyl.d, cyl.d, cyl.r)  # tilt about the middle of the points
    res, J = ray_jacobian(current, o, u, t_meas)
    for _ in range(iterations):
        z = res / sigma
        az = np.abs(z)
        w = np.where(az <= huber, 1.0, huber / np.maximum(az, 1e-12)) * (az < cutoff)
        if w.sum() < 6:
            break
        Jw = J[:, :n_par] / sigma[:, None]
        JW = Jw.T * w
        A = JW @ Jw
        A += (1e-9 + 1e-12 * float(np.trace(A))) * np.eye(n_par)  # damping on the system's own scale
        if not np.isfinite(A).all():
            break
        try:
            step = np.linalg.solve(A, -(JW @ z))
        except np.linalg.LinAlgError:  # one repeated ray, say: nothing more to learn from these points
            break
        if fixed_radius:
            step = np.append(step, 0.0)
        new = _step(current, step)
        if not (np.isfinite(new.c).all() and np.isfinite(new.r)) or new.r <= 0:
            break
        current = new
        res, J = ray_jacobian(current, o, u, t_meas)
        if np.abs(step).max() < 1e-7:
            break
    return current, res


def noise_from_ray_residuals(res: np.ndarray, ranges: np.ndarray, floor: float) -> NoiseModel:
    """Range-dependent noise model from (N,) ray residuals [m] at (N,) ranges: robust (MAD) scale of the
    residuals divided by (range / median range) squared."""
    r_ref = float(np.median(ranges))
    scaled = res / np.maximum((ranges / r_ref) ** 2, 1e-12)
    mad = float(np.median(np.abs(scaled - np.median(scaled))))
    return NoiseModel(max(_MAD * mad, floor), r_ref, "range residuals of the ray fit")
