"""``twingrasp plan CLOUD_FILE``: fit the pipe and list its grasp candidates, from a point-cloud file.

Without ``--segment`` the file holds the pipe's points already (NaN rows are dropped). With ``--segment``
the perception stages run first (planes, clustering, the cylinder of the expected size; colour as a prior
when the file has it), so the file may be a whole scan: a cloud in any frame, or a depth image with
``--intrinsics``. In a sensor frame (decided from the ranges, or ``--frame sensor``) the viewpoint defaults to
the sensor origin and the fit is made along its rays.

Exit codes: 0 candidates planned, 1 no pipe or no candidates (the reason is printed), 2 bad input
(unreadable file or config, malformed cloud).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the module is loaded for --help too: numpy and the schemas only when it runs
    from schemas.geometry import Vector3
    from schemas.messages import GraspCandidates


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Fit a pipe to a point cloud file and generate 6-DoF grasp candidates on it."
    parser.add_argument("cloud", type=Path, metavar="CLOUD_FILE", help="point cloud (PCD/PLY/XYZ), metres")
    parser.add_argument("--segment", action="store_true", help="run the perception stages first")
    parser.add_argument("--method", choices=("fit", "pca"), default="fit", help="cylinder fit or thesis PCA")
    parser.add_argument("--planner-config", type=Path, default=None, help="planner config (.toml or .json)")
    parser.add_argument("--perception-config", type=Path, default=None, help="perception config for --segment")
    parser.add_argument(
        "--viewpoint",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="camera position in the cloud's frame; centres the reachable side (default: the sensor origin "
        "with --segment, else the config's 'up')",
    )
    parser.add_argument("--frame-id", default="cloud", help="frame name written into the result [cloud]")
    parser.add_argument("--json", action="store_true", help="print the result as JSON instead of a summary")
    from services.perception.cli import add_input_arguments

    add_input_arguments(parser)


def _vec(v: Vector3) -> list[float]:
    return [v.x, v.y, v.z]


def result_document(result: GraspCandidates) -> dict[str, Any]:
    """The JSON document of a plan: the pipe, the candidates (positions in metres, cloud frame), the note."""
    from schemas.candidates import SCORE_NAMES

    pipe = result.pipe.model_dump(mode="json")
    for key in ("axis_point", "axis_direction", "center_of_mass"):
        pipe[key] = _vec(getattr(result.pipe, key))
    pipe["ends"] = [_vec(e) for e in result.pipe.ends]
    a = result.arrays()
    approach, closing = a.approach().tolist(), a.closing().tolist()
    candidates = [
        {
            "id": int(a.ids[i]),
            "position": a.grasp_xyz[i].tolist(),
            "orientation_xyzw": a.grasp_q_xyzw[i].tolist(),
            "approach": approach[i],
            "closing": closing[i],
            "pregrasp_position": a.pregrasp_xyz[i].tolist(),
            "axial": float(a.axial[i]),
            "angle": float(a.angle[i]),
            "width": float(a.width[i]),
            "score": float(a.total[i]),
            "scores": {n: float(getattr(a, n)[i]) for n in SCORE_NAMES},
        }
        for i in range(len(a))
    ]
    return {
        "frame_id": result.frame_id,
        "pipe": pipe,
        "candidates": candidates,
        "note": result.note,
        "seconds": result.seconds,
    }


def _summary(result: GraspCandidates, segment_line: str) -> str:
    import numpy as np

    p = result.pipe
    lines = [segment_line] if segment_line else []
    lines.append(
        f"shape {p.shape.value} ({p.method}): radius {1000 * p.radius:.1f} mm"
        + (f" (doubt {1000 * p.radius_doubt:.1f} mm)" if p.radius_doubt > 0 else "")
        + f", length {p.length:.3f} m, "
        f"residual {1000 * p.residual:.2f} mm, inliers {100 * p.inlier_ratio:.0f}% of {p.point_count}, "
        f"visible arc {np.degrees(p.visible_arc):.0f} deg"
    )
    a, d = p.axis_point.to_numpy(), p.axis_direction.to_numpy()
    lines.append(f"axis through ({a[0]:.3f}, {a[1]:.3f}, {a[2]:.3f}) along ({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f})")
    if p.note:
        lines.append(f"note: {p.note}")
    if result.candidates:
        c = result.arrays()
        if result.note:
            lines.append(f"warning: {result.note}")
        lines.append(f"{len(c)} candidates in {1000 * result.seconds:.1f} ms; best:")
        for i in np.argsort(-c.total, kind="stable")[:5]:
            x = c.grasp_xyz[i]
            lines.append(
                f"  id {int(c.ids[i]):6d}  axial {c.axial[i]:6.3f} m  angle {np.degrees(c.angle[i]):6.1f} deg  "
                f"at ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f})  score {c.total[i]:.2f}"
            )
    else:
        lines.append(result.note or "no candidates")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from services.planner.config import PlannerConfig
    from services.planner.errors import PlannerError
    from services.planner.planning import plan

    try:
        config = PlannerConfig.load(args.planner_config) if args.planner_config else PlannerConfig()
    except PlannerError as exc:
        print(f"twingrasp plan: {exc}", file=sys.stderr)
        return 2
    from services.perception.errors import PerceptionError

    viewpoint = np.asarray(args.viewpoint, dtype=float) if args.viewpoint is not None else None
    segment_doc: dict[str, Any] | None = None
    segment_line = ""
    try:
        from services.perception.cli import read_input
        from services.perception.config import PerceptionConfig, load_config

        pcfg = load_config(args.perception_config) if args.perception_config else PerceptionConfig()
        scan, pcfg = read_input(args, pcfg)
        xyz, rgb = scan.xyz, scan.rgb
        if args.segment:  # the object's priors (--expect-radius/--expect-length, perception config) hold for the fit
            config = config.model_copy(update={"expect_radius": pcfg.prior.radius, "expect_length": pcfg.prior.length})
            from services.perception.pipeline import segment

            seg = segment(
                xyz, rgb, pcfg, sensor_frame=scan.sensor_frame, organised=scan.organised,
                stereo_baseline=args.stereo_baseline,
            )  # fmt: skip
            segment_doc = {
                "found": seg.found,
                "reason": seg.reason,
                "points_in": int(xyz.shape[0]),
                "pipe_points": int(seg.points.shape[0]),
                "has_colour": rgb is not None,
                "colour_used": rgb is not None and pcfg.colour.mode != "none",
                "sensor_frame": scan.sensor_frame,
                "input_notes": list(scan.notes),
                "stages": [s.model_dump() for s in seg.stages],
            }
            segment_line = (
                f"segmented {seg.points.shape[0]} pipe points of {xyz.shape[0]} "
                f"({'with' if segment_doc['colour_used'] else 'without'} colour)"
            )
            if not seg.found:
                if args.json:
                    print(json.dumps({"segment": segment_doc, "pipe": None, "candidates": []}, indent=2))
                else:
                    print(f"{segment_line}\nno pipe: {seg.reason}")
                return 1
            xyz = seg.points
        if viewpoint is None and scan.sensor_frame and (args.segment or args.frame == "sensor"):
            viewpoint = np.zeros(3)
        origins = np.zeros(3) if scan.sensor_frame and (args.segment or args.frame == "sensor") else None
        if args.stereo_baseline is not None and origins is None:
            raise PerceptionError(
                "--stereo-baseline needs the cloud in its camera's frame (--segment or --frame sensor)"
            )
        result = plan(
            xyz, config, method=args.method, frame_id=args.frame_id, viewpoint=viewpoint, origins=origins,
            baselines=args.stereo_baseline,
        )  # fmt: skip
    except (PerceptionError, PlannerError) as exc:
        print(f"twingrasp plan: {exc}", file=sys.stderr)
        return 2
    if args.json:
        doc = result_document(result)
        if segment_doc is not None:
            doc["segment"] = segment_doc
        print(json.dumps(doc, indent=2))
    else:
        print(_summary(result, segment_line))
    return 0 if result.candidates else 1


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m services.planner.cli``); the lead's ``twingrasp plan`` calls ``run``."""
    parser = argparse.ArgumentParser(prog="twingrasp plan")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
