"""The demo's summary and picture, made from the messages the demo saw on the bus."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from schemas.messages import AssignmentStatus, PipeModel
from services.assignment.report import plan_lines

if TYPE_CHECKING:
    from services.app.demo import Watch
    from services.app.missions import Mission


def pipe_errors(
    pipe: PipeModel, centre: np.ndarray, axis: np.ndarray, length: float, radius: float
) -> dict[str, float]:
    """Fitted pipe against the true one: axis direction [deg], axis position [m], radius [m], ends [m]."""
    d = pipe.axis_direction.to_numpy()
    d = d / np.linalg.norm(d)
    a = axis / np.linalg.norm(axis)
    ang = float(np.degrees(np.arccos(min(1.0, abs(float(d @ a))))))
    p = pipe.axis_point.to_numpy()
    off = p - centre
    pos = float(np.linalg.norm(off - (off @ a) * a))  # distance of the fitted axis point from the true axis
    true_ends = [centre - a * length / 2, centre + a * length / 2]
    ends = [e.to_numpy() for e in pipe.ends]
    end_err = max(min(float(np.linalg.norm(e - t)) for t in true_ends) for e in ends)
    return {"axis_deg": ang, "axis_m": pos, "radius_m": abs(pipe.radius - radius), "ends_m": end_err}


def summary(
    mission: Mission,
    watch: Watch,
    outcome: str,
    seconds: float,
    recording: Path,
    png: Path | None,
    withdrawn_after: float | None,
) -> str:
    lines = [f"mission {mission.name}: {outcome} after {seconds:.1f} s (expected {mission.expect})"]
    truth = mission.tank_scenario().pipe
    shown = watch.shown_plan()
    c, pipe_cloud = watch.planned_on(shown)
    if c is not None and truth is not None:
        e = pipe_errors(
            c.pipe,
            np.asarray(truth.center, float),
            np.asarray(truth.axis, float),
            truth.length,
            truth.outer_diameter / 2,
        )
        lines.append(
            f"pipe: {c.pipe.shape.value}, radius {c.pipe.radius * 1e3:.1f} mm "
            f"(true {truth.outer_diameter * 500:.1f}), visible length {c.pipe.length:.3f} m "
            f"(true {truth.length:.3f}), fit residual {c.pipe.residual * 1e3:.2f} mm"
        )
        lines.append(
            f"  against ground truth: axis {e['axis_deg']:.2f} deg, axis position {e['axis_m'] * 1e3:.1f} mm, "
            f"radius {e['radius_m'] * 1e3:.1f} mm, ends {e['ends_m'] * 1e2:.1f} cm; {len(c.candidates)} candidates "
            f"in {c.seconds * 1e3:.0f} ms"
        )
    if pipe_cloud is not None:
        st = ", ".join(f"{s.name} {s.points_out}/{s.points_in} {s.seconds * 1e3:.0f} ms" for s in pipe_cloud.stages)
        lines.append(f"perception ({', '.join(pipe_cloud.sources)}): {st}")
    if shown is not None:
        lines += plan_lines(shown)
    if withdrawn_after is not None:
        withdrawn = next(p for _, p in watch.plans if p.status == AssignmentStatus.WITHDRAWN)
        lines.append(
            f"vehicle lost: plan withdrawn {withdrawn_after * 1e3:.0f} ms after {withdrawn.missing[0]} "
            f"vanished ({withdrawn.reasons[0]})"
        )
    for name, state in sorted((watch.final_states or watch.states).items()):
        lines.append(f"{name}: {state.phase.value} {state.detail}")
    lines.append(f"recording: {recording} (twingrasp info {recording})")
    if png is not None:
        lines.append(f"picture: {png}")
    return "\n".join(lines)


def draw_png(watch: Watch, path: Path) -> None:
    """Top (east-north) and side (east-down) views: pipe cloud, candidates, chosen grasps, hulls and arms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 6))
    views = (("top view (north up)", 1, 0, False), ("side view (down is down)", 1, 2, True))
    plan = watch.shown_plan()
    cands, pipe_cloud = watch.planned_on(plan)
    for ax, (title, i, j, invert) in zip(axes, views, strict=True):
        if pipe_cloud is not None:
            xyz = pipe_cloud.points.xyz()
            ax.scatter(xyz[:, i], xyz[:, j], s=0.5, c="goldenrod", label="pipe cloud")
        if cands is not None and cands.candidates:
            g = cands.arrays().grasp_xyz
            ax.scatter(g[:, i], g[:, j], s=4, c="grey", label="candidates")
        for v, st in sorted((watch.final_states or watch.states).items()):
            for cap in st.hull:
                a, b = cap.a.to_numpy(), cap.b.to_numpy()
                ax.plot([a[i], b[i]], [a[j], b[j]], lw=cap.radius * 80, alpha=0.25, solid_capstyle="round")
            for arm in st.arms:
                for cap in arm.links:
                    a, b = cap.a.to_numpy(), cap.b.to_numpy()
                    ax.plot([a[i], b[i]], [a[j], b[j]], "k-", lw=2)
            p = st.T_world_vehicle.position.to_numpy()
            ax.annotate(v, (p[i], p[j]))
        if plan is not None and plan.status == AssignmentStatus.OPTIMAL:
            for chosen in plan.arms:
                p = chosen.T_world_grasp.position.to_numpy()
                q = chosen.T_world_pregrasp.position.to_numpy()
                ax.plot([q[i], p[i]], [q[j], p[j]], "r-")
                ax.scatter([p[i]], [p[j]], s=60, c="red", marker="x")
        ax.set_title(title)
        ax.set_xlabel("east y [m]")
        ax.set_ylabel("north x [m]" if j == 0 else "down z [m]")
        ax.set_aspect("equal")
        if invert:
            ax.invert_yaxis()
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
