"""The ROS 2 bridge: throughput both ways, and what it adds to frame -> plan as the camera source.

    python benchmarks/bench_ros2.py [--quick] [--seconds 30] [--frames 40]

Throughput: real processes (the mission's router, a second router standing in for rmw_zenohd, the bridge).
For ``--seconds`` this script publishes two 640x480 CameraClouds at 10 Hz on the bus (exported to ROS) and
two 640x480 PointCloud2s at 10 Hz on the ROS side (imported), all at once, and counts what arrives on the other
side and how late (receive time minus the message's own stamp, one clock).

Latency: the mission of bench_mission.py (recorder, perception, planner, assignment, two agents with their
cameras off) plus the bridge importing each vehicle's camera topic. Frames alternate, in one run, between the
direct path (CameraCloud on the bus) and the bridge (the same frame as a PointCloud2 on the ROS side); each
frame's latency is its plan's receive time minus the frame's publish time.
"""

from __future__ import annotations

import argparse
import re
import statistics
import struct
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_mission import PREFIX, Rig, frames, warm_up  # noqa: E402
from procs import Process, free_port, wait_alive, wait_port  # noqa: E402
from ros2_peer import RosPeer, close_all, two_routers, with_stamp  # noqa: E402
from timing import Table  # noqa: E402

from schemas import codec, topics  # noqa: E402
from schemas.messages import CameraCloud, ServiceStatus  # noqa: E402
from services import bus  # noqa: E402
from services.ros2 import convert, rostypes  # noqa: E402
from services.settings import BusSettings  # noqa: E402

_STAMP = re.compile(rb'"stamp":(\d+)')


def json_with_stamp(payload: bytes, stamp_ns: int) -> bytes:
    """An encoded message (JSON, or packed: its header is JSON) with another (19-digit) top-level stamp: the load
    generator does not re-encode 5-7 MB."""
    m = _STAMP.search(payload[:200])
    assert m is not None and len(m.group(1)) == len(str(stamp_ns))
    return payload[: m.start(1)] + str(stamp_ns).encode() + payload[m.end(1) :]


def ros_cloud_cdr(cloud: CameraCloud) -> bytes:
    return rostypes.serialize(convert.camera_cloud(cloud), rostypes.POINTCLOUD2)


def _stats(xs: list[float]) -> str:
    if not xs:
        return "none"
    return f"median {statistics.median(xs) * 1e3:.0f} ms, p95 {np.percentile(xs, 95) * 1e3:.0f} ms"


def _pose(c: CameraCloud) -> str:
    p, q = c.T_world_camera.position, c.T_world_camera.orientation
    return ",".join(repr(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w))


# ----------------------------------------------------------------------------------------------- work


def work(cloud: CameraCloud, reps: int) -> None:
    """The bridge's own work per 640x480 cloud, in this process (no bus): what bounds its throughput."""
    from services.ros2 import fastpath

    raw = codec.encode_wire(cloud)  # packed, as the vehicles send it
    cdr = ros_cloud_cdr(cloud)

    def export() -> bytes:
        c = codec.decode(raw, CameraCloud)
        return rostypes.serialize(convert.camera_cloud(c), rostypes.POINTCLOUD2)

    def import_() -> bytes:
        msg = rostypes.deserialize(cdr, rostypes.POINTCLOUD2)
        return codec.encode_wire(cloud.model_copy(update={"points": fastpath.packed_points(msg)}))

    t = Table()
    ex = t.timed("export: packed decode, convert, CDR", export, reps, 1e3, "ms")
    im = t.timed("import: CDR, twingrasp points, packed", import_, reps, 1e3, "ms")
    t.print()
    per_s = 20 * (statistics.median(ex) + statistics.median(im))
    print(f"  2 clouds at 10 Hz each way: {per_s:.2f} s of this work per second")


# ----------------------------------------------------------------------------------------------- throughput


def throughput(tmp: Path, clouds: dict[str, list[CameraCloud]], seconds: float, rate: float) -> None:
    procs, endpoint, ros_endpoint = two_routers(tmp, "t-")
    session = bus.open_session(BusSettings(connect=(endpoint,), prefix=PREFIX))
    ros = RosPeer(ros_endpoint)
    imported: dict[str, list[float]] = defaultdict(list)
    lock = threading.Lock()
    status: list[ServiceStatus] = []

    def on_import(key: str, s: bus.RawSample) -> None:
        m = _STAMP.search(s.payload[:200])
        with lock:
            imported[key.split("/")[1]].append((s.recv_ns - int(m.group(1))) / 1e9 if m else float("nan"))

    subs = [bus.Subscription(session, topics.CAMERA.wildcard(PREFIX), on_import, raw=True),
            bus.Subscription(session, topics.STATUS.key(PREFIX, service="ros2-bridge"),
                             lambda _k, m: status.append(m), model=ServiceStatus)]  # fmt: skip
    g, d = clouds["alpha"][0], clouds["beta"][0]
    bridge = Process(["ros2-bridge", "--connect", endpoint, "--prefix", PREFIX, "--ros-connect", ros_endpoint,
                   "--camera", "gamma=/gamma/points", "--camera-pose", f"gamma={_pose(g)}",
                   "--camera", "delta=/delta/points", "--camera-pose", f"delta={_pose(d)}"],
                  tmp, "t-bridge")  # fmt: skip
    procs.append(bridge)
    try:
        wait_alive(session, PREFIX, "ros2-bridge", timeout=60)
        assert ros.wait_token("%gamma%points", 20) and ros.wait_token("%delta%points", 20)
        pubs = {v: bus.Publisher(session, topics.CAMERA.key(PREFIX, vehicle=v), CameraCloud) for v in ("alpha", "beta")}
        cdr = {"gamma": ros_cloud_cdr(g), "delta": ros_cloud_cdr(d)}
        now = time.time_ns()
        encoded = {v: [codec.encode_wire(c.model_copy(update={"stamp": now})) for c in clouds[v]]
                   for v in ("alpha", "beta")}  # fmt: skip
        sent = 0
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < seconds:
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))  # pacing the load generator
            for v in ("alpha", "beta"):
                pubs[v].put_raw(json_with_stamp(encoded[v][k % len(encoded[v])], time.time_ns()))
            for v in ("gamma", "delta"):
                ros.put(f"/{v}/points", rostypes.POINTCLOUD2, with_stamp(cdr[v], time.time_ns()), seq=k + 1)
            sent += 1
            k += 1
        elapsed = time.monotonic() - t0
        time.sleep(3.0)  # the measurement window's tail: what is still in flight arrives (not synchronisation)
        for p in pubs.values():
            p.close()
        keys = ros.topic_keys()
        print(f"throughput: {sent} frames per stream in {elapsed:.1f} s ({sent / elapsed:.1f} Hz), 4 streams at once")
        for v in ("alpha", "beta"):
            got = ros.samples.get(keys.get(f"/twingrasp/{v}/camera/points", ""), [])
            lat = [(s.recv_ns - (struct.unpack_from("<iI", s.payload, 4)[0] * 10**9
                                 + struct.unpack_from("<iI", s.payload, 4)[1])) / 1e9 for s in got]  # fmt: skip
            print(f"  export {v:<6} bus -> ROS: {len(got)}/{sent} received, latency {_stats(lat)}")
        with lock:
            for v in ("gamma", "delta"):
                print(f"  import {v:<6} ROS -> bus: {len(imported[v])}/{sent} received, latency {_stats(imported[v])}")
        if status:
            c = status[-1].counters
            print(f"  bridge status: exported {c.get('exported', 0)}, imported {c.get('imported', 0)}, "
                  f"superseded (newest kept) on import {c.get('import_superseded', 0)}, on export "
                  f"{c.get('export_superseded', 0)}, rejected {c.get('ros_rejected', 0)}")  # fmt: skip
    finally:
        close_all(subs, ros, session, procs)


def perception_import(tmp: Path, clouds: dict[str, list[CameraCloud]], seconds: float, rate: float) -> None:
    """perception --ros-camera at 2 x ``rate`` Hz: how many clouds it fused, and that every one it imported went
    on the bus (for the recorder), late by how much."""
    procs, endpoint, ros_endpoint = two_routers(tmp, "p-")
    session = bus.open_session(BusSettings(connect=(endpoint,), prefix=PREFIX))
    ros = RosPeer(ros_endpoint, listen=False)
    copies: dict[str, list[float]] = defaultdict(list)
    pipes: list[int] = []
    status: list[ServiceStatus] = []
    lock = threading.Lock()

    def on_copy(key: str, s: bus.RawSample) -> None:
        m = _STAMP.search(s.payload[:200])
        with lock:
            copies[key.split("/")[1]].append((s.recv_ns - int(m.group(1))) / 1e9 if m else float("nan"))

    subs = [bus.Subscription(session, topics.CAMERA.wildcard(PREFIX), on_copy, raw=True),
            bus.Subscription(session, topics.PIPE.key(PREFIX), lambda _k, _s: pipes.append(1), raw=True),
            bus.Subscription(session, topics.STATUS.key(PREFIX, service="perception"),
                             lambda _k, m: status.append(m), model=ServiceStatus)]  # fmt: skip
    args = ["perception", "--connect", endpoint, "--prefix", PREFIX, "--ros-connect", ros_endpoint]
    for v in ("alpha", "beta"):
        args += ["--ros-camera", f"{v}=/{v}/points", "--camera-pose", f"{v}={_pose(clouds[v][0])}"]
    procs.append(Process(args, tmp, "p-perception"))
    try:
        wait_alive(session, PREFIX, "perception", timeout=60)
        assert ros.wait_token("%alpha%points", 20) and ros.wait_token("%beta%points", 20)
        cdr = {v: [ros_cloud_cdr(c) for c in clouds[v]] for v in ("alpha", "beta")}
        sent = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))  # pacing the load generator
            for v in ("alpha", "beta"):
                c = cdr[v][sent % len(cdr[v])]
                ros.put(f"/{v}/points", rostypes.POINTCLOUD2, with_stamp(c, time.time_ns()), seq=sent + 1)
            sent += 1
        elapsed = time.monotonic() - t0
        # what is still in flight arrives: each copy is counted as it comes (a loaded machine takes longer); a
        # cloud superseded on import (the import keeps the newest) is never imported, so never copied
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            with lock:
                done = sum(len(copies[v]) for v in ("alpha", "beta"))
                imported = status[-1].counters.get("imported", 0) if status else -1
                superseded = status[-1].counters.get("import_superseded", 0) if status else 0
            if done >= 2 * sent or (done == imported and imported + superseded >= 2 * sent):
                break
            time.sleep(0.1)
        time.sleep(1.5)  # the status after the last copy
        print(f"perception --ros-camera: {sent} clouds per camera in {elapsed:.1f} s ({sent / elapsed:.1f} Hz)")
        with lock:
            for v in ("alpha", "beta"):
                print(f"  bus copy {v:<6}: {len(copies[v])}/{sent} put on the bus, ROS publish -> bus "
                      f"{_stats(copies[v])}")  # fmt: skip
            print(f"  pipe clouds published: {len(pipes)}")
        if status:
            c = status[-1].counters
            print(f"  perception status: frames {c.get('frames', 0)}, superseded {c.get('superseded', 0)}, "
                  f"imported {c.get('imported', 0)}, superseded on import {c.get('import_superseded', 0)}, "
                  f"bus copies dropped {c.get('bus_copies_dropped', 0)}")  # fmt: skip
    finally:
        close_all(subs, ros, session, procs)


# ----------------------------------------------------------------------------------------------- latency


MODES = ("direct", "bridge", "perception")


def latency(tmp: Path, clouds: dict[str, list[CameraCloud]], n: int) -> None:
    """Frame -> plan, one frame at a time, the camera source cycling over MODES (and back, so a drift cancels):
    ``direct`` a CameraCloud on the bus, ``bridge`` a PointCloud2 through ros2-bridge, ``perception`` a
    PointCloud2 on a topic perception imports itself (--ros-camera)."""
    rmw = bridge = None
    rig: Rig | None = None
    ros: RosPeer | None = None
    cam_sub: bus.Subscription | None = None
    arrived: dict[int, int] = {}  # camera stamp -> when its CameraCloud reached this process [ns]
    lock = threading.Lock()

    def on_camera(_key: str, s: bus.RawSample) -> None:
        m = _STAMP.search(s.payload[:200])
        if m:
            with lock:
                arrived[int(m.group(1))] = s.recv_ns

    try:  # everything started is stopped again, whatever fails on the way
        ros_port = free_port()
        ros_endpoint = f"tcp/127.0.0.1:{ros_port}"
        rmw = Process(["router", "--listen", ros_endpoint, "--prefix", "rmw"], tmp, "rmw")
        wait_port(ros_port)
        a, b = clouds["alpha"][0], clouds["beta"][0]
        poses = ["--camera-pose", f"alpha={_pose(a)}", "--camera-pose", f"beta={_pose(b)}"]
        ros_camera = ["--ros-connect", ros_endpoint, "--ros-camera", "alpha=/alpha/near/points", "--ros-camera",
                      "beta=/beta/near/points", *poses]  # fmt: skip
        rig = Rig(tmp, service_args={"perception": ros_camera})
        ros = RosPeer(ros_endpoint, listen=False)  # the camera driver: it publishes, it does not echo its clouds
        bridge_args = ["ros2-bridge", "--connect", rig.procs.endpoint, "--prefix", PREFIX, "--ros-connect",
                       ros_endpoint, "--camera", "alpha=/alpha/points", "--camera", "beta=/beta/points",
                       *poses]  # fmt: skip
        bridge = Process(bridge_args, tmp, "bridge")
        cam_sub = bus.Subscription(rig.session, topics.CAMERA.wildcard(PREFIX), on_camera, raw=True)
        wait_alive(rig.session, PREFIX, "ros2-bridge", timeout=60)
        for part in ("%alpha%points", "%beta%points", "%alpha%near%points", "%beta%near%points"):
            assert ros.wait_token(part, 20), part
        cdr = {v: [ros_cloud_cdr(c) for c in clouds[v]] for v in ("alpha", "beta")}
        warm = warm_up(rig, clouds)  # as a mission's first seconds: the pipe tracked, the reach answers warm
        print(f"warm-up: first optimal plan after {warm:.1f} s")
        hop: dict[str, list[float]] = {m: [] for m in MODES}
        to_pipe: dict[str, list[float]] = {m: [] for m in MODES}
        out: dict[str, list[float]] = {m: [] for m in MODES}
        after_pipe: dict[str, list[float]] = {m: [] for m in MODES}
        missed = dict.fromkeys(MODES, 0)
        cycle = (*MODES, *reversed(MODES))
        for i in range(n):
            v = ("alpha", "beta")[i % 2]
            mode = cycle[(i // 2) % len(cycle)]
            j = (i // 2) % len(clouds[v])
            with rig.lock:
                n_plans = len(rig.plans)
            if mode == "direct":
                stamp = rig.publish(clouds[v][j])
            else:
                stamp = time.time_ns()
                topic = f"/{v}/points" if mode == "bridge" else f"/{v}/near/points"
                ros.put(topic, rostypes.POINTCLOUD2, with_stamp(cdr[v][j], stamp), seq=i + 1)
            with rig.lock:
                ok = rig.lock.wait_for(
                    lambda s=stamp, k=n_plans: any(rig.source_of(p) == s for _, p in rig.plans[k:]), 30
                )
                if not ok:
                    missed[mode] += 1
                    continue
                t_plan = next(t for t, p in rig.plans[n_plans:] if rig.source_of(p) == stamp)
                t_pipe = rig.received.get(("pipe", stamp))
            with lock:
                t_cam = arrived.get(stamp)
            if t_cam is not None:
                hop[mode].append((t_cam - stamp) / 1e9)
            out[mode].append((t_plan - stamp) / 1e9)
            if t_pipe is not None:
                to_pipe[mode].append((t_pipe - stamp) / 1e9)
                after_pipe[mode].append((t_plan - t_pipe) / 1e9)
        print(f"frame -> plan, one run, camera source cycling {'/'.join(cycle)} (640x480, recorder on), {n} frames:")
        for title, series in (("frame -> plan", out), ("frame -> pipe cloud (perception's output)", to_pipe),
                              ("pipe cloud -> plan (planner, assignment)", after_pipe),
                              ("publish -> CameraCloud at a subscriber on the bus", hop)):  # fmt: skip
            print(f"  {title}:")
            for m in MODES:
                extra = ""
                if m != "direct" and series[m] and series["direct"]:
                    added = statistics.median(series[m]) - statistics.median(series["direct"])
                    extra = f", added {added * 1e3:+.1f} ms"
                print(f"    {m:<10} {len(series[m])} frames, {_stats(series[m])}{extra}")
        print(f"  missed: {missed}")
    finally:
        if cam_sub is not None:
            cam_sub.close()
        if ros is not None:
            ros.close()
        if bridge is not None:
            bridge.stop()
        if rig is not None:
            rig.close()
        if rmw is not None:
            rmw.stop()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--only", choices=("work", "throughput", "perception-import", "latency"), help="run one part")
    a = ap.parse_args()
    seconds, n = (3.0, 2 * len(MODES)) if a.quick else (a.seconds, a.frames)
    clouds = frames(1 if a.quick else 2)
    with open("/proc/loadavg") as f:
        print(f"load before: {f.read().strip()}")
    if a.only in (None, "work"):
        work(clouds["alpha"][0], 5 if a.quick else 30)
    with tempfile.TemporaryDirectory() as tmp:
        if a.only in (None, "throughput"):
            throughput(Path(tmp), clouds, seconds, a.rate)
        if a.only in (None, "perception-import"):
            perception_import(Path(tmp), clouds, seconds, a.rate)
        if a.only in (None, "latency"):
            latency(Path(tmp), clouds, n)
    with open("/proc/loadavg") as f:
        print(f"load after: {f.read().strip()}")


if __name__ == "__main__":
    main()
