"""A campaign: N seeded random missions in-process (over J processes), K of them again through the bus."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TextIO

from services.app.campaign import report
from services.app.campaign.distribution import draw, mission_seed
from services.app.campaign.runner import MissionRun, finish, run_mission


def one_mission(campaign_seed: int, index: int, keep_clouds: bool) -> MissionRun:
    seed = mission_seed(campaign_seed, index)
    mission, params = draw(seed, name=f"campaign-{campaign_seed}-{index}")
    return run_mission(index, seed, mission, params, keep_clouds=keep_clouds)


class Progress:
    """A one-line progress bar on stderr (a line per update when stderr is not a terminal)."""

    def __init__(self, total: int, what: str, out: TextIO = sys.stderr) -> None:
        self.total, self.what, self.out = total, what, out
        self.done = 0
        self.counts: dict[str, int] = {}
        self.t0 = time.monotonic()

    def step(self, outcome: str) -> None:
        self.done += 1
        self.counts[outcome] = self.counts.get(outcome, 0) + 1
        el = time.monotonic() - self.t0
        eta = el / self.done * (self.total - self.done)
        width = 30
        fill = int(width * self.done / max(1, self.total))
        tally = " ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        bar = "#" * fill + "." * (width - fill)
        line = f"{self.what} [{bar}] {self.done}/{self.total} {tally}  {el:.0f} s, eta {eta:.0f} s"
        if self.out.isatty():
            print("\r" + line, end="\n" if self.done == self.total else "", file=self.out, flush=True)
        else:
            print(line, file=self.out, flush=True)


def run_in_process(seed: int, n: int, jobs: int, keep: set[int], log: Path | None = None) -> list[MissionRun]:
    """The missions, over ``jobs`` processes; each finished mission's record is appended to ``log`` (JSON
    lines) as it comes, so an interrupted campaign keeps what it ran."""
    progress = Progress(n, "missions")
    runs: list[MissionRun] = []

    def done(r: MissionRun) -> None:
        runs.append(r)
        if log is not None:
            with log.open("a") as f:
                f.write(json.dumps(report.mission_record(r)) + "\n")
        progress.step(r.outcome)

    if log is not None:
        log.write_text("")
    if jobs <= 1:
        for i in range(n):
            done(one_mission(seed, i, i in keep))
        return runs
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(one_mission, seed, i, i in keep) for i in range(n)]
        for fut in as_completed(futures):
            done(fut.result())
    return sorted(runs, key=lambda r: r.index)


def compare(local: MissionRun, bus: MissionRun) -> list[str]:
    """Differences between a mission's in-process and bus runs that matter: outcome, failure kinds, and the
    plan each vehicle carried out (services/plancompare.py's tolerances)."""
    from services.plancompare import compare_plans

    diffs = []
    if local.outcome != bus.outcome:
        diffs.append(f"outcome {local.outcome} in-process, {bus.outcome} through the bus ({bus.reason})")
    if sorted(local.kinds) != sorted(bus.kinds):
        diffs.append(f"failures {sorted(local.kinds)} in-process, {sorted(bus.kinds)} through the bus")
    if set(local.steps.executed) != set(bus.steps.executed):
        diffs.append(f"vehicles acting {sorted(local.steps.executed)} in-process, {sorted(bus.steps.executed)} bus")
    for v in sorted(set(local.steps.executed) & set(bus.steps.executed)):
        a, b = local.steps.executed[v][0], bus.steps.executed[v][0]
        for d in compare_plans(a, b):
            diffs.append(f"{v}'s plan: {d}")
    return diffs


def run_through_bus(runs: list[MissionRun], k: int, workdir: Path,
                    jobs: int = 1) -> tuple[list[dict[str, Any]], list[MissionRun]]:  # fmt: skip
    """The first ``k`` missions again through the bus, ``jobs`` at a time (each on its own router and processes:
    nothing is shared between two missions), in mission order in the result."""
    progress = Progress(k, "through the bus")
    lock = threading.Lock()

    def one(run: MissionRun) -> tuple[dict[str, Any], MissionRun | None]:
        got = _through_bus(run, workdir)
        with lock:
            progress.step("error" if got[1] is None else "same" if not got[0]["differences"] else "DIFFERENT")
        return got

    with ThreadPoolExecutor(max_workers=max(1, jobs), thread_name_prefix="bus-mission") as pool:
        results = list(pool.map(one, runs[:k]))
    return [r for r, _ in results], [b for _, b in results if b is not None]


def _through_bus(run: MissionRun, workdir: Path) -> tuple[dict[str, Any], MissionRun | None]:
    from services.app.campaign.busrun import BusRunError, run_on_bus

    t_all = time.perf_counter()
    seconds: dict[str, float] = {}
    vehicles = tuple(sorted(v.name for v in run.truth.believed))
    try:
        steps = run_on_bus(run.mission.model_dump_json(), run.clouds, vehicles, workdir / f"mission-{run.index}")
    except BusRunError as exc:
        return {"index": run.index, "outcome_in_process": run.outcome, "outcome_bus": None,
                "differences": [f"the bus run failed: {exc}"]}, None  # fmt: skip
    seconds["bus"] = time.perf_counter() - t_all
    b = finish(run.index, run.seed, run.mission, run.params, run.truth, run.verdict, steps, _configs(),
               seconds, t_all, [])  # fmt: skip
    return {"index": run.index, "outcome_in_process": run.outcome, "outcome_bus": b.outcome,
            "differences": compare(run, b), "seconds": round(b.seconds["total"], 2), "arms_bus": b.arms}, b  # fmt: skip


def _configs():  # -> runner.Configs
    from services.app.campaign.runner import Configs

    return Configs()


def run(args: argparse.Namespace) -> int:
    if args.missions < 1:
        print(f"twingrasp campaign: --missions must be at least 1, got {args.missions}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"twingrasp campaign: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"twingrasp campaign: --jobs must be at least 1, got {args.jobs}", file=sys.stderr)
        return 2
    if not 0 <= args.through_bus <= args.missions:
        print(f"twingrasp campaign: --through-bus must be within 0..{args.missions} (the missions), got "
              f"{args.through_bus}", file=sys.stderr)  # fmt: skip
        return 2
    out: Path = args.out
    if out.exists() and not out.is_dir():
        print(f"twingrasp campaign: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"twingrasp campaign: cannot make --out {out}: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    runs = run_in_process(args.seed, args.missions, args.jobs, set(range(args.through_bus)), out / "missions.jsonl")
    in_process_s = time.monotonic() - t0
    bus, _ = run_through_bus(runs, args.through_bus, out / "bus", args.jobs) if args.through_bus else ([], [])
    header = {
        "seed": args.seed,
        "missions": args.missions,
        "jobs": args.jobs,
        "through_bus": args.through_bus,
        "in_process_seconds": round(in_process_s, 1),
        "wall_seconds": round(time.monotonic() - t0, 1),
    }
    records = [report.mission_record(r) for r in runs]
    report.write_json(out / "campaign.json", header, records, bus)
    text = report.write_md(out / "campaign.md", header, records, bus)
    try:
        report.draw_failures(out / "failures.png", runs)
    except Exception as exc:  # the drawing is a convenience: its failure does not hide the results
        print(f"(could not draw {out / 'failures.png'}: {exc})", file=sys.stderr)
    s = report.summary(records)
    differing = [b for b in bus if b["differences"]]
    if args.json:
        print(json.dumps(report._finite({"campaign": header, "summary": s, "through_bus": bus}), indent=1))
    else:
        print(text.split("\n## Failures")[0].rstrip())
        print(f"wrote {out / 'campaign.json'}, {out / 'campaign.md'}, {out / 'failures.png'}")
    for b in differing:
        for d in b["differences"]:
            print(f"error: mission {b['index']}: in-process and bus runs differ: {d}", file=sys.stderr)
    return 1 if differing else 0
