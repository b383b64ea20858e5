"""Procedural surface textures for the simulated stereo camera: albedo as a function of the world point.

Stereo matching needs something to match: a flat albedo gives the block matcher nothing on a plane. Each
surface of :mod:`agents.scene` gets a :class:`Texture` (by its label, :data:`agents.scene.TEXTURES`) that
modulates its albedo with solid (3-D) value noise evaluated at the hit point in world coordinates, so both
cameras of a rig see the same pattern on the same spot:

- ``plain``: the albedo unchanged (a textureless surface, e.g. the white box);
- ``mottle``: paint with a soft blotchy variation of +-``contrast`` at feature size ``scale``;
- ``concrete``: two octaves of fine noise (grain) on a coarse stain;
- ``tiles``: square tiles of side ``scale`` in the plane of the surface, each a little lighter or darker,
  with dark grout lines between them and a faint mottle on top.

Only the stereo camera uses textures; the fast camera (:func:`agents.camera.render`) keeps flat albedo.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

TextureKind = Literal["plain", "mottle", "concrete", "tiles"]


@dataclass(frozen=True)
class Texture:
    """How a surface's albedo varies over it."""

    kind: TextureKind = "plain"
    scale: float = 0.1  # feature size (tiles: side of a tile) [m]
    contrast: float = 0.0  # relative albedo variation, 0.1 = +-10 %
    grout: float = 0.012  # tiles only: width of the grout lines [m]


_PERIOD = 64  # the noise lattice repeats every 64 cells (2 m of 3 cm mottle; octaves use other tables)


@lru_cache(maxsize=64)
def _lattice(seed: int) -> np.ndarray:
    """(64**3,) float32 random values in [-1, 1) on the lattice of noise ``seed`` (flat, x-major)."""
    return np.random.default_rng(0x7E57 + seed).uniform(-1.0, 1.0, _PERIOD**3).astype(np.float32)


def _cell_values(cells: np.ndarray, seed: int) -> np.ndarray:
    """(N,) float32 in [-1, 1): the lattice value of integer cells (N, 3) int64 for ``seed``."""
    m = _PERIOD - 1
    idx = ((cells[:, 0] & m) * _PERIOD + (cells[:, 1] & m)) * _PERIOD + (cells[:, 2] & m)
    return _lattice(seed)[idx]


def value_noise(p: np.ndarray, seed: int) -> np.ndarray:
    """(N,) smooth noise in [-1, 1] at points ``p`` (N, 3) [lattice units]: random values on the integer
    lattice, blended with a smoothstep (trilinear value noise)."""
    cell = np.floor(p)
    f = (p - cell).astype(np.float32, copy=False)
    w = f * f * (3.0 - 2.0 * f)
    m = _PERIOD - 1
    c = cell.astype(np.int64) & m
    c1 = (c + 1) & m
    table = _lattice(seed)
    xs, ys, zs = (c[:, 0], c1[:, 0]), (c[:, 1], c1[:, 1]), (c[:, 2], c1[:, 2])
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    plane = []
    for x in xs:
        rows = []
        for y in ys:
            base = (x * _PERIOD + y) * _PERIOD
            v0, v1 = table[base + zs[0]], table[base + zs[1]]
            rows.append(v0 + wz * (v1 - v0))
        plane.append(rows[0] + wy * (rows[1] - rows[0]))
    return plane[0] + wx * (plane[1] - plane[0])


def fbm(p: np.ndarray, seed: int, octaves: int) -> np.ndarray:
    """(N,) fractal sum of ``octaves`` of value noise, each twice as fine and half as strong, in about [-1, 1]."""
    total, amp, norm = np.zeros(p.shape[0], dtype=np.float32), 1.0, 0.0
    for o in range(octaves):
        total += amp * value_noise(p * (2.0**o), seed + 101 * o)
        norm += amp
        amp *= 0.5
    return total / norm


def _tiles(p: np.ndarray, n_world: np.ndarray, tex: Texture, seed: int) -> np.ndarray:
    """(N,) factor of a tiled surface: per-tile brightness times grout lines, in the two world axes that lie
    most in the surface's plane."""
    drop = np.argmax(np.abs(n_world), axis=1)  # the axis along the normal carries no pattern
    uv_axes = np.array([[1, 2], [0, 2], [0, 1]])[drop]  # (N, 2)
    uv = np.take_along_axis(p, uv_axes, axis=1) / tex.scale
    tile = np.floor(uv)
    cells = np.column_stack([tile, drop.astype(float)]).astype(np.int64)
    per_tile = 1.0 + 0.6 * tex.contrast * _cell_values(cells, seed + 7)
    dist = np.abs(uv - np.rint(uv)).min(axis=1) * tex.scale  # distance to the nearest grout line [m]
    grout = np.where(dist < tex.grout / 2.0, 0.45, 1.0)
    return per_tile * grout * (1.0 + 0.4 * tex.contrast * value_noise(p / (0.5 * tex.scale), seed))


def textured_albedo(
    albedo: np.ndarray, tex: Texture, p_world: np.ndarray, n_world: np.ndarray, seed: int
) -> np.ndarray:
    """(N, 3) albedo in [0, 1] of a surface of base ``albedo`` (3,) with texture ``tex`` at world points
    ``p_world`` (N, 3) whose normals are ``n_world`` (N, 3); ``seed`` tells surfaces apart."""
    if tex.kind == "plain" or tex.contrast == 0.0 or p_world.shape[0] == 0:
        return np.broadcast_to(albedo, p_world.shape).copy()
    if tex.kind == "mottle":
        factor = 1.0 + tex.contrast * fbm(p_world / tex.scale, seed, 2)
    elif tex.kind == "concrete":
        grain = fbm(p_world / tex.scale, seed, 2)
        stain = value_noise(p_world / (8.0 * tex.scale), seed + 13)
        factor = 1.0 + tex.contrast * (0.75 * grain + 0.35 * stain)
    elif tex.kind == "tiles":
        factor = _tiles(p_world, n_world, tex, seed)
    else:
        raise ValueError(f"unknown texture kind {tex.kind!r}")
    return np.clip(albedo[None, :] * factor[:, None], 0.0, 1.0)
