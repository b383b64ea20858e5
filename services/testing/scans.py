"""Simulated scans with known ground truth, for tests and benchmarks (seeded, deterministic).

A stereo camera sees only the side of an object that faces it. The clouds here are made that way: surface
points are kept where the outward normal faces the camera, with a probability equal to the cosine of the
viewing angle (a pixel grid samples a surface in proportion to its projected area), then moved along the
viewing ray by Gaussian depth noise. Outliers are half stereo mismatches (a visible point pushed 2-20 cm along
its ray) and half floating points in a sleeve of three radii around the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SyntheticPipe:
    """A simulated half-visible pipe scan and its ground truth (all in the cloud's frame, metres)."""

    points: np.ndarray  # (N, 3) float64, inliers then outliers, shuffled
    is_outlier: np.ndarray  # (N,) bool
    axis_point: np.ndarray  # (3,) middle of the pipe on its axis
    axis_direction: np.ndarray  # (3,) unit, from ends[0] to ends[1]
    radius: float
    ends: np.ndarray  # (2, 3) the pipe's two ends on the axis
    camera: np.ndarray  # (3,) camera centre

    def surface_distance(self, q: np.ndarray) -> np.ndarray:
        """(M,) distance of (M, 3) points to the true (infinite) cylinder surface [m]."""
        return np.abs(_axis_distance(q, self.axis_point, self.axis_direction) - self.radius)


def _axis_distance(q: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    w = np.asarray(q, dtype=float).reshape(-1, 3) - c
    return np.linalg.norm(w - np.outer(w @ d, d), axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _perpendicular(d: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return _unit(v - (v @ d) * d)


def _visible_sample(
    surface: np.ndarray, normals: np.ndarray, camera: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """Keep up to n surface points facing the camera, with probability cos(viewing angle)."""
    to_cam = camera - surface
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", normals, to_cam)
    keep = rng.random(cos.size) < cos
    return surface[keep][:n]


def _depth_noise(p: np.ndarray, camera: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    ray = p - camera
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    return p + ray * rng.normal(scale=sigma, size=(p.shape[0], 1))


def _outliers(
    visible: np.ndarray,
    camera: np.ndarray,
    sleeve: tuple[np.ndarray, np.ndarray, float, float],
    n: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Half stereo mismatches along rays, half uniform in a sleeve (centre, direction, half length, radius)"""
    n_ray = n // 2
    src = visible[rng.integers(0, visible.shape[0], size=n_ray)]
    ray = src - camera
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    shift = rng.uniform(0.02, 0.20, size=(n_ray, 1)) * rng.choice([-1.0, 1.0], size=(n_ray, 1))
    c, d, half, rad = sleeve
    e1 = _perpendicular(d, rng)
    e2 = np.cross(d, e1)
    m = n - n_ray
    s = rng.uniform(-half, half, size=m)
    r = rad * np.sqrt(rng.random(m))
    phi = rng.uniform(0, 2 * np.pi, size=m)
    floating = c + np.outer(s, d) + np.outer(r * np.cos(phi), e1) + np.outer(r * np.sin(phi), e2)
    return np.vstack([src + ray * shift, floating])


def half_visible_pipe(
    radius: float,
    length: float,
    n_points: int = 20000,
    noise_sigma: float = 0.003,
    outlier_share: float = 0.05,
    seed: int = 0,
    camera_distance: float = 1.2,
    axis_direction: np.ndarray | None = None,
    axis_point: np.ndarray | None = None,
    camera: np.ndarray | None = None,
) -> SyntheticPipe:
    """A straight pipe seen from one side by a camera ``camera_distance`` from its axis, near its middle.

    ``n_points`` counts inliers plus outliers. Direction, centre and camera are random unless given.
    """
    rng = np.random.default_rng(seed)
    d = _unit(rng.normal(size=3) if axis_direction is None else np.asarray(axis_direction, dtype=float))
    c = rng.uniform(-1.0, 1.0, size=3) if axis_point is None else np.asarray(axis_point, dtype=float)
    view = _perpendicular(d, rng)
    shift = rng.uniform(-0.2, 0.2) * length
    camera = c + camera_distance * view + shift * d if camera is None else np.asarray(camera, dtype=float)
    n_out = round(n_points * outlier_share)
    n_in = n_points - n_out
    e1 = _perpendicular(d, rng)
    e2 = np.cross(d, e1)
    chunks: list[np.ndarray] = []
    got = 0
    while got < n_in:
        m = 4 * (n_in - got) + 64
        s = rng.uniform(-length / 2, length / 2, size=m)
        phi = rng.uniform(0, 2 * np.pi, size=m)
        normals = np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2)
        surface = c + np.outer(s, d) + radius * normals
        vis = _visible_sample(surface, normals, camera, n_in - got, rng)
        chunks.append(vis)
        got += vis.shape[0]
    clean = np.vstack(chunks)[:n_in]
    inliers = _depth_noise(clean, camera, noise_sigma, rng)
    out = _outliers(clean, camera, (c, d, 0.6 * length, 3 * radius), n_out, rng)
    points = np.vstack([inliers, out])
    is_outlier = np.r_[np.zeros(n_in, bool), np.ones(n_out, bool)]
    order = rng.permutation(points.shape[0])
    ends = np.stack([c - d * length / 2, c + d * length / 2])
    return SyntheticPipe(points[order], is_outlier[order], c, d, float(radius), ends, camera)


def visible_sphere(radius: float, n_points: int = 5000, noise_sigma: float = 0.002, seed: int = 0) -> np.ndarray:
    """(N, 3) the camera-facing cap of a sphere at the origin, camera 1 m away on a random side."""
    rng = np.random.default_rng(seed)
    camera = _unit(rng.normal(size=3)) * 1.0
    chunks, got = [], 0
    while got < n_points:
        normals = rng.normal(size=(4 * n_points, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        vis = _visible_sample(radius * normals, normals, camera, n_points - got, rng)
        chunks.append(vis)
        got += vis.shape[0]
    return _depth_noise(np.vstack(chunks)[:n_points], camera, noise_sigma, rng)


def visible_box(
    size: tuple[float, float, float], n_points: int = 5000, noise_sigma: float = 0.002, seed: int = 0
) -> np.ndarray:
    """(N, 3) the camera-facing faces of a box centred at the origin, camera looking at a corner."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size, dtype=float) / 2
    camera = _unit(np.array([1.0, 0.8, 0.6]) + 0.1 * rng.normal(size=3)) * (1.0 + 2 * half.max())
    chunks, got = [], 0
    while got < n_points:
        m = 4 * n_points
        axis = rng.integers(0, 3, size=m)
        sign = rng.choice([-1.0, 1.0], size=m)
        p = rng.uniform(-half, half, size=(m, 3))
        p[np.arange(m), axis] = sign * half[axis]
        normals = np.zeros((m, 3))
        normals[np.arange(m), axis] = sign
        vis = _visible_sample(p, normals, camera, n_points - got, rng)
        chunks.append(vis)
        got += vis.shape[0]
    return _depth_noise(np.vstack(chunks)[:n_points], camera, noise_sigma, rng)


def plane_patch(
    width: float, height: float, n_points: int = 5000, noise_sigma: float = 0.002, seed: int = 0
) -> np.ndarray:
    """(N, 3) a flat rectangular patch in a random orientation with normal depth noise."""
    rng = np.random.default_rng(seed)
    n = _unit(rng.normal(size=3))
    e1 = _perpendicular(n, rng)
    e2 = np.cross(n, e1)
    u = rng.uniform(-width / 2, width / 2, size=n_points)
    v = rng.uniform(-height / 2, height / 2, size=n_points)
    w = rng.normal(scale=noise_sigma, size=n_points)
    return np.outer(u, e1) + np.outer(v, e2) + np.outer(w, n)


@dataclass(frozen=True)
class SyntheticScan:
    """A simulated organised stereo scan (camera optical frame: x right, y down, z forward) and its truth."""

    xyz: np.ndarray  # (H, W, 3) float64, NaN where no depth
    is_pipe: np.ndarray  # (H, W) bool, pixels that see the pipe (its side or its top)
    axis_point: np.ndarray  # (3,) middle of the pipe on its axis, camera frame
    axis_direction: np.ndarray  # (3,) unit, bottom to top, camera frame
    radius: float
    ends: np.ndarray  # (2, 3) bottom and top centre, camera frame


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) R_world_camera of an optical frame at ``eye`` looking at ``target`` (y down, towards -up)."""
    z = _unit(target - eye)
    x = _unit(np.cross(z, up))
    return np.column_stack([x, np.cross(z, x), z])


def table_scan(
    radius: float = 0.04,
    height: float = 0.5,
    width_px: int = 640,
    height_px: int = 480,
    focal_px: float = 520.0,
    sigma_at_1m: float = 0.002,
    dropout: float = 0.03,
    floor: bool = True,
    seed: int = 0,
) -> SyntheticScan:
    """A pipe standing on a 1.2 x 0.8 m table (top at z = 0, world z up), a floor 0.75 m below (if ``floor``),
    no colour.

    The camera is 1.0 m from the pipe and 0.6 m above the table, looking at the pipe's middle; depth noise
    along each ray grows with the square of the range (stereo), and ``dropout`` of the pixels have no depth.
    """
    rng = np.random.default_rng(seed)
    eye = np.array([0.05, -0.8, 0.6])
    R_wc = _look_at(eye, np.array([0.0, 0.0, 0.5 * height]), np.array([0.0, 0.0, 1.0]))
    u, v = np.meshgrid(np.arange(width_px), np.arange(height_px))
    rays_c = np.stack([(u - width_px / 2 + 0.5) / focal_px, (v - height_px / 2 + 0.5) / focal_px, np.ones(u.shape)], -1)
    rays_c /= np.linalg.norm(rays_c, axis=-1, keepdims=True)
    r = rays_c @ R_wc.T  # world directions (H, W, 3)
    inf = np.full(u.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = np.where(r[..., 2] < 0, -eye[2] / r[..., 2], np.inf)
        hit = eye + t_table[..., None] * r
        t_table = np.where((np.abs(hit[..., 0]) <= 0.6) & (np.abs(hit[..., 1]) <= 0.4), t_table, np.inf)
        t_floor = np.where((r[..., 2] < 0) & floor, -(eye[2] + 0.75) / r[..., 2], np.inf)
        a = r[..., 0] ** 2 + r[..., 1] ** 2
        b = 2 * (eye[0] * r[..., 0] + eye[1] * r[..., 1])
        c = eye[0] ** 2 + eye[1] ** 2 - radius**2
        disc = b * b - 4 * a * c
        t_side = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        z_side = eye[2] + t_side * r[..., 2]
        t_side = np.where((t_side > 0) & (z_side >= 0) & (z_side <= height), t_side, np.inf)
        t_top = (height - eye[2]) / r[..., 2]
        top = eye + t_top[..., None] * r
        t_top = np.where((t_top > 0) & (top[..., 0] ** 2 + top[..., 1] ** 2 <= radius**2), t_top, np.inf)
    t_all = np.stack([t_table, t_floor, t_side, t_top, inf], -1)
    first = np.argmin(t_all, axis=-1)
    t = np.take_along_axis(t_all, first[..., None], -1)[..., 0]
    depth_ok = np.isfinite(t) & (rng.random(t.shape) >= dropout)
    t = np.where(depth_ok, t, 0.0)
    t = t + rng.normal(size=t.shape) * sigma_at_1m * t**2
    xyz = np.where(depth_ok[..., None], rays_c * t[..., None], np.nan)
    R_cw = R_wc.T
    bottom, top_c = R_cw @ (np.zeros(3) - eye), R_cw @ (np.array([0.0, 0.0, height]) - eye)
    return SyntheticScan(
        xyz=xyz,
        is_pipe=depth_ok & ((first == 2) | (first == 3)),
        axis_point=0.5 * (bottom + top_c),
        axis_direction=_unit(top_c - bottom),
        radius=float(radius),
        ends=np.stack([bottom, top_c]),
    )


def write_organised_pcd(path: str, xyz: np.ndarray) -> None:
    """Write an (H, W, 3) cloud as a binary organised PCD (WIDTH W, HEIGHT H, NaN where no point)."""
    h, w, _ = xyz.shape
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
        f"COUNT 1 1 1\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {w * h}\nDATA binary\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(xyz.reshape(-1, 3), dtype="<f4").tobytes())
