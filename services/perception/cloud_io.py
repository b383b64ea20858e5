"""Point clouds and CAD meshes from files, and pipe clouds to files (Open3D readers and writers).

Point clouds: PCD, PLY (without faces), XYZ, PTS. Meshes: STL, OBJ, OFF, GLB/GLTF and PLY with faces, sampled
to a cloud by Poisson-disk sampling (thesis section 3.3.2; Open3D's ``sample_points_poisson_disk``, the
sample elimination of Yuksel 2015), which spreads the points evenly over the surface.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.perception.errors import CloudFileError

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
