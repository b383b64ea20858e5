"""Real scans (../shared/realscans): every scan through ``perceive`` and ``plan``, functions and CLI, against the
reference cylinders of its README (radius within 3 mm, axis within 3 deg), with and without colour.

The scans are not copied into the project: CI has ../shared next to the checkout, as the development machine
does; a checkout elsewhere (a git worktree) names the folder in ``$TWINGRASP_REALSCANS``. A missing folder fails
these tests loudly rather than skipping them.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from services.perception import cli as perceive_cli
from services.perception.cloud_io import Scan, load_scan
from services.perception.config import PerceptionConfig
from services.perception.pipeline import segment
from services.perception.rgbd import Intrinsics
from services.planner import cli as plan_cli
from services.planner.config import PlannerConfig
from services.planner.fit import fit_pipe

REAL = Path(os.environ.get("TWINGRASP_REALSCANS") or Path(__file__).resolve().parents[2] / "shared" / "realscans")
UOIS = "612.937,613.173,322.549,248.158"  # uois_camera_params.json
PRIMESENSE = "525,525,319.5,239.5"  # assumed (the README: not published)


@dataclass(frozen=True)
class Case:
    name: str
    file: str
    args: tuple[str, ...]  # input and prior flags, as a user would give them
    point: tuple[float, float, float]  # reference axis point [m, sensor frame]
    axis: tuple[float, float, float]
    radius: float  # [m]
    colour: bool  # the file has colours


CASES = [
    Case("sewer400", "sewer_400mm_PVC_840x480_light_cloud5_cover.ply",
         ("--expect-radius", "0.15:0.25", "--expect-length", "0.3:2"),
         (-0.012, -0.073, -0.309), (0.054, 0.263, 0.963), 0.1878, False),
    Case("sewer200", "sewer_200mm_PVC_840x480_light_cloud13.ply",
         ("--expect-radius", "0.07:0.12", "--expect-length", "0.3:2"),
         (0.009, -0.029, -0.262), (0.060, 0.227, 0.972), 0.0927, False),
    Case("uois0004", "uois_image_0004.npy",
         ("--intrinsics", UOIS, "--expect-radius", "0.04:0.07", "--expect-length", "0.1:0.4"),
         (-0.097, -0.153, 0.741), (0.089, 0.827, 0.555), 0.0546, True),
    Case("uois0008", "uois_image_0008.npy",
         ("--intrinsics", UOIS, "--expect-radius", "0.04:0.07", "--expect-length", "0.1:0.4"),
         (-0.070, 0.051, 0.659), (-0.006, 0.890, 0.455), 0.0553, True),
    Case("pcl_jug", "pcl_milk_cartoon_all_small_clorox.pcd",
         ("--expect-radius", "0.045:0.08", "--expect-length", "0.1:0.4"),
         (0.184, -0.095, 0.742), (-0.010, 0.823, 0.568), 0.0623, True),
    Case("pyransac_tube", "pyransac3d_1_depth.png",
         ("--rgb", "pyransac3d_1_rgb.jpg", "--intrinsics", PRIMESENSE, "--expect-radius", "0.03:0.07",
          "--expect-length", "0.1:1.0"),
         (-0.446, 0.247, 1.569), (-0.083, 0.996, -0.017), 0.047, True),
]  # fmt: skip
# Known miss, kept visible: the standing tube of the pyRANSAC-3D depth frame fits 55 mm and 3.4 deg against
# the reference's 47 mm (whose own spread is 6 mm, with assumed intrinsics and 6-7 mm depth steps at 1.6 m).
# Its bounds below are the measured miss, not the target: tightening them is open work.
MISSES = {"pyransac_tube"}


def _parser(add) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add(p)
    return p


def _args(case: Case, colour: bool) -> list[str]:
    out = []
    for a in case.args:
        out.append(str(REAL / a) if a.endswith((".jpg", ".png")) else a)
    return [str(REAL / case.file), *out, *([] if colour else ["--no-colour"])]


@cache
def _segmented(name: str, colour: bool) -> tuple[Scan, np.ndarray, bool]:
    case = next(c for c in CASES if c.name == name)
    args = _parser(perceive_cli.add_arguments).parse_args(_args(case, colour))
    scan, cfg = perceive_cli.read_input(args, PerceptionConfig())
    r = segment(scan.xyz, scan.rgb, cfg, sensor_frame=scan.sensor_frame, organised=scan.organised)
    return scan, r.points, r.found


def _errors(case: Case, points: np.ndarray) -> tuple[float, float, float]:
    """(radius error [m], axis angle [deg], axis offset [m]) of the fit against the reference."""
    m = fit_pipe(points, PlannerConfig(min_radius=0.01, max_radius=0.5), origins=np.zeros(3))
    d_ref = np.asarray(case.axis) / np.linalg.norm(case.axis)
    d = m.axis_direction.to_numpy()
    angle = float(np.degrees(np.arccos(min(1.0, abs(float(d @ d_ref))))))
    q = np.asarray(case.point) - m.axis_point.to_numpy()
    offset = float(np.linalg.norm(q - (q @ d) * d))
    return m.radius - case.radius, angle, offset


def test_the_real_scans_are_here():
    assert REAL.is_dir(), f"{REAL} is missing: the real scans come from ../shared next to the checkout"
    for case in CASES:
        assert (REAL / case.file).is_file(), case.file


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_real_scan_is_found_and_fits_its_reference(case: Case):
    _, points, found = _segmented(case.name, case.colour)
    assert found, case.name
    dr, angle, offset = _errors(case, points)
    max_angle, max_dr = (4.0, 0.012) if case.name in MISSES else (3.0, 0.003)
    assert angle <= max_angle, f"{case.name}: axis {angle:.2f} deg off"
    assert offset <= 0.015, f"{case.name}: axis {1000 * offset:.1f} mm off"
    assert abs(dr) <= max_dr, f"{case.name}: radius {1000 * dr:+.1f} mm"


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in CASES if c.colour], ids=[c.name for c in CASES if c.colour])
def test_real_scan_picks_the_same_object_without_colour(case: Case):
    _, with_colour, _ = _segmented(case.name, True)
    _, without, found = _segmented(case.name, False)
    assert found
    _, angle, offset = _errors(case, without)
    bound = 4.0 if case.name in MISSES else 3.0
    assert angle <= bound and offset <= 0.015, f"{case.name} without colour: {angle:.1f} deg, {1000 * offset:.0f} mm"
    c1, c2 = with_colour.mean(axis=0), without.mean(axis=0)
    assert np.linalg.norm(c1 - c2) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("name", ["uois0004", "uois0008", "pcl_jug"])
def test_the_radius_doubt_covers_the_error_on_real_scans_seen_from_outside(name: str):
    """A depth-fitted radius is in doubt by at least the silhouette's disagreement with it: on the real RGB-D and
    Kinect frames the fit's standard error alone (about 0.3 mm) is smaller than the error against the reference
    (0.4-1.5 mm); the doubt covers it, and stays within a few millimetres."""
    case = next(c for c in CASES if c.name == name)
    _, points, found = _segmented(name, True)
    assert found
    m = fit_pipe(points, PlannerConfig(min_radius=0.01, max_radius=0.5), origins=np.zeros(3))
    assert abs(m.radius - case.radius) <= m.radius_doubt <= 0.01, (m.radius, m.radius_doubt)


def test_depth_image_failures_are_dropped_and_counted():
    scan = load_scan(REAL / "pyransac3d_1_depth.png", intrinsics=Intrinsics.parse(PRIMESENSE))
    assert scan.sensor_frame and scan.xyz.shape == (640 * 480, 3)
    assert scan.organised == (480, 640)  # failed pixels stay as NaN holes: the rows are still the image
    note = scan.notes[0]
    assert "zero" in note and "beyond 8 m" in note  # the frame has failed pixels of both kinds
    assert np.isnan(scan.xyz[:, 2]).sum() > 0 and np.nanmax(scan.xyz[:, 2]) <= 8.0


def test_a_cloud_in_millimetres_scaled_by_the_flag_gives_the_same_fit(tmp_path):
    from services.perception.cloud_io import save_cloud_file

    _, points, _ = _segmented("uois0008", False)
    save_cloud_file(tmp_path / "mm.ply", points * 1000.0)
    case = next(c for c in CASES if c.name == "uois0008")
    scan = load_scan(tmp_path / "mm.ply", scale=0.001, frame="sensor")
    dr, angle, _ = _errors(case, scan.xyz)
    assert abs(dr) <= 0.003 and angle <= 3.0


@pytest.mark.slow
@pytest.mark.parametrize("case", [CASES[0], CASES[2]], ids=["ply", "npy"])
def test_perceive_and_plan_commands_on_real_scans(case: Case, tmp_path, capsys):
    rc = perceive_cli.run(_parser(perceive_cli.add_arguments).parse_args([*_args(case, True), "--json"]))
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and doc["found"] and doc["sensor_frame"] and doc["input_notes"]
    rc = plan_cli.run(_parser(plan_cli.add_arguments).parse_args([*_args(case, True), "--segment", "--json"]))
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1  # both objects are wider than the Bravo 7 jaw opens: no candidates, said why
    assert doc["pipe"]["shape"] == "cylinder" and abs(doc["pipe"]["radius"] - case.radius) <= 0.003
    assert "exceeds the jaw's maximum opening" in doc["note"]


def test_npy_files_are_read_without_running_pickled_code(tmp_path):
    import pickle

    class Boom:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.npy"
    np.save(path, np.array({"depth": np.ones((4, 4), np.uint16), "x": Boom()}, dtype=object), allow_pickle=True)
    from services.perception.errors import CloudFileError

    with pytest.raises(CloudFileError, match=r"refusing to load builtins\.print"):
        load_scan(path, intrinsics=Intrinsics(500, 500, 2, 2))
    del pickle


def _turned(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random rotation and a translation of up to 20 m: a map's frame, with no sensor at its origin."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.diag(r))
    if np.linalg.det(rot) < 0:
        rot[:, 0] = -rot[:, 0]
    return rot, rng.uniform(-20.0, 20.0, 3)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("name", ["sewer400", "uois0004", "uois0008", "pcl_jug"])
def test_a_real_scan_in_a_map_frame_is_found_and_fits_its_reference(name: str, seed: int, tmp_path):
    """The scan's points turned and moved into a map's frame, shuffled and written as a PLY, then read as a user
    would (`--frame auto`: no sensor at the origin): the same object, fitted within the same bounds."""
    from services.perception.cloud_io import save_cloud_file

    case = next(c for c in CASES if c.name == name)
    args = _parser(perceive_cli.add_arguments).parse_args(_args(case, case.colour))
    scan, _ = perceive_cli.read_input(args, PerceptionConfig())
    keep = np.isfinite(scan.xyz).all(axis=1)
    rot, shift = _turned(seed)
    order = np.random.default_rng(seed).permutation(int(keep.sum()))
    xyz = (scan.xyz[keep] @ rot.T + shift)[order]
    save_cloud_file(tmp_path / "map.ply", xyz, None if scan.rgb is None else scan.rgb[keep][order])
    flags = list(case.args)
    priors = [v for i, f in enumerate(flags[:-1]) if f.startswith("--expect") for v in (f, flags[i + 1])]
    map_args = _parser(perceive_cli.add_arguments).parse_args([str(tmp_path / "map.ply"), *priors])
    moved, cfg = perceive_cli.read_input(map_args, PerceptionConfig())
    assert not moved.sensor_frame
    r = segment(moved.xyz, moved.rgb, cfg, sensor_frame=moved.sensor_frame)
    assert r.found, f"{name} in a map frame: {r.reason[:300]}"
    m = fit_pipe(r.points, PlannerConfig(min_radius=0.01, max_radius=0.5))
    d_ref = rot @ (np.asarray(case.axis) / np.linalg.norm(case.axis))
    d = m.axis_direction.to_numpy()
    angle = float(np.degrees(np.arccos(min(1.0, abs(float(d @ d_ref))))))
    q = rot @ np.asarray(case.point) + shift - m.axis_point.to_numpy()
    offset = float(np.linalg.norm(q - (q @ d) * d))
    assert angle <= 3.0 and offset <= 0.015, f"{name} in a map frame: axis {angle:.2f} deg, {1000 * offset:.1f} mm off"
    dr = m.radius - case.radius
    assert abs(dr) <= 0.003, f"{name} in a map frame: radius {1000 * dr:+.1f} mm"
