"""A reachability map of one Bravo 7: which tool positions and approach directions the arm can reach.

The base yaw (axis_g) turns the whole arm about a fixed vertical axis through its full circle (limits 0 … 6.3
rad), and the wrist roll (axis_b) spins the tool about its own approach axis with the tool point on that axis.
So whether a tool pose is reachable depends only on (rho, h, a_local): the tool point's distance rho from the
yaw axis, its height h along the base z, and the approach direction expressed in the vertical half-plane that
contains the tool point. The map samples (axis_f, axis_e, axis_d, axis_c) with yaw = roll = 0 (a Sobol
sequence), bins rho and h into square cells and a_local into near-equal-area direction bins (a Fibonacci
sphere), marks every hit, then dilates by one cell in (rho, h) and by one ring of direction neighbours so that
the map errs on the side of "maybe reachable". It keeps one joint sample per cell as an IK seed.

A restricted yaw range only shrinks the true reachable set, so the map stays conservative.
Maps are cached as ``.npz`` under ``$TWINGRASP_CACHE`` (default ``~/.cache/twingrasp``), keyed by a hash of the
joint chain, the limits and the map settings.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from agents.kinematics import Bravo7Kinematics

FORMAT_VERSION = 1
_LUT_STEPS = (180, 360)  # direction look-up table: polar x azimuth steps (1 deg)


@dataclass(frozen=True)
class ReachMapSpec:
    """Map resolution and sampling."""

    cell: float = 0.025  # (rho, h) cell edge [m]
    n_directions: int = 400  # approach bins (Fibonacci sphere), about 10 deg apart
    log2_samples: int = 20  # 2**n Sobol samples of (axis_f, axis_e, axis_d, axis_c)
    dilate_cells: int = 1  # (rho, h) dilation radius [cells]
    neighbour_factor: float = 1.6  # direction bins within this many mean spacings are neighbours


def default_cache_dir() -> Path:
    return Path(os.environ.get("TWINGRASP_CACHE", Path.home() / ".cache" / "twingrasp"))


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit vectors."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


class ReachMap:
    """Occupancy over (rho, h, direction bin) plus one seed per cell; see the module docstring."""

    def __init__(self, spec: ReachMapSpec, axis_point: np.ndarray, h0: float, occupied: np.ndarray,
                 seeds: np.ndarray) -> None:  # fmt: skip
        self.spec = spec
        self.axis_point = axis_point  # (3,) a point on the yaw axis, base frame
        self.h0 = h0  # base z of the lower edge of cell row 0 [m]
        self.occupied = occupied  # (n_rho, n_h, M) bool, dilated
        self.seeds = seeds  # (n_rho, n_h, M, 5) float16: axis_f, e, d, c and the sample's azimuth; NaN none
        self.directions = fibonacci_sphere(spec.n_directions)
        self._lut = _direction_lut(spec.n_directions)

    # ------------------------------------------------------------------------------------------ coordinates
    def _coords(self, p: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) and approach vectors (N, 3), base frame -> flat cell index (N,) (-1 outside), azimuth."""
        d = p - self.axis_point
        rho = np.hypot(d[:, 0], d[:, 1])
        phi = np.arctan2(d[:, 1], d[:, 0])
        c, s = np.cos(phi), np.sin(phi)
        ax, ay = c * a[:, 0] + s * a[:, 1], -s * a[:, 0] + c * a[:, 1]
        b = self._direction_bin(np.stack([ax, ay, a[:, 2]], axis=1))
        i = np.floor(rho / self.spec.cell).astype(np.int64)
        j = np.floor((p[:, 2] - self.h0) / self.spec.cell).astype(np.int64)
        n_rho, n_h, m = self.occupied.shape
        inside = (i < n_rho) & (j >= 0) & (j < n_h)
        return np.where(inside, (i * n_h + j) * m + b, -1), phi

    def _direction_bin(self, a: np.ndarray) -> np.ndarray:
        """(N, 3) unit vectors -> (N,) bin index, through a 1-deg look-up table."""
        nt, nphi = _LUT_STEPS
        t = np.arccos(np.clip(a[:, 2], -1.0, 1.0))
        ph = np.arctan2(a[:, 1], a[:, 0])
        it = np.minimum((t / np.pi * nt).astype(np.int64), nt - 1)
        ip = np.minimum(((ph + np.pi) / (2 * np.pi) * nphi).astype(np.int64), nphi - 1)
        return self._lut[it, ip]

    # ---------------------------------------------------------------------------------------------- queries
    def query(self, T_base_tool: np.ndarray) -> np.ndarray:
        """(N, 4, 4) tool poses in the arm base frame -> (N,) bool, False only where the arm surely can't."""
        T = np.asarray(T_base_tool, dtype=float).reshape(-1, 4, 4)
        idx, _ = self._coords(T[:, :3, 3], T[:, :3, 2])
        return np.where(idx >= 0, self.occupied.reshape(-1)[np.maximum(idx, 0)], False)

    def seed(self, T_base_tool: np.ndarray) -> np.ndarray:
        """(N, 4, 4) -> (N, 6) IK seeds from the map (yaw turned to the target's azimuth); NaN rows: none."""
        T = np.asarray(T_base_tool, dtype=float).reshape(-1, 4, 4)
        idx, phi = self._coords(T[:, :3, 3], T[:, :3, 2])
        s = self.seeds.reshape(-1, 5)[np.maximum(idx, 0)].astype(float)
        s[idx < 0] = np.nan
        out = np.full((T.shape[0], 6), np.nan)
        # axis_g turns about -z: a yaw q moves the azimuth by -q, so q = phi_sample - phi_target
        out[:, 0] = np.mod(s[:, 4] - phi, 2 * np.pi)
        out[:, 1:5] = s[:, :4]
        out[:, 5] = 0.0
        out[np.isnan(s[:, 0])] = np.nan
        return out

    @property
    def occupancy(self) -> float:
        return float(self.occupied.mean())


@lru_cache(maxsize=4)
def _direction_lut(n_directions: int) -> np.ndarray:
    """(180, 360) int16: nearest direction bin of each 1-deg (polar, azimuth) cell centre."""
    directions = fibonacci_sphere(n_directions)
    nt, nphi = _LUT_STEPS
    t = (np.arange(nt) + 0.5) / nt * np.pi
    ph = (np.arange(nphi) + 0.5) / nphi * 2 * np.pi - np.pi
    T, P = np.meshgrid(t, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1).reshape(-1, 3)
    lut = np.empty(v.shape[0], dtype=np.int16)
    for k in range(0, v.shape[0], 20000):
        lut[k : k + 20000] = np.argmax(v[k : k + 20000] @ directions.T, axis=1)
    return lut.reshape(nt, nphi)


def map_key(kin: Bravo7Kinematics, spec: ReachMapSpec) -> str:
    """Hash of everything the map depends on: chain constants, joint limits, map settings."""
    h = hashlib.sha256(f"reachmap v{FORMAT_VERSION} {sorted(asdict(spec).items())}".encode())
    for j in kin.chain:
        h.update(np.concatenate([j.origin.ravel(), j.axis, j.after.ravel()]).round(12).tobytes())
    h.update(np.concatenate([kin.lower, kin.upper]).tobytes())
    return h.hexdigest()[:16]


def build_reach_map(kin: Bravo7Kinematics, spec: ReachMapSpec | None = None) -> ReachMap:
    """Sample the FK and fill the map (about 3 s for the default 2**20 samples)."""
    spec = spec or ReachMapSpec()
    lo = np.where(kin.continuous, 0.0, kin.lower)[1:5]
    hi = np.where(kin.continuous, 2 * np.pi, kin.upper)[1:5]
    axis_point, _ = kin.yaw_axis()
    reach = float(np.linalg.norm(kin.shoulder() - axis_point)) + 0.85  # generous bound on rho and |h - shoulder|
    h_sh = kin.shoulder()[2]
    n_rho = int(np.ceil(reach / spec.cell)) + 1
    h0 = np.floor((h_sh - reach) / spec.cell) * spec.cell
    n_h = int(np.ceil(2 * reach / spec.cell)) + 2
    m = spec.n_directions
    hits = np.zeros(n_rho * n_h * m, dtype=bool)
    seeds = np.full((n_rho * n_h * m, 5), np.nan, dtype=np.float16)
    empty = ReachMap(spec, axis_point, h0, np.zeros((n_rho, n_h, m), bool), np.zeros((1, 1, 1, 5), np.float16))
    from scipy.stats import qmc  # a second to import, and only a map build (not a cached map) needs it

    sobol = qmc.Sobol(d=4, scramble=True, seed=0)
    chunk = 1 << 16
    for _ in range((1 << spec.log2_samples) // chunk):
        u = lo + sobol.random(chunk) * (hi - lo)
        q = np.zeros((chunk, 6))
        q[:, 1:5] = u
        p, R = kin.tool_batch(q)
        idx, phi = empty._coords(p, R[:, :, 2])
        good = idx >= 0
        hits[idx[good]] = True
        seeds[idx[good]] = np.column_stack([u[good], phi[good]]).astype(np.float16)
    return _dilate(spec, axis_point, h0, hits.reshape(n_rho, n_h, m), seeds.reshape(n_rho, n_h, m, 5))


def _dilate(spec: ReachMapSpec, axis_point: np.ndarray, h0: float, hits: np.ndarray, seeds: np.ndarray) -> ReachMap:
    """Grow the hit set by one ring of direction neighbours and ``dilate_cells`` cells; copy seeds along."""
    from scipy.ndimage import binary_dilation  # as qmc: only a map build needs it, not a cached map

    dirs = fibonacci_sphere(spec.n_directions)
    spacing = np.sqrt(4 * np.pi / spec.n_directions)
    cos_nb = np.cos(spec.neighbour_factor * spacing)
    nb = [np.flatnonzero(dirs @ d >= cos_nb) for d in dirs]
    occ = hits.copy()
    filled = seeds.copy()
    for b, nbrs in enumerate(nb):
        occ[:, :, b] = hits[:, :, nbrs].any(axis=2)
        for k in nbrs:
            missing = np.isnan(filled[:, :, b, 0]) & hits[:, :, k]
            filled[missing, b] = seeds[missing, k]
    r = spec.dilate_cells
    struct = np.ones((2 * r + 1, 2 * r + 1, 1), dtype=bool)
    grown = binary_dilation(occ, structure=struct)
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            shifted = np.full_like(filled, np.nan)
            src = filled[max(0, -di) : filled.shape[0] - max(0, di), max(0, -dj) : filled.shape[1] - max(0, dj)]
            shifted[max(0, di) : max(0, di) + src.shape[0], max(0, dj) : max(0, dj) + src.shape[1]] = src
            missing = np.isnan(filled[..., 0]) & ~np.isnan(shifted[..., 0])
            filled[missing] = shifted[missing]
    return ReachMap(spec, axis_point, h0, grown, filled)


def load_or_build(kin: Bravo7Kinematics, spec: ReachMapSpec | None = None, cache_dir: Path | None = None) -> ReachMap:
    """The map for this arm, from the cache when its key matches, else built and saved (atomically)."""
    spec = spec or ReachMapSpec()
    cache = default_cache_dir() if cache_dir is None else Path(cache_dir)
    path = cache / f"reachmap-{map_key(kin, spec)}.npz"
    if path.exists():
        with np.load(path) as z:
            return ReachMap(spec, z["axis_point"], float(z["h0"]), z["occupied"], z["seeds"])
    rmap = build_reach_map(kin, spec)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, axis_point=rmap.axis_point, h0=rmap.h0, occupied=rmap.occupied, seeds=rmap.seeds)
    os.replace(tmp, path)
    return rmap
