"""The pipeline's stages as plain numpy functions: masks, voxel grid, RANSAC planes, outliers, clusters, PCA.

Each takes arrays and returns arrays (masks, indices, labels); none keeps state. Shapes are noted at each
boundary; ``xyz`` is (N, 3) float in any metric frame, ``rgb`` is (N, 3) uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.perception.config import ColourConfig, PlanesConfig


def finite_mask(xyz: np.ndarray) -> np.ndarray:
    """(N,) bool: all three coordinates finite (column-wise: any NaN or inf makes the sum non-finite)."""
    with np.errstate(invalid="ignore", over="ignore"):
        return np.isfinite(xyz[:, 0] + xyz[:, 1] + xyz[:, 2])


def squared_range(xyz: np.ndarray) -> np.ndarray:
    """(N,) squared distance from the frame's origin, in xyz's float type."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        return x * x + y * y + z * z


_CHANNEL_HUES = ([(300.0, 360.0), (0.0, 60.0)], [(60.0, 180.0)], [(180.0, 300.0)])  # hue range when r/g/b is max


def _max_channels(hue_min: float, hue_max: float) -> list[int]:
    """Channels (0 r, 1 g, 2 b) that can be the largest of a colour whose hue is in the window."""
    window = [(hue_min, hue_max)] if hue_min <= hue_max else [(hue_min, 360.0), (0.0, hue_max)]
    return [
        c
        for c, ranges in enumerate(_CHANNEL_HUES)
        if any(lo <= w1 and wlo <= hi for lo, hi in ranges for wlo, w1 in window)
    ]


def colour_mask(rgb: np.ndarray, cfg: ColourConfig, where: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: colours inside the configured RGB box or HSV window (all True for mode 'none'), and
    inside ``where`` (an optional (N,) bool of the points worth testing).

    Column-wise, no (N, 3) temporaries. For HSV a uint8 pre-test keeps only colours whose largest channel
    can give a hue in the window (blue water and walls fail it), and the float HSV is computed for those."""
    n = rgb.shape[0]
    keep = np.ones(n, dtype=bool) if where is None else where
    if cfg.mode == "none":
        return keep.copy()
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    if cfg.mode == "rgb":
        (r0, g0, b0), (r1, g1, b1) = cfg.rgb_min, cfg.rgb_max
        return keep & (r >= r0) & (r <= r1) & (g >= g0) & (g <= g1) & (b >= b0) & (b <= b1)
    channels = _max_channels(cfg.hue_min, cfg.hue_max)
    if len(channels) < 3:
        pre = np.zeros(n, dtype=bool)
        for c in channels:
            x, y, z = (r, g, b) if c == 0 else (g, r, b) if c == 1 else (b, r, g)
            pre |= (x >= y) & (x >= z)
        keep = keep & pre
    idx = np.flatnonzero(keep)
    hue, sat, val = hsv(rgb[idx])
    ok = (val >= cfg.val_min) & (sat >= cfg.sat_min) & (sat > 0)
    if cfg.hue_min <= cfg.hue_max:
        ok &= (hue >= cfg.hue_min) & (hue <= cfg.hue_max)
    else:
        ok &= (hue >= cfg.hue_min) | (hue <= cfg.hue_max)
    out = np.zeros(n, dtype=bool)
    out[idx[ok]] = True
    return out


def hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,) float32 hue [deg, 0-360), saturation (max - min) / max and value max / 255 of (N, 3) colours
    0-255; hue 0 for greys."""
    r = rgb[:, 0].astype(np.float32)
    g = rgb[:, 1].astype(np.float32)
    b = rgb[:, 2].astype(np.float32)
    mx = np.maximum(np.maximum(r, g), b)
    d = mx - np.minimum(np.minimum(r, g), b)
    inv = np.float32(60.0) / np.where(d > 0, d, np.float32(1.0))
    h = np.where(mx == r, (g - b) * inv, np.where(mx == g, (b - r) * inv + 120.0, (r - g) * inv + 240.0))
    h = np.where(h < 0, h + np.float32(360.0), h)
    sat = d / np.where(mx > 0, mx, np.float32(1.0))
    return np.where(d > 0, h, np.float32(0.0)), sat, mx * np.float32(1.0 / 255.0)


@dataclass(frozen=True)
class VoxelGrid:
    """Points grouped into voxels: ``inverse[i]`` is the voxel of input point i."""

    centroids: np.ndarray  # (V, 3) float64
    counts: np.ndarray  # (V,) int64, points per voxel
    inverse: np.ndarray  # (N,) int64


def voxel_grid(xyz: np.ndarray, size: float) -> VoxelGrid:
    """Voxel grid filter (thesis 3.3.1): index floor(p / size), centroid of each occupied voxel."""
    keys = np.floor(xyz / size).astype(np.int64)
    keys -= keys.min(axis=0) if keys.shape[0] else 0
    span = keys.max(axis=0) + 1 if keys.shape[0] else np.ones(3, dtype=np.int64)
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0**62:  # one int64 key per voxel
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    else:  # a grid too large for one int64 (huge extent for the voxel size): unique rows, slower
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.stack([np.bincount(inverse, weights=xyz[:, k], minlength=counts.shape[0]) for k in range(3)], 1)
    return VoxelGrid(centroids=sums / counts[:, None], counts=counts, inverse=inverse)


@dataclass(frozen=True)
class Plane:
    """A plane n . p + d = 0 and the indices of its inliers."""

    normal: np.ndarray  # (3,) unit
    d: float
    inliers: np.ndarray  # (K,) int64 indices into the points given
    extents: tuple[float, float]  # spans of the inliers along the two in-plane PCA axes [m]


def ransac_plane(xyz: np.ndarray, cfg: PlanesConfig, rng: np.random.Generator) -> Plane | None:
    """The plane with most inliers among ``cfg.iterations`` random 3-point hypotheses (thesis 3.4.1),
    scored on a random subset, refitted by least squares on all its inliers."""
    n = xyz.shape[0]
    if n < 3:
        return None
    tri = xyz[rng.integers(0, n, size=(cfg.iterations, 3))]  # (I, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    ds = -(normals * tri[good, 0]).sum(axis=1)
    sub = np.take(xyz, rng.choice(n, size=min(cfg.sample, n), replace=False), axis=0)
    scores = (np.abs(sub @ normals.T + ds) < cfg.distance).sum(axis=0)
    best = int(np.argmax(scores))
    normal, d = normals[best], ds[best]
    for _ in range(2):  # refit on inliers, then recollect
        inl = np.flatnonzero(np.abs(xyz @ normal + d) < cfg.distance)
        if inl.size < 3:
            return None
        q = np.take(xyz, inl, axis=0)  # 3-4x faster than xyz[inl] for many rows
        c = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - c, full_matrices=False)
        normal, d = vt[2], -float(vt[2] @ c)
    inl = np.flatnonzero(np.abs(xyz @ normal + d) < cfg.distance)
    q = np.take(xyz, inl, axis=0)
    local = (q - q.mean(axis=0)) @ vt[:2].T
    spans = np.percentile(local, 99, axis=0) - np.percentile(local, 1, axis=0)
    return Plane(normal=normal, d=float(d), inliers=inl, extents=(float(spans[0]), float(spans[1])))


def statistical_inliers(xyz: np.ndarray, neighbours: int, std_ratio: float) -> np.ndarray:
    """(N,) bool: mean distance to the k nearest neighbours within mean + std_ratio * std of all points."""
    from scipy.spatial import cKDTree

    from services.planner.cylinder import knn_query

    n = xyz.shape[0]
    if n <= neighbours:
        return np.ones(n, dtype=bool)
    dist, _ = knn_query(cKDTree(xyz), xyz, neighbours + 1)
    mean = dist[:, 1:].mean(axis=1)
    return mean <= mean.mean() + std_ratio * mean.std()


def euclidean_clusters(xyz: np.ndarray, tolerance: float) -> np.ndarray:
    """(N,) int cluster label: connected components of the graph linking points closer than ``tolerance``,
    numbered by decreasing size."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = xyz.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(xyz).query_pairs(tolerance, output_type="ndarray")
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    rank = np.empty_like(sizes)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(sizes.size)
    return rank[labels]


@dataclass(frozen=True)
class ShapeStats:
    """PCA description of a cluster."""

    center: np.ndarray  # (3,)
    axes: np.ndarray  # (3, 3) rows: principal directions, largest variance first
    extents: np.ndarray  # (3,) spans along the axes (1st to 99th percentile) [m]
    count: int


def shape_stats(xyz: np.ndarray) -> ShapeStats:
    """PCA (thesis 3.5) of (N, 3) points: centroid, principal axes and robust extents along them."""
    c = xyz.mean(axis=0)
    q = xyz - c
    _, v = np.linalg.eigh(q.T @ q / max(len(q), 1))
    axes = v[:, ::-1].T
    local = q @ axes.T
    ext = np.percentile(local, 99, axis=0) - np.percentile(local, 1, axis=0) if len(q) else np.zeros(3)
    return ShapeStats(center=c, axes=axes, extents=ext, count=int(xyz.shape[0]))


def dominant_line(xyz: np.ndarray, radius: float, gap: float, rng: np.random.Generator, iterations: int = 200):
    """(K,) indices of the largest straight, contiguous, thin subset of (N, 3) points: RANSAC on lines through
    two points (inliers within ``radius``), refitted by PCA, then cut to the longest run along the line with
    no hole longer than ``gap``."""
    n = xyz.shape[0]
    if n < 2:
        return np.arange(n)
    pairs = rng.integers(0, n, size=(iterations, 2))
    sub = xyz[rng.choice(n, size=min(n, 2000), replace=False)]
    best, best_count = None, -1
    for i, j in pairs:
        d = xyz[j] - xyz[i]
        norm = float(np.linalg.norm(d))
        if norm < 1e-6:
            continue
        d /= norm
        q = sub - xyz[i]
        dist2 = (q * q).sum(1) - (q @ d) ** 2
        count = int((dist2 < radius * radius).sum())
        if count > best_count:
            best, best_count = (xyz[i].copy(), d), count
    if best is None:
        return np.zeros(0, dtype=np.int64)
    p0, d = best
    for _ in range(2):  # collect inliers, refit the line by PCA
        q = xyz - p0
        inl = np.flatnonzero((q * q).sum(1) - (q @ d) ** 2 < radius * radius)
        if inl.size < 2:
            return inl
        p0 = xyz[inl].mean(0)
        d = np.linalg.svd(xyz[inl] - p0, full_matrices=False)[2][0]
    t = (xyz[inl] - p0) @ d
    order = np.argsort(t)
    breaks = np.flatnonzero(np.diff(t[order]) > gap)
    bounds = np.concatenate([[0], breaks + 1, [order.size]])
    longest = int(np.argmax(t[order][bounds[1:] - 1] - t[order][bounds[:-1]]))
    return np.sort(inl[order[bounds[longest] : bounds[longest + 1]]])
