"""The campaign's outputs: ``campaign.json``, ``campaign.md`` and ``failures.png``."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

OUTCOMES = ("grasped", "infeasible", "failed")


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % for the default z); (0, 1) when n is 0."""
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _finite(x: Any) -> Any:
    """JSON has no NaN or infinity: such floats become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def mission_record(run: Any) -> dict[str, Any]:
    """One entry of campaign.json's ``missions`` (run: runner.MissionRun)."""
    pipe = run.truth.pipe.as_json() if run.truth.pipe is not None else None
    return _finite({
        "index": run.index,
        "seed": run.seed,
        "params": run.params,
        "truth": {"pipe": pipe, "feasible": run.verdict.feasible, "reason": run.verdict.reason},
        "outcome": run.outcome,
        "reason": run.reason,
        "cause": run.cause,
        "failures": list(run.kinds),
        "seconds": {k: round(v, 4) for k, v in run.seconds.items()},
        "accuracy": run.accuracy,
        "arms": run.arms,
    })  # fmt: skip


def summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    counts = Counter(r["outcome"] for r in records)
    feasible = [r for r in records if r["truth"]["feasible"]]
    grasped = sum(1 for r in feasible if r["outcome"] == "grasped")
    lo, hi = wilson(grasped, len(feasible))
    attempted_infeasible = sum(1 for r in records if not r["truth"]["feasible"] and r["arms"])
    secs = [r["seconds"]["total"] for r in records]
    return {
        "missions": len(records),
        "outcomes": {o: counts.get(o, 0) for o in OUTCOMES},
        "feasible": len(feasible),
        "grasped_of_feasible": grasped,
        "success_rate": grasped / len(feasible) if feasible else None,
        "wilson95": [lo, hi],
        "attempted_on_infeasible": attempted_infeasible,
        "failures_by_kind": dict(Counter(k for r in records if r["outcome"] == "failed" for k in set(r["failures"]))),
        "failures_by_cause": dict(Counter(r["cause"] for r in records if r["outcome"] == "failed")),
        "median_seconds_per_mission": float(np.median(secs)) if secs else None,
    }


def write_json(path: Path, header: dict[str, Any], records: list[dict[str, Any]], bus: list[dict[str, Any]]) -> None:
    doc = {"campaign": header, "summary": summary(records), "through_bus": bus, "missions": records}
    path.write_text(json.dumps(_finite(doc), indent=1) + "\n")


def _pct(values: list[float], qs: tuple[int, ...] = (50, 90, 95, 100)) -> str:
    if not values:
        return " | ".join("-" for _ in qs)
    return " | ".join(f"{np.percentile(values, q):.2f}" for q in qs)


def write_md(path: Path, header: dict[str, Any], records: list[dict[str, Any]], bus: list[dict[str, Any]]) -> str:
    s = summary(records)
    lo, hi = s["wilson95"]
    rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f} %"
    lines = [
        f"# Campaign: {s['missions']} missions, seed {header['seed']}",
        "",
        f"- success rate on the truth-feasible missions: **{rate}** ({s['grasped_of_feasible']} of {s['feasible']}), "
        f"95 % Wilson interval {100 * lo:.1f}-{100 * hi:.1f} %",
        f"- outcomes: {', '.join(f'{k} {v}' for k, v in s['outcomes'].items())}",
        f"- grasps attempted on truth-infeasible missions: {s['attempted_on_infeasible']}",
        f"- median seconds per mission: {s['median_seconds_per_mission']:.1f} (jobs {header['jobs']})"
        if s["median_seconds_per_mission"] is not None else "- no missions",
    ]  # fmt: skip
    by_cam = Counter((r["params"]["camera"], r["outcome"]) for r in records if r["truth"]["feasible"])
    for cam in ("fast", "stereo"):
        n = sum(v for (c, _), v in by_cam.items() if c == cam)
        if n:
            k = by_cam.get((cam, "grasped"), 0)
            a, b = wilson(k, n)
            lines.append(f"- {cam} camera: {k} of {n} feasible missions grasped (95 % {100 * a:.1f}-{100 * b:.1f} %)")
    if bus:
        same = sum(1 for entry in bus if not entry["differences"])
        lines.append(f"- through the bus: {len(bus)} missions, {same} with the same outcome and plan as in-process")
        for entry in bus:
            for d in entry["differences"]:
                lines.append(f"  - ERROR mission {entry['index']}: {d}")
    lines += ["", "## Failures", "", "| cause | failure | missions | example |", "|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        if r["outcome"] == "failed":
            groups.setdefault((r["cause"], r["failures"][0] if r["failures"] else "?"), []).append(r)
    for (cause, kind), rs in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        ex = rs[0]
        lines.append(f"| {cause} | {kind} | {', '.join(str(r['index']) for r in rs)} | "
                     f"#{ex['index']}: {ex['reason'][:300].replace('|', '/')} |")  # fmt: skip
    if not groups:
        lines.append("| - | none | - | - |")
    inf = [r for r in records if r["outcome"] == "infeasible"]
    if inf:
        lines += ["", "## Infeasible (truth)", ""]
        lines += [f"- #{r['index']}: {r['reason'][:300]}" for r in inf]
    acc = [r["accuracy"] for r in records]

    def col(key: str, absolute: bool = False) -> list[float]:
        vals = [a[key] for a in acc if a.get(key) is not None]
        return [abs(v) for v in vals] if absolute else vals

    lines += ["", "## Accuracy against the truth", ""]
    lines += ["| quantity | n | p50 | p90 | p95 | max |", "|---|---|---|---|---|---|"]
    quantities: tuple[tuple[str, str, bool], ...] = (
        ("fitted radius error, abs [mm]", "radius_error_mm", True),
        ("fitted axis angle [deg]", "axis_angle_deg", False),
        ("fitted axis offset at its centre [mm]", "axis_offset_mm", False),
        ("tool point to the true axis, worst arm [mm]", "grasp_axis_offset_mm_max", False),
        ("approach to the true normal, worst arm [deg]", "grasp_approach_deg_max", False),
    )
    for label, key, ab in quantities:
        v = col(key, ab)
        lines.append(f"| {label} | {len(v)} | {_pct(v)} |")
    lines += ["", _doubt_coverage(records)]
    stages = sorted({k for r in records for k in r["seconds"]})
    lines += ["", "## Seconds per stage", "", "| stage | p50 | p90 | p95 | max |", "|---|---|---|---|---|"]
    for st in stages:
        lines.append(f"| {st} | {_pct([r['seconds'][st] for r in records if st in r['seconds']])} |")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


def _doubt_coverage(records: list[dict[str, Any]]) -> str:
    """How often the fitted radius lay within its own radius_doubt of the true one, per camera model."""
    parts = []
    for cam in sorted({r["params"]["camera"] for r in records}):
        acc = [r["accuracy"] for r in records if r["params"]["camera"] == cam and "radius_doubt_mm" in r["accuracy"]]
        inside = sum(1 for a in acc if abs(a["radius_error_mm"]) <= a["radius_doubt_mm"])
        doubts = sorted(a["radius_doubt_mm"] for a in acc)
        median = f", median doubt {doubts[len(doubts) // 2]:.2f} mm" if doubts else ""
        parts.append(f"{cam} camera {inside} of {len(acc)}{median}")
    return "Fitted radius within its own doubt of the true radius: " + ("; ".join(parts) or "no fits") + "."


def draw_failures(path: Path, runs: list[Any], max_panels: int = 30) -> int:
    """A grid of top views (north up, east right) of the failed missions: the true pipe (yellow), the fit (dashed),
    bars and posts (grey), the vehicles (green) and each arm's true tool point at the grasp (x, red when that arm
    failed); returns the panels drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    failed = [r for r in runs if r.outcome == "failed"][:max_panels]
    cols = min(5, max(1, len(failed)))
    rows = max(1, math.ceil(len(failed) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    if not failed:
        axes[0, 0].text(0.5, 0.5, "no failed missions", ha="center", va="center")
    for ax, r in zip(axes.flat, failed, strict=False):
        ax.set_axis_on()
        ax.set_aspect("equal")
        t = r.truth
        if t.pipe is not None:
            e0, e1 = t.pipe.ends
            ax.plot([e0[1], e1[1]], [e0[0], e1[0]], color="gold", lw=3, label="true pipe")
        for name, a, b, _ in t.obstacles:
            if "rope" not in name:
                ax.plot([a[1], b[1]], [a[0], b[0]], "o-" if name.startswith("post") else "-", color="grey", lw=1.5)
        fits = [c for c in r.steps.candidates if c.pipe.shape.value == "cylinder"]
        if fits:
            m = fits[-1].pipe
            f0, f1 = m.ends[0].to_numpy(), m.ends[1].to_numpy()
            ax.plot([f0[1], f1[1]], [f0[0], f1[0]], "--", color="tab:blue", lw=1, label="fit")
        for v in t.true:
            p = v.T_world_vehicle[:3, 3]
            ax.plot(p[1], p[0], "s", color="tab:green")
            ax.annotate(v.name, (p[1], p[0]), fontsize=7)
        if r.judged is not None:
            for a in r.judged.arms:
                o = a.T_world_tool[:3, 3]
                ax.plot(o[1], o[0], "x", color="red" if not a.ok else "black", ms=8)
        ax.set_title(f"#{r.index} {r.params['camera']} {r.cause}: {(r.kinds or ['?'])[0]}", fontsize=8)
        ax.set_xlabel("east [m]", fontsize=6)
        ax.set_ylabel("north [m]", fontsize=6)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return len(failed)
