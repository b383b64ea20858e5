"""``twingrasp simulate SCENARIO --out FRAME.pcd``: render one frame of the simulated tank camera to a file.

The PCD keeps the organised order: width*height points row-major, NaN for pixels without a point, and its
header says WIDTH/HEIGHT of the image (``--drop-nan`` writes only valid points, unorganised). Colours are the
packed ``rgb`` field. ``--labels`` writes the ground-truth labels as an (H, W) int32 .npy (values of
``agents.scene.Label``; with ``--drop-nan`` a flat (N,) array matching the written points).

``--camera fast`` (the default, and what the demo uses) is the raycast with the parametric noise model of
``agents.camera``; ``--camera stereo`` renders the left and right images of a 0.12 m stereo rig and matches them
with OpenCV's StereoSGBM (``agents.stereo``): stereo's own holes, fattened edges and quantised depth, several
times slower (benchmarks/RESULTS.md). The points are in the left camera's frame. ``--range R`` moves the pipe
(and what hangs with it) along the line of sight to R metres from the camera (``agents.scene.scenario_at_range``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from agents.sim_names import CAMERA_MODELS, RESOLUTIONS, SCENARIO_NAMES

if TYPE_CHECKING:  # the module is loaded for --help too: numpy only when it runs
    import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Render one frame of a simulated tank scenario as an organised PCD."
    parser.add_argument("scenario", choices=sorted(SCENARIO_NAMES), help="scenario preset")
    parser.add_argument("--out", type=Path, required=True, metavar="FRAME.pcd", help="output point cloud")
    parser.add_argument("--labels", type=Path, default=None, metavar="LABELS.npy", help="ground-truth labels")
    parser.add_argument("--resolution", choices=sorted(RESOLUTIONS), default="640x480")
    parser.add_argument("--seed", type=int, default=0, help="noise seed [0]")
    parser.add_argument(
        "--camera", choices=list(CAMERA_MODELS), default="fast", help="camera model: noise model or stereo [fast]"
    )
    parser.add_argument(
        "--range", type=float, default=None, metavar="R", help="move the pipe along the line of sight to R m"
    )
    parser.add_argument(
        "--frame", choices=["camera", "world"], default="camera", help="frame of the written points [camera]"
    )
    parser.add_argument("--drop-nan", action="store_true", help="write valid points only (unorganised)")


def write_pcd(path: Path, xyz: np.ndarray, rgb: np.ndarray, width: int, height: int) -> None:
    """Binary PCD v0.7 with x y z float32 and rgb packed into a float field (the PCL convention)."""
    import numpy as np

    n = xyz.shape[0]
    rec = np.zeros(n, dtype=[("xyz", "<f4", 3), ("rgb", "<u4")])
    rec["xyz"] = xyz
    c = rgb.astype(np.uint32)
    rec["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\n"
        f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\nDATA binary\n"
    )
    with path.open("wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.camera import render_scenario
    from agents.scene import SCENARIOS, scenario_at_range

    try:
        scenario = SCENARIOS[args.scenario] if args.range is None else scenario_at_range(args.scenario, args.range)
    except ValueError as exc:
        print(f"twingrasp simulate: --range: {exc}", file=sys.stderr)
        return 2
    frame = render_scenario(scenario, args.resolution, seed=args.seed, camera=args.camera)
    h, w = frame.label.shape
    xyz = frame.xyz.reshape(-1, 3).astype(np.float64)
    if args.frame == "world":
        T = frame.T_world_camera
        xyz = xyz @ T[:3, :3].T + T[:3, 3]
    rgb = frame.rgb.reshape(-1, 3)
    labels = frame.label
    if args.drop_nan:
        keep = frame.valid.reshape(-1)
        xyz, rgb, labels = xyz[keep], rgb[keep], labels.reshape(-1)[keep]
        w, h = int(keep.sum()), 1
    try:
        write_pcd(args.out, xyz.astype(np.float32), rgb, w, h)
        if args.labels is not None:
            np.save(args.labels, labels.astype(np.int32))
    except OSError as exc:
        print(f"twingrasp simulate: cannot write output: {exc}", file=sys.stderr)
        return 2
    valid = int(frame.valid.sum())
    pipe = int((frame.label == 1).sum())
    print(
        f"{scenario.name} ({args.camera} camera): {frame.label.size} pixels, {valid} with a point, "
        f"{pipe} on the pipe; wrote {args.out} "
        f"({args.frame} frame, {'NaN dropped' if args.drop_nan else 'organised, NaN kept'})"
    )
    if frame.stereo_baseline is not None and args.frame == "camera":
        print(
            f"stereo depth on a {frame.stereo_baseline:g} m baseline: give --stereo-baseline "
            f"{frame.stereo_baseline:g} to perceive and plan"
        )
    return 0
