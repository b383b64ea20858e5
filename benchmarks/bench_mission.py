"""End to end: camera frame published -> its plan published, and a 10 Hz two-vehicle stream with the recorder on.

    python benchmarks/bench_mission.py [--quick] [--frames 100] [--stream-seconds 60]
    python benchmarks/bench_mission.py --secure [--frames 40]   # frame -> plan, plain and secured, one run

Real processes on one router: recorder, perception, planner, assignment, and the two vehicle agents (their
cameras off: this script publishes pre-rendered 640x480 frames of the clean tank with fresh stamps, so rendering
is not measured). Latency of a frame = receive time of the plan made from it (plan -> candidates -> pipe ->
newest source stamp) minus the frame's publish time, all on this machine's clock.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


from schemas import codec, topics  # noqa: E402
from schemas.messages import CameraCloud, GraspAssignment, GraspCandidates, PipeCloud, ServiceStatus  # noqa: E402
from services import bus, mcapfile  # noqa: E402
from services.app.mission_procs import MissionLayout, MissionProcesses  # noqa: E402
from services.app.process import Process, free_port, wait_port  # noqa: E402
from services.perception.service_cli import DEFAULT_MAX_RATE  # noqa: E402
from services.settings import BusSettings  # noqa: E402

PREFIX = "bench"
_HEAD = re.compile(rb'"(stamp|seq|pipe_stamp)":(\d+)')


def _top_level_ints(payload: bytes) -> dict[str, int]:
    """stamp, seq (and pipe_stamp) of a PipeCloud or GraspCandidates without decoding it: the message's own
    fields come before its nested ones in the JSON, so the first match of each is the top-level one."""
    out: dict[str, int] = {}
    for m in _HEAD.finditer(payload, 0, 4096):
        out.setdefault(m.group(1).decode(), int(m.group(2)))
    if "pipe_stamp" not in out:  # candidates: pipe_stamp follows the candidate list
        m = re.search(rb'"pipe_stamp":(\d+)', payload[-4096:])
        if m:
            out["pipe_stamp"] = int(m.group(1))
    return out


def frames(n: int) -> dict[str, list[CameraCloud]]:
    from agents.missions import load_tank
    from agents.process import SimCamera, station_in_tank
    from agents.vehicle import default_vehicles

    cam = SimCamera(load_tank("clean"), "640x480", 0)
    out: dict[str, list[CameraCloud]] = {}
    for v in default_vehicles():
        v = station_in_tank(v, cam.pipe_centre)
        out[v.name] = [cam.frame(v.T_world_vehicle, v.name, 0, i) for i in range(n)]
    return out


class Rig:
    def __init__(self, tmp: Path, secure: bool = False, service_args: dict[str, list[str]] | None = None) -> None:
        port = free_port()
        self.extra: list[Any] = []  # the camera sessions of a secured rig
        layout = MissionLayout(prefix=PREFIX, agent_args=["--scenario", "clean", "--camera-rate", "0"],
                               service_args=service_args or {})  # fmt: skip
        if secure:  # mutual TLS + access control (twingrasp secure init); this process takes viz's identity
            from services.secure import init

            sec = tmp / "secure"
            init(sec, ("alpha", "beta"), ("127.0.0.1",), port, PREFIX)
            names = ("router", "recorder", *layout.services, *layout.vehicles)
            layout = replace(layout, zenoh_configs={n: sec / f"{n}.json5" for n in names})
            self.procs = MissionProcesses(layout, tmp, f"tls/127.0.0.1:{port}")
            self.procs.start_router(timeout=90)
            self.session = bus.open_session(BusSettings(config_file=sec / "viz.json5", prefix=PREFIX))
            cam_session = {
                v: bus.open_session(BusSettings(config_file=sec / f"{v}.json5", prefix=PREFIX))
                for v in ("alpha", "beta")
            }
            self.extra = list(cam_session.values())
        else:
            self.procs = MissionProcesses(layout, tmp, f"tcp/127.0.0.1:{port}")
            self.procs.start_router()
            self.session = bus.open_session(BusSettings(connect=(self.procs.endpoint,), prefix=PREFIX))
            cam_session = {"alpha": self.session, "beta": self.session}
        self.recording = tmp / "bench.mcap"
        self.procs.start_recorder(self.recording)
        self.procs.start_services_and_agents()
        alive = bus.Liveliness(self.session, PREFIX)
        try:
            self.procs.wait_ready(alive, timeout=120)
        finally:
            alive.close()
        self.lock = threading.Condition()
        # Pipes and candidates are kept raw (only their linking integers read) and decoded after the run: the
        # observer should not add two decodes per frame to the machine it measures.
        self.pipes: dict[int, bytes] = {}  # stamp -> payload
        self.cands: dict[int, bytes] = {}  # seq -> payload
        self.pipe_stamp_of: dict[int, int] = {}  # candidates seq -> the pipe stamp it was planned on
        self.received: dict[tuple[str, int], int] = {}  # (what, stamp or seq) -> receive time [ns]
        self.plans: list[tuple[int, GraspAssignment]] = []
        self.subs = [
            bus.Subscription(self.session, topics.PIPE.key(PREFIX), self._on_raw, raw=True),
            bus.Subscription(self.session, topics.CANDIDATES.key(PREFIX), self._on_raw, raw=True),
            bus.Subscription(self.session, topics.PLAN.key(PREFIX), self._on, model=GraspAssignment),
            bus.Subscription(
                self.session, topics.STATUS.key(PREFIX, service="recorder"), self._on_status, model=ServiceStatus
            ),
        ]
        self.got: Counter[str] = Counter()  # messages this process received, per key
        self.backlog: list[tuple[float, int]] = []  # (monotonic time, the recorder's backlog) from its status
        self.pubs = {
            v: bus.Publisher(cam_session[v], topics.CAMERA.key(PREFIX, vehicle=v), CameraCloud)
            for v in ("alpha", "beta")
        }
        self.sent: Counter[str] = Counter()
        self.recorder_drain_s = float("nan")

    def _on(self, key: str, m: GraspAssignment) -> None:
        t = time.time_ns()
        with self.lock:
            self.got[key] += 1
            self.plans.append((t, m))
            self.lock.notify_all()

    def _on_raw(self, key: str, sample: bus.RawSample) -> None:
        t = time.time_ns()
        head = _top_level_ints(sample.payload)
        with self.lock:
            self.got[key] += 1
            if key == topics.PIPE.key(PREFIX):
                self.pipes[head["stamp"]] = sample.payload
                self.received[("pipe", head["stamp"])] = t
            else:
                self.cands[head["seq"]] = sample.payload
                self.pipe_stamp_of[head["seq"]] = head["pipe_stamp"]
                self.received[("candidates", head["seq"])] = t
            self.lock.notify_all()

    def publish(self, cloud: CameraCloud) -> int:
        stamp = time.time_ns()
        self.pubs[cloud.vehicle].put(cloud.model_copy(update={"stamp": stamp, "seq": self.sent[cloud.vehicle]}))
        self.sent[cloud.vehicle] += 1
        return stamp

    def _on_status(self, _key: str, m: ServiceStatus) -> None:
        with self.lock:
            self.backlog.append((time.monotonic(), int(m.counters.get("backlog", 0))))

    def source_of(self, plan: GraspAssignment) -> int | None:
        return self.pipe_stamp_of.get(plan.candidates_seq)

    def close(self) -> None:
        for s in self.subs:
            s.close()
        for p in self.pubs.values():
            p.close()
        procs = self.procs
        procs.stop_group([*procs.layout.services, *procs.layout.vehicles])
        t0 = time.monotonic()
        rc = procs.stop_group(["recorder"], timeout=600)["recorder"]  # it keeps everything: let it write its backlog
        self.recorder_drain_s = time.monotonic() - t0
        if rc != 0:
            print(f"recorder exited {rc}: {procs.procs['recorder'].tail(1500)}", file=sys.stderr)
        self.session.close()
        for extra in self.extra:
            extra.close()
        procs.stop_all()


def warm_up(rig: Rig, clouds: dict[str, list[CameraCloud]], rate: float = 5.0, timeout: float = 120.0) -> float:
    """Both cameras at ``rate`` Hz until an optimal plan comes out, as on a mission's first seconds; the
    seconds that took (NaN if none within ``timeout``). The latency frames then measure the steady state:
    one vehicle's new frame fused with the other's previous one, the pipe tracked, the reach answers warm."""
    t0 = time.monotonic()
    k = 0
    with rig.lock:
        start = len(rig.plans)
    while time.monotonic() - t0 < timeout:
        for v in ("alpha", "beta"):
            rig.publish(clouds[v][k % len(clouds[v])])
        k += 1
        with rig.lock:
            if rig.lock.wait_for(lambda: any(p.status.value == "optimal" for _, p in rig.plans[start:]), 1.0 / rate):
                return time.monotonic() - t0
    return float("nan")


def latency(rig: Rig, clouds: dict[str, list[CameraCloud]], n: int) -> tuple[list[float], set[int]]:
    """Publish one frame at a time (vehicles alternating) and wait for its plan; seconds per frame, stamps."""
    out = []
    stamps = set()
    for i in range(n):
        v = ("alpha", "beta")[i % 2]
        with rig.lock:
            n_plans = len(rig.plans)
        stamp = rig.publish(clouds[v][i % len(clouds[v])])
        stamps.add(stamp)
        with rig.lock:
            ok = rig.lock.wait_for(lambda s=stamp, k=n_plans: any(rig.source_of(p) == s for _, p in rig.plans[k:]), 30)
            if not ok:
                print(f"  frame {i}: no plan within 30 s", file=sys.stderr)
                continue
            t_plan = next(t for t, p in rig.plans[n_plans:] if rig.source_of(p) == stamp)
        out.append((t_plan - stamp) / 1e9)
    return out, stamps


def stream(rig: Rig, clouds: dict[str, list[CameraCloud]], seconds: float, rate: float) -> dict[str, float]:
    """Both vehicles at `rate` Hz for `seconds`; lag of plans behind their frames, first and last quarter."""
    lags: list[tuple[float, float]] = []
    start_plans = len(rig.plans)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        due = t0 + k / rate
        time.sleep(max(0.0, due - time.monotonic()))  # pacing the load generator
        for v in ("alpha", "beta"):
            rig.publish(clouds[v][k % len(clouds[v])])
        k += 1
    t_end = time.monotonic()
    time.sleep(3.0)  # let the last plans arrive (measurement window, not synchronisation)
    with rig.lock:
        backlog = [b for t, b in rig.backlog if t0 <= t <= t_end]
        for t, p in rig.plans[start_plans:]:
            src = rig.source_of(p)
            if src is not None:
                lags.append(((src / 1e9) - 0, (t - src) / 1e9))
    lags.sort()
    q = max(1, len(lags) // 4)
    first = [lag for _, lag in lags[:q]]
    last = [lag for _, lag in lags[-q:]]
    qb = max(1, len(backlog) // 4)
    return {
        "frames": 2 * k,
        "plans": len(lags),
        "backlog_first_quarter_median": statistics.median(backlog[:qb]) if backlog else float("nan"),
        "backlog_last_quarter_median": statistics.median(backlog[-qb:]) if backlog else float("nan"),
        "backlog_max": max(backlog, default=-1),
        "lag_first_quarter_median": statistics.median(first) if first else float("nan"),
        "lag_last_quarter_median": statistics.median(last) if last else float("nan"),
    }


def breakdown(rig: Rig, frames_sent: set[int]) -> dict[str, float]:
    """Medians over the plans of the latency frames, whatever their status: where the time goes along the chain.

    Hops are timed by this process's receive times (so each includes the transport and decoding that come
    with it); within them, the services' own figures: perception stages, planning, reach queries, the MILP.
    """
    rows = []
    for t_plan, p in rig.plans:
        src = rig.source_of(p)
        if src not in frames_sent or src not in rig.pipes:
            continue
        c = codec.decode(rig.cands[p.candidates_seq], GraspCandidates)
        pipe = codec.decode(rig.pipes[src], PipeCloud)
        t_pipe, t_cand = rig.received[("pipe", pipe.stamp)], rig.received[("candidates", c.seq)]
        rows.append(
            (
                (t_pipe - pipe.stamp) / 1e9,
                sum(s.seconds for s in pipe.stages),
                (t_cand - t_pipe) / 1e9,
                c.seconds,
                (t_plan - t_cand) / 1e9,
                p.reach_seconds,
                p.total_seconds - p.reach_seconds - p.solve_seconds,
                p.solve_seconds,
            )
        )
    if not rows:
        return {}
    names = (
        "frame -> pipe received",
        "  perception stages",
        "pipe -> candidates received",
        "  planning",
        "candidates -> plan received",
        "  reach queries (both vehicles)",
        "  assignment: problem and checks",
        "  assignment: MILP (HiGHS)",
    )
    return {n: statistics.median(r[i] for r in rows) for i, n in enumerate(names)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--stream-seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--secure", action="store_true", help="frame -> plan on a plain and on a secured bus, one run")
    ap.add_argument(
        "--fuse-rate", type=float, default=None,
        help=f"perception's --max-rate [Hz] (default: its own, {DEFAULT_MAX_RATE:g} Hz, which caps faster streams)",
    )  # fmt: skip
    a = ap.parse_args()
    n_frames, seconds = (6, 3.0) if a.quick else (a.frames, a.stream_seconds)
    clouds = frames(2 if a.quick else 4)
    if a.secure:
        secure_vs_plain(clouds, 2 if a.quick else n_frames, ("plain", "secured") if a.quick else None)
        return
    with tempfile.TemporaryDirectory() as tmp:
        fuse = {} if a.fuse_rate is None else {"perception": ["--max-rate", f"{a.fuse_rate:g}"]}
        rig = Rig(Path(tmp), service_args=fuse)
        try:
            warm = warm_up(rig, clouds)
            start = len(rig.plans)
            lat, sent = latency(rig, clouds, n_frames)
            lat_plans = Counter(p.status.value for _, p in rig.plans[start:])
            st = stream(rig, clouds, seconds, a.rate)
        finally:
            rig.close()
        counts = Counter(m.topic for m in mcapfile.read_messages(rig.recording))
    print(f"first optimal plan {warm:.1f} s after both cameras started (5 Hz each)")
    print(
        f"frame -> plan latency over {len(lat)} frames (640x480, recorder on): "
        f"median {statistics.median(lat) * 1e3:.0f} ms, p95 {np.percentile(lat, 95) * 1e3:.0f} ms; "
        f"their plans {dict(lat_plans)}"
    )
    fuse_rate = DEFAULT_MAX_RATE if a.fuse_rate is None else a.fuse_rate
    print(
        f"stream {a.rate:g} Hz x 2 vehicles for {seconds:g} s (perception fusing at most "
        f"{fuse_rate:g} Hz): {st['frames']} frames, {st['plans']} plans; "
        f"plan lag median first quarter {st['lag_first_quarter_median'] * 1e3:.0f} ms, "
        f"last quarter {st['lag_last_quarter_median'] * 1e3:.0f} ms"
    )
    print("median per hop (latency frames, whatever the plan's status):")
    for k, v in breakdown(rig, sent).items():
        print(f"  {k:<32} {v * 1e3:6.1f} ms")
    print(
        f"recorder backlog during the stream (messages, from its 1 Hz status): median first quarter "
        f"{st['backlog_first_quarter_median']:g}, last quarter {st['backlog_last_quarter_median']:g}, "
        f"max {st['backlog_max']:g}"
    )
    cam_sent = sum(rig.sent.values())
    cam_rec = sum(n for t, n in counts.items() if t.endswith("/camera/points"))
    seen = ", ".join(f"{k.split('/', 1)[1]} {counts[k]}/{n}" for k, n in sorted(rig.got.items()))
    print(f"recorded/received by this process (the recorder may also hold a plan sent as it closed): {seen}")
    print(
        f"recording: {cam_rec} of {cam_sent} camera frames published; "
        f"{sum(counts.values())} messages on {len(counts)} channels; "
        f"the recorder finished {rig.recorder_drain_s:.1f} s after SIGINT"
    )


def secure_vs_plain(clouds: dict[str, list[CameraCloud]], n: int, order: tuple[str, ...] | None = None) -> None:
    """frame -> plan on a plain rig, then on a secured one (mutual TLS, ACL), then plain again: same frames."""
    got: dict[str, list[float]] = {"plain": [], "secured": []}
    hops: dict[str, list[float]] = {"plain": [], "secured": []}
    payload = codec.encode(clouds["alpha"][0])
    for name in order or ("plain", "secured", "plain"):
        with tempfile.TemporaryDirectory() as tmp:
            hops[name] += one_hop(Path(tmp), name == "secured", payload, 5 if n <= 2 else 30)
            rig = Rig(Path(tmp), secure=name == "secured")
            try:
                warm = warm_up(rig, clouds)
                start = len(rig.plans)
                lat, _ = latency(rig, clouds, n)
                plans = Counter(p.status.value for _, p in rig.plans[start:])
            finally:
                rig.close()
        got[name] += lat
        print(
            f"  {name:<8} first optimal plan {warm:.1f} s after both cameras started; then {len(lat)} frames: "
            f"median {statistics.median(lat) * 1e3:.0f} ms; their plans {dict(plans)}; "
            f"one camera frame ({len(payload) / 1e6:.1f} MB) publisher -> router -> subscriber: median "
            f"{statistics.median(hops[name][-(5 if n <= 2 else 30) :]) * 1e3:.1f} ms",
            flush=True,
        )
    plain, sec = (np.array(got[k]) for k in ("plain", "secured"))
    print(
        f"frame -> plan (640x480, recorder on), plain {len(plain)} frames: median {np.median(plain) * 1e3:.0f} ms, "
        f"p95 {np.percentile(plain, 95) * 1e3:.0f} ms; secured (mutual TLS + ACL) {len(sec)} frames: median "
        f"{np.median(sec) * 1e3:.0f} ms, p95 {np.percentile(sec, 95) * 1e3:.0f} ms; "
        f"ratio of medians {np.median(sec) / np.median(plain):.2f}"
    )
    hp, hs = np.array(hops["plain"]), np.array(hops["secured"])
    print(
        f"one {len(payload) / 1e6:.1f} MB camera frame, publisher -> router -> subscriber (no services running): plain "
        f"median {np.median(hp) * 1e3:.1f} ms (p95 {np.percentile(hp, 95) * 1e3:.1f}), secured median "
        f"{np.median(hs) * 1e3:.1f} ms (p95 {np.percentile(hs, 95) * 1e3:.1f}); "
        f"ratio {np.median(hs) / np.median(hp):.2f}"
    )


def one_hop(tmp: Path, secure: bool, payload: bytes, n: int) -> list[float]:
    """Seconds for ``payload`` from one client through a router process to another client, ``n`` times."""
    port = free_port()
    if secure:
        from services.secure import init

        sec = tmp / "hop"
        init(sec, ("alpha", "beta"), ("127.0.0.1",), port, PREFIX)
        router = Process(["router", "--config", str(sec / "router.json5")], tmp, "hop-router")
        pub_s, sub_s = (BusSettings(config_file=sec / f"{r}.json5", prefix=PREFIX) for r in ("alpha", "viz"))
    else:
        router = Process(["router", "--listen", f"tcp/127.0.0.1:{port}"], tmp, "hop-router")
        pub_s = sub_s = BusSettings(connect=(f"tcp/127.0.0.1:{port}",), prefix=PREFIX)
    try:
        wait_port(port, timeout=90)
        key = topics.CAMERA.key(PREFIX, vehicle="alpha")
        got = threading.Condition()
        arrived: list[int] = []
        out: list[float] = []
        with bus.open_session(pub_s) as pub_session, bus.open_session(sub_s) as sub_session:

            def on_frame(_sample: zenoh.Sample) -> None:
                with got:
                    arrived.append(time.perf_counter_ns())
                    got.notify_all()

            sub = sub_session.declare_subscriber(key, on_frame)
            pub = pub_session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            # a frame put before the subscriber's declaration has reached the publisher goes nowhere: put until one
            # arrives (the route is set up then), and time only the frames after it
            deadline = time.monotonic() + 30
            while True:
                pub.put(payload)
                with got:
                    if got.wait_for(lambda: bool(arrived), 0.5):
                        break
                if time.monotonic() > deadline:
                    raise TimeoutError("no frame from the publisher reached the subscriber within 30 s")
            time.sleep(0.6)  # a second warm-up frame in flight arrives now, before the timed ones
            for _ in range(n):
                with got:
                    k = len(arrived)
                t0 = time.perf_counter_ns()
                pub.put(payload)
                with got:
                    if not got.wait_for(lambda k=k: len(arrived) > k, 30):
                        raise TimeoutError("a frame did not arrive within 30 s")
                    out.append((arrived[k] - t0) / 1e9)
            pub.undeclare()
            sub.undeclare()
    finally:  # a frame that never arrives raises: the router goes all the same
        router.stop()
    return out


if __name__ == "__main__":
    main()
