"""The recorder under a two-vehicle camera load, then kill -9: memory, backlog, shed frames, and what a kill loses.

    python benchmarks/bench_recorder_load.py [--quick] [--rates 10 15] [--seconds 60] [--budget 512M] \
        [--wire packed json]

Real processes on one router: `twingrasp record` (default options: no compression, Foxglove views at 5 Hz per
key, 512 MiB budget) and two publisher processes (this script with `--publish VEHICLE`), each publishing
pre-rendered 640x480 clean-tank clouds at the rate, with a fresh stamp and seq in every frame, in each wire
format of ``--wire`` in turn: packed (4.9 MB each, what the vehicles send) or JSON (6.6 MB, the format
before). This process samples the recorder's RSS (/proc) and its 1 Hz status (backlog, queued bytes, lag, shed).
At the end of each run, with both publishers still going, the recorder is killed with SIGKILL; the file is
recovered with `twingrasp recover`, and every frame published before the kill is looked up in it: recorded,
shed (its marker on the `twingrasp.shed` channel), or lost. The loss window is the time from the oldest lost
frame's publication to the kill.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

PREFIX = "bench"
STAMP0 = 10**18  # placeholders of the same width as the real values
SEQ0 = 10**9


# ---------------------------------------------------------------------------------------------- publisher


def publish(vehicle: str, endpoint: str, rate: float, seconds: float, log: Path, wire: str = "packed") -> None:
    """Render, connect, say "ready", read the start time (epoch seconds) from stdin, publish for ``seconds``."""
    from bench_mission import frames

    from schemas import codec, topics
    from schemas.messages import CameraCloud
    from services import bus
    from services.settings import BusSettings

    clouds = frames(2)[vehicle]
    templates = []
    for c in clouds:
        template = c.model_copy(update={"stamp": STAMP0, "seq": SEQ0})
        raw = codec.pack(template) if wire == "packed" else codec.encode(template)  # both: a JSON header first
        i = raw.index(b'"stamp":%d' % STAMP0) + len(b'"stamp":')
        j = raw.index(b'"seq":%d' % SEQ0) + len(b'"seq":')
        templates.append((raw, i, j))
    session = bus.open_session(BusSettings(connect=(endpoint,), prefix=PREFIX))
    pub = bus.Publisher(session, topics.CAMERA.key(PREFIX, vehicle=vehicle), CameraCloud)
    encoding = codec.packed_encoding_of(CameraCloud) if wire == "packed" else codec.encoding_of(CameraCloud)
    sent: list[tuple[int, int]] = []  # (seq, stamp)
    print("ready", flush=True)
    start_at = float(sys.stdin.readline())
    time.sleep(max(0.0, start_at - time.time()))  # pacing the load generator
    t0 = time.monotonic()
    k = 0
    try:
        while time.monotonic() - t0 < seconds:
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
            raw, i, j = templates[k % len(templates)]
            stamp, seq = time.time_ns(), SEQ0 + k
            payload = b"".join((raw[:i], b"%d" % stamp, raw[i + 19 : j], b"%d" % seq, raw[j + 10 :]))
            pub.put_raw(payload, encoding)
            sent.append((seq, stamp))
            k += 1
    finally:
        pub.close()
        session.close()
        log.write_text(json.dumps(sent))


# ---------------------------------------------------------------------------------------------- one run


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def run(rate: float, seconds: float, budget: str, tmp: Path, wire: str = "packed") -> dict[str, float]:
    from procs import Process, free_port, wait_alive, wait_port

    from schemas import topics
    from schemas.messages import ServiceStatus
    from services import bus, mcapfile
    from services.settings import BusSettings

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Process(["router", "--listen", endpoint], tmp, "router")
    out, fixed = tmp / "load.mcap", tmp / "fixed.mcap"
    pubs: list[subprocess.Popen[str]] = []
    try:
        wait_port(port)
        session = bus.open_session(BusSettings(connect=(endpoint,), prefix=PREFIX))
        statuses: list[ServiceStatus] = []
        lock = threading.Lock()

        def on_status(_k: str, m: ServiceStatus) -> None:
            with lock:
                statuses.append(m)

        sub = bus.Subscription(session, topics.STATUS.key(PREFIX, service="recorder"), on_status, model=ServiceStatus)
        rec = Process(
            ["record", str(out), "--connect", endpoint, "--prefix", PREFIX, "--memory-budget", budget], tmp, "recorder"
        )
        wait_alive(session, PREFIX, "recorder", timeout=60)
        for v in ("alpha", "beta"):
            cmd = [sys.executable, __file__, "--publish", v, "--endpoint", endpoint, "--rate", str(rate)]
            cmd += ["--seconds", str(seconds + 2.0), "--log", str(tmp / f"{v}.json"), "--wire", wire]
            pubs.append(subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT))
        for p in pubs:
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        start_at = time.time() + 0.5
        for p in pubs:
            assert p.stdin is not None
            p.stdin.write(f"{start_at}\n")
            p.stdin.flush()
        time.sleep(max(0.0, start_at - time.time()))
        rss: list[float] = []
        cpu0, t_start = _cpu_s(rec.popen.pid), time.monotonic()
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            rss.append(_rss_mb(rec.popen.pid))
            time.sleep(0.5)  # sampling period of the RSS probe
        cpu_share = (_cpu_s(rec.popen.pid) - cpu0) / (time.monotonic() - t_start)
        kill_ns = time.time_ns()
        rec.popen.send_signal(signal.SIGKILL)
        rec.popen.wait(10)
        for p in pubs:
            p.wait(60)
        sub.close()
        session.close()
    finally:
        for p in pubs:
            if p.poll() is None:
                p.kill()
        router.stop()
    t0 = time.perf_counter()
    rep = mcapfile.recover(out, fixed)
    recover_s = time.perf_counter() - t0
    recorded: set[tuple[str, int]] = set()
    shed: set[tuple[str, int]] = set()
    for m in mcapfile.read_messages(fixed, include_shed=True):
        if m.topic.endswith("/camera/points"):
            vehicle = m.topic.split("/")[1]
            (shed if m.shed else recorded).add((vehicle, m.sequence))
    published = {
        (v, seq): stamp for v in ("alpha", "beta") for seq, stamp in json.loads((tmp / f"{v}.json").read_text())
    }
    before = {k: s for k, s in published.items() if s < kill_ns}
    lost = {k: s for k, s in before.items() if k not in recorded and k not in shed}
    window = (kill_ns - min(lost.values())) / 1e9 if lost else 0.0
    st = statuses[-1].counters if statuses else {}
    with lock:
        backlog = [s.counters.get("backlog", 0) for s in statuses]
        queued = [s.counters.get("queued_bytes", 0) for s in statuses]
        lag = [s.counters.get("lag_ms", 0) for s in statuses]
    if os.environ.get("BENCH_TRACE"):  # BENCH_TRACE=FILE: the recorder's stderr there, its statuses printed
        shutil.copy(tmp / "recorder.err", os.environ["BENCH_TRACE"])
        for m in statuses:
            c = m.counters
            print(
                f"  status {m.stamp / 1e9 % 1000:.1f}: backlog {c.get('backlog')}, "
                f"queued {c.get('queued_bytes', 0) / 2**20:.0f} MB, lag {c.get('lag_ms')} ms, shed {c.get('shed')}"
            )
        ages = sorted(round((kill_ns - v) / 1e9, 2) for v in lost.values())
        print(f"  kill at {kill_ns / 1e9 % 1000:.1f}; lost frames, seconds before the kill: {ages}")
    out.unlink(missing_ok=True)
    fixed.unlink(missing_ok=True)
    return {
        "rate": rate,
        "published": len(published),
        "published_before_kill": len(before),
        "recorded": len(recorded & set(before)),
        "shed": len(shed & set(before)),
        "lost": len(lost),
        "loss_window_s": window,
        "rss_median_mb": statistics.median(rss) if rss else float("nan"),
        "rss_max_mb": max(rss, default=float("nan")),
        "queued_max_mb": max(queued, default=0) / 2**20,
        "budget_mb": st.get("memory_budget", 0) / 2**20,
        "backlog_max": max(backlog, default=-1),
        "backlog_last_quarter_median": statistics.median(backlog[-max(1, len(backlog) // 4) :]) if backlog else -1,
        "lag_max_ms": max(lag, default=-1),
        "recovered_messages": rep.messages,
        "recover_s": recover_s,
        "recorder_cpu": cpu_share,
        "shed_lag": st.get("shed_lag", 0),
        "shed_budget": st.get("shed_budget", 0),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rates", type=float, nargs="+", default=[10.0, 15.0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--budget", default="512M")
    ap.add_argument("--wire", nargs="+", choices=("packed", "json"), default=["packed"], help="cloud wire formats")
    ap.add_argument("--publish", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--rate", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--log", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.publish:
        publish(a.publish, a.endpoint, a.rate, a.seconds, a.log, a.wire[0])
        return
    rates, seconds = ([10.0], 4.0) if a.quick else (a.rates, a.seconds)
    print(
        f"load {os.getloadavg()[0]:.2f}; 2 publishers of 640x480 clouds, recorder budget {a.budget}, {seconds:g} s each"
    )
    print(
        f"{'wire':>6} {'Hz':>4} {'published':>9} {'before kill':>11} {'recorded':>8} {'shed':>5} {'lost':>4} "
        f"{'loss window s':>13} "
        f"{'RSS med/max MB':>15} {'queue max MB':>12} {'backlog max':>11} {'lag max ms':>10} {'rec. CPU':>9}"
    )
    ok = True
    for rate, wire in [(r, w) for r in rates for w in a.wire]:
        with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
            r = run(rate, seconds, a.budget, Path(tmp), wire)
        print(
            f"{wire:>6} {r['rate']:>4g} {r['published']:>9} {r['published_before_kill']:>11} {r['recorded']:>8} "
            f"{r['shed']:>5} "
            f"{r['lost']:>4} {r['loss_window_s']:>13.2f} {r['rss_median_mb']:>7.0f}/{r['rss_max_mb']:<7.0f} "
            f"{r['queued_max_mb']:>12.0f} {r['backlog_max']:>11} {r['lag_max_ms']:>10} {r['recorder_cpu']:>9.2f}",
            flush=True,
        )
        ok &= r["loss_window_s"] <= 1.0 and r["queued_max_mb"] <= r["budget_mb"]
    print(f"load {os.getloadavg()[0]:.2f}; kill -9 loses <= 1 s and the queue stays within budget: {ok}")


if __name__ == "__main__":
    main()
