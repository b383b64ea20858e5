"""Depth images to organised point clouds: a depth PNG (16-bit, millimetres by default) or a ``.npy`` dict with
``depth`` and ``rgb``, back-projected with pinhole intrinsics into the camera's optical frame (z forward,
x right, y down) in metres.

Pixels where the depth failed -- zero, NaN, or beyond ``max_depth`` (a failed stereo match often reads tens
of metres) -- become NaN points and are counted, so the organised layout survives.

The ``.npy`` dicts are NumPy pickles. They are read with an unpickler that only rebuilds NumPy arrays,
dtypes and plain containers, so a crafted file cannot run code.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.perception.errors import CloudFileError

DEPTH_SUFFIXES = {".png", ".npy"}
_SAFE_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("builtins", "dict"),
    ("builtins", "list"),
    ("builtins", "tuple"),
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),  # how Python 2-era pickles store bytes: a pure function of a string
}


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px]."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def parse(cls, text: str) -> Intrinsics:
        """From ``"FX,FY,CX,CY"``."""
        try:
            fx, fy, cx, cy = (float(x) for x in text.split(","))
        except ValueError:
            raise CloudFileError(f"intrinsics must be FX,FY,CX,CY in pixels, got {text!r}") from None
        if not (fx > 0 and fy > 0 and np.isfinite([fx, fy, cx, cy]).all()):
            raise CloudFileError(f"intrinsics must have positive finite focal lengths, got {text!r}")
        return cls(fx, fy, cx, cy)


@dataclass(frozen=True)
class DepthCloud:
    """An organised cloud from a depth image."""

    xyz: np.ndarray  # (H*W, 3) float32 [m, camera optical frame], NaN where depth failed
    rgb: np.ndarray | None  # (H*W, 3) uint8
    shape: tuple[int, int]  # (H, W)
    failed: dict[str, int]  # pixels dropped per reason


class _NumpyOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> object:
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a .npy file (only arrays are read)")


def _load_npy(path: Path) -> dict[str, np.ndarray]:
    """The ``depth`` (and ``rgb``) arrays of a .npy file: a pickled dict, or a plain depth array."""
    try:
        with path.open("rb") as f:
            version = np.lib.format.read_magic(f)
            _, _, dtype = (
                np.lib.format.read_array_header_1_0(f) if version == (1, 0) else np.lib.format.read_array_header_2_0(f)
            )
            if not dtype.hasobject:
                return {"depth": np.load(path, allow_pickle=False)}
            obj = _NumpyOnly(io.BytesIO(f.read())).load()
    except (OSError, ValueError, pickle.UnpicklingError, EOFError) as exc:
        raise CloudFileError(f"{path}: not a readable .npy depth file: {exc}") from None
    item = obj.item() if isinstance(obj, np.ndarray) and obj.shape == () else obj
    if not isinstance(item, dict) or "depth" not in item:
        raise CloudFileError(f"{path}: a .npy dict needs a 'depth' entry (got {type(item).__name__})")
    return {k: np.asarray(v) for k, v in item.items() if k in ("depth", "rgb")}


def _load_image(path: Path) -> np.ndarray:
    import open3d as o3d

    if not path.is_file():
        raise CloudFileError(f"no such file: {path}")
    img = np.asarray(o3d.io.read_image(path))
    if img.size == 0:
        raise CloudFileError(f"{path}: Open3D cannot read it as an image")
    return img


def load_depth(
    path: str | Path, intrinsics: Intrinsics | None, depth_scale: float = 1000.0, rgb_path: str | Path | None = None,
    max_depth: float = 10.0,
) -> DepthCloud:  # fmt: skip
    """Back-project a depth image. ``depth_scale``: depth units per metre (1000: millimetres); ``rgb_path``:
    a colour image of the same size for a PNG depth (a .npy dict may carry ``rgb``)."""
    p = Path(path)
    if not p.is_file():
        raise CloudFileError(f"no such file: {p}")
    if intrinsics is None:
        raise CloudFileError(f"{p} is a depth image: give --intrinsics FX,FY,CX,CY (pixels)")
    if not depth_scale > 0:
        raise CloudFileError(f"depth scale must be positive (units per metre), got {depth_scale}")
    arrays = _load_npy(p) if p.suffix.lower() == ".npy" else {"depth": _load_image(p)}
    if rgb_path is not None:
        arrays["rgb"] = _load_image(Path(rgb_path))
    depth = arrays["depth"]
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or depth.dtype.kind not in "fiu":
        raise CloudFileError(f"{p}: depth must be an (H, W) array of numbers, got {depth.shape} {depth.dtype}")
    h, w = depth.shape
    rgb = arrays.get("rgb")
    if rgb is not None:
        if rgb.shape[:2] != (h, w) or rgb.ndim != 3 or rgb.shape[2] < 3:
            raise CloudFileError(f"{p}: colour image {rgb.shape} does not match the depth image {(h, w)}")
        rgb = np.ascontiguousarray(rgb[..., :3]).astype(np.uint8).reshape(-1, 3)
    z = depth.astype(np.float64) / depth_scale
    nan = ~np.isfinite(z)
    zero = ~nan & (z <= 0)
    far = ~nan & ~zero & (z > max_depth)
    z[nan | zero | far] = np.nan
    u = (np.arange(w) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(h) - intrinsics.cy) / intrinsics.fy
    xyz = np.empty((h, w, 3), dtype=np.float32)
    xyz[..., 0] = u[None, :] * z
    xyz[..., 1] = v[:, None] * z
    xyz[..., 2] = z
    failed = {"zero": int(zero.sum()), "nan": int(nan.sum()), f"beyond {max_depth:g} m": int(far.sum())}
    return DepthCloud(xyz.reshape(-1, 3), rgb, (h, w), failed)
