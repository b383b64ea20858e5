"""A plan in a few human-readable lines: what ``twingrasp assign`` prints and the demo's summary shows."""

from __future__ import annotations

from schemas.messages import GraspAssignment


def plan_lines(plan: GraspAssignment) -> list[str]:
    """Status, vehicles and timings; each chosen grasp; the constraint margins; the objective; the reasons."""
    head = f"plan #{plan.seq}: {plan.status.value}; vehicles {', '.join(plan.vehicles) or '-'}"
    if plan.missing:
        head += f"; missing {', '.join(plan.missing)}"
    head += f" ({plan.solver or 'no solver'} {plan.solve_seconds * 1e3:.1f} ms"
    if plan.reach_seconds:
        head += f", reach queries {plan.reach_seconds * 1e3:.0f} ms"
    lines = [head + f", total {plan.total_seconds * 1e3:.0f} ms)"]
    for a in plan.arms:
        p = a.T_world_grasp.position
        lines.append(
            f"  {a.vehicle}/{a.arm}: candidate {a.candidate_id} at {a.axial:.3f} m along the pipe, "
            f"grasp ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m world, load {a.load_share * 100:.0f}%, "
            f"manipulability {a.manipulability:.3f}, score {a.score:.2f}"
        )
    for m in plan.margins:
        lines.append(f"  margin {m.constraint}: {m.value:.3f} (limit {m.limit:.3f}, slack {m.slack:+.3f})")
    if plan.objective is not None:
        o = plan.objective
        lines.append(
            f"  objective {o.total:.4f} = quality {o.quality:.4f} + manipulability {o.manipulability:.4f} "
            f"{o.load_sharing:+.4f} load sharing {o.bending:+.4f} bending"
        )
    lines += [f"  why: {r}" for r in plan.reasons]
    return lines
