"""Point clouds and CAD meshes from files, and pipe clouds to files (Open3D readers and writers).

Point clouds: PCD, PLY (without faces), XYZ, PTS, in any frame and unit (:func:`load_scan`); depth images
(PNG, .npy) through :mod:`services.perception.rgbd`. Meshes: STL, OBJ, OFF, GLB/GLTF and PLY with faces, sampled
to a cloud by Poisson-disk sampling (thesis section 3.3.2; Open3D's ``sample_points_poisson_disk``, the
sample elimination of Yuksel 2015), which spreads the points evenly over the surface.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.perception.errors import CloudFileError
from services.perception.rgbd import DEPTH_SUFFIXES, Intrinsics, load_depth

CLOUD_SUFFIXES = {".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts"}
MESH_SUFFIXES = {".stl", ".obj", ".off", ".gltf", ".glb"}
DEFAULT_MESH_POINTS = 10_000  # the thesis' CAD clouds have 10000 points (figure 4.2)


def _colours(o3d_colours: object, n: int) -> np.ndarray | None:
    c = np.asarray(o3d_colours)
    if c.shape != (n, 3) or n == 0:
        return None
    return np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)


def sample_mesh(mesh: object, points: int = DEFAULT_MESH_POINTS, seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """Poisson-disk sample an Open3D TriangleMesh to (points, 3) float64 and optional uint8 colours."""
    import open3d as o3d

    o3d.utility.random.seed(seed)
    pcd = mesh.sample_points_poisson_disk(number_of_points=points)  # type: ignore[attr-defined]
    xyz = np.asarray(pcd.points, dtype=np.float64)
    return xyz, _colours(pcd.colors, xyz.shape[0]) if pcd.has_colors() else None


def load_cloud_file(path: str | Path, mesh_points: int = DEFAULT_MESH_POINTS) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 xyz in the file's frame and units, and (N, 3) uint8 colours or None.

    NaN points of an organised PCD are kept (the pipeline drops them and counts them). Meshes are sampled to
    ``mesh_points`` points. Raises CloudFileError for a missing, unreadable or empty file."""
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise CloudFileError(f"no such file: {p}")
    suffix = p.suffix.lower()
    if is_mesh_file(p):
        mesh = o3d.io.read_triangle_mesh(p)
        if len(mesh.triangles) == 0:
            raise CloudFileError(f"{p} holds no triangles (read as a mesh from its {suffix} suffix)")
        return sample_mesh(mesh, mesh_points)
    if suffix not in CLOUD_SUFFIXES | {".ply"}:
        raise CloudFileError(
            f"{p}: unknown suffix {suffix!r}; clouds: {sorted(CLOUD_SUFFIXES | {'.ply'})}, "
            f"meshes: {sorted(MESH_SUFFIXES | {'.ply'})}"
        )
    pcd = o3d.io.read_point_cloud(p, remove_nan_points=False, remove_infinite_points=False)
    xyz = np.asarray(pcd.points, dtype=np.float64)
    if xyz.shape[0] == 0:
        raise CloudFileError(f"{p} holds no points (or Open3D cannot parse it)")
    return xyz, _colours(pcd.colors, xyz.shape[0]) if pcd.has_colors() else None


def is_mesh_file(path: str | Path) -> bool:
    """Whether ``path`` is read as a mesh (by suffix; a PLY only if its header declares faces)."""
    p = Path(path)
    suffix = p.suffix.lower()
    return suffix in MESH_SUFFIXES or (suffix == ".ply" and p.is_file() and _ply_has_faces(p))


def _ply_has_faces(path: Path) -> bool:
    """Whether a PLY header declares a non-empty face element."""
    with path.open("rb") as f:
        for _ in range(64):
            line = f.readline().decode("ascii", errors="replace").strip()
            if line.startswith("element face"):
                return int(line.split()[-1]) > 0
            if line == "end_header" or not line:
                break
    return False


def save_cloud_file(path: str | Path, xyz: np.ndarray, rgb: np.ndarray | None = None) -> None:
    """Write (N, 3) points and optional (N, 3) uint8 colours (PCD binary or PLY, by suffix)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64).reshape(-1, 3)))
    if rgb is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(rgb, dtype=np.float64).reshape(-1, 3) / 255.0)
    if not o3d.io.write_point_cloud(Path(path), pcd):
        raise CloudFileError(f"Open3D could not write {path}")


@dataclass(frozen=True)
class Scan:
    """A cloud read from a file, with what is known of its frame."""

    xyz: np.ndarray  # (N, 3) float [m]
    rgb: np.ndarray | None  # (N, 3) uint8
    sensor_frame: bool  # the sensor sits at the origin (a camera frame), so ranges and rays are known
    notes: tuple[str, ...]  # what was done on reading (dropped pixels, unit scaling, the frame decision)
    organised: tuple[int, int] | None = None  # (H, W): the rows are an image of that size, row-major (a PCD's)


_ON_GRID = 0.05  # a ray is on the pixel lattice when within this share of a pixel of its node
_ON_GRID_SHARE = 0.98  # ... and the cloud is a camera's image when this share of its rays are
_MAX_PADDING = 16.0  # the rebuilt image may hold at most this many pixels per point ...
_MAX_PIXELS = 20_000_000  # ... and at most this many


def _lattice(t: np.ndarray) -> np.ndarray | None:
    """The node index of each value when ``t`` (N,) lie on an evenly spaced lattice, else None: the pitch is
    the median step between neighbouring distinct values, which in a camera's image are neighbouring pixels
    (steps under 1e-4 of the values' span are the coordinates' rounding, not the lattice's: a camera of up to
    several thousand pixels a side has a pitch above that)."""
    distinct = np.unique(t.astype(np.float64))
    if distinct.size < 3:
        return None
    steps = np.diff(distinct)
    steps = steps[steps > 1e-4 * (distinct[-1] - distinct[0])]
    pitch = float(np.median(steps)) if steps.size else 0.0
    if not pitch > 0:
        return None
    node = np.rint((t - distinct[0]) / pitch)
    on = np.abs(t - distinct[0] - node * pitch) <= _ON_GRID * pitch
    return node.astype(np.int64) if on.mean() >= _ON_GRID_SHARE else None


def camera_image(xyz: np.ndarray) -> tuple[tuple[int, int], np.ndarray] | None:
    """An unorganised cloud in its camera's frame laid out as the image it came from: ((H, W), the flat pixel
    index of each point), when its rays x/z and y/z fall on one pixel lattice (a depth image's or a matcher's
    points whose holes were dropped). None for a cloud whose rays do not (a lidar, a fused or resampled
    cloud), with points on both sides of z = 0 or not finite, two points on one pixel, or an image far larger
    than the points (more than 16 pixels a point, or 20 million)."""
    z = xyz[:, 2].astype(np.float64)
    if xyz.shape[0] < 100 or not (np.isfinite(xyz).all() and ((z > 0).all() or (z < 0).all())):
        return None  # a camera looks along +z (or -z, as some exporters write): every point on one side
    u, v = xyz[:, 0] / z, xyz[:, 1] / z
    c, r = _lattice(u), _lattice(v)
    if c is None or r is None:
        return None
    w, h = int(c.max()) + 1, int(r.max()) + 1
    if w < 2 or h < 2 or w * h > min(_MAX_PADDING * xyz.shape[0], _MAX_PIXELS):
        return None
    pixel = r * w + c
    if np.unique(pixel).size != pixel.size:
        return None
    return (h, w), pixel


def pcd_image_size(path: str | Path) -> tuple[int, int] | None:
    """(HEIGHT, WIDTH) of an organised PCD (HEIGHT > 1), from its header; None for an unorganised one or a file
    whose header does not say."""
    size: dict[str, int] = {}
    with open(path, "rb") as f:
        for _ in range(32):  # a PCD header is about a dozen lines; DATA ends it
            words = f.readline().split()
            if not words or words[0].startswith(b"#"):
                continue
            key = words[0].upper()
            if key in (b"WIDTH", b"HEIGHT") and len(words) == 2 and words[1].isdigit():
                size[key.decode()] = int(words[1])
            if key == b"DATA":
                break
    h, w = size.get("HEIGHT", 0), size.get("WIDTH", 0)
    return (h, w) if h > 1 and w > 1 else None


def load_scan(
    path: str | Path, *, intrinsics: Intrinsics | None = None, depth_scale: float = 1000.0,
    rgb_path: str | Path | None = None, frame: str = "auto", scale: float = 1.0, max_range: float = 8.0,
    mesh_points: int = DEFAULT_MESH_POINTS,
) -> Scan:  # fmt: skip
    """Any input file: a depth image (PNG or .npy dict, with ``intrinsics``; a camera frame), a mesh (no
    sensor), or a PCD/PLY/XYZ cloud in any frame, its coordinates multiplied by ``scale`` (0.001 for a cloud
    in millimetres). ``frame``: 'sensor', 'map' or 'auto' -- a cloud is taken to be in a sensor frame when
    at least half its finite points lie within 0.05-``max_range`` m of the origin, else in a map frame
    (no range window; the working volume comes from the data)."""
    p = Path(path)
    if frame not in ("auto", "sensor", "map"):
        raise CloudFileError(f"frame must be auto, sensor or map, got {frame!r}")
    if not scale > 0:
        raise CloudFileError(f"scale must be positive, got {scale}")
    notes: list[str] = []
    if p.suffix.lower() in DEPTH_SUFFIXES:
        d = load_depth(p, intrinsics, depth_scale, rgb_path, max_depth=max_range)
        failed = ", ".join(f"{n} {why}" for why, n in d.failed.items() if n)
        dropped = f"dropped {failed}" if failed else "no pixel failed"
        notes.append(f"depth image {d.shape[1]}x{d.shape[0]}: {dropped}")
        return Scan(d.xyz, d.rgb, frame != "map", tuple(notes), d.shape)
    if rgb_path is not None:
        raise CloudFileError("--rgb goes with a depth image (PNG); a cloud file carries its own colours")
    xyz, rgb = load_cloud_file(p, mesh_points)
    image = pcd_image_size(p) if p.suffix.lower() == ".pcd" else None
    organised = image if image is not None and image[0] * image[1] == xyz.shape[0] else None
    if organised is not None:
        notes.append(f"organised {organised[1]}x{organised[0]}")
    if scale != 1.0:
        xyz = xyz * scale
        notes.append(f"coordinates scaled by {scale:g}")
    if is_mesh_file(p):
        return Scan(xyz, rgb, frame == "sensor", (*notes, "a mesh: no sensor at its origin"))
    if frame != "auto":
        sensor = frame == "sensor"
        notes.append(f"{frame} frame (as given)")
    else:
        with np.errstate(invalid="ignore"):
            r = np.sqrt((xyz.astype(np.float64) ** 2).sum(axis=1))
        finite = np.isfinite(r)
        share = float(((r >= 0.05) & (r <= max_range)).sum() / max(int(finite.sum()), 1))
        sensor = share >= 0.5
        why = f"{100 * share:.0f}% of the points lie within 0.05-{max_range:g} m of the origin"
        notes.append(f"{'sensor' if sensor else 'map'} frame ({why}; --frame sets it)")
    if sensor and organised is None and (laid := camera_image(xyz)) is not None:
        (h, w), pixel = laid
        xyz, rgb = _as_image(xyz, rgb, pixel, h * w)
        organised = (h, w)
        notes.append(f"unorganised, its rays on one camera's pixel grid: laid out as that {w}x{h} image")
    return Scan(xyz, rgb, sensor, tuple(notes), organised)


def _as_image(
    xyz: np.ndarray, rgb: np.ndarray | None, pixel: np.ndarray, size: int
) -> tuple[np.ndarray, np.ndarray | None]:
    """The points at their flat ``pixel`` indices of an image of ``size`` pixels, NaN (and black) elsewhere."""
    out = np.full((size, 3), np.nan, dtype=xyz.dtype)
    out[pixel] = xyz
    if rgb is None:
        return out, None
    colours = np.zeros((size, 3), dtype=rgb.dtype)
    colours[pixel] = rgb
    return out, colours
