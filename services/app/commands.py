"""The foundation's subcommands: router, record, info, replay, recover, schemas.

Each ``run_*`` imports what it runs; declaring the flags needs nothing heavier than the settings.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from services.app.config_flags import add_service_config_arguments
from services.recordoptions import COMPRESSION_NAMES, DEFAULT_BUDGET, DEFAULT_COMPRESSION, DEFAULT_MAX_LAG
from services.settings import add_bus_arguments, settings_from_args

if TYPE_CHECKING:
    from services.recorder import Recorder
    from services.runtime import Service


def _pair(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise SystemExit(f"error: --metadata wants KEY=VALUE, got {text!r}")
    return key, value


def _size(text: str) -> int:
    units = {"k": 1e3, "m": 1e6, "g": 1e9}
    t = text.strip().lower().rstrip("b")
    try:
        n = int(float(t[:-1]) * units[t[-1]]) if t and t[-1] in units else int(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size: {text!r} (e.g. 4000000, 500M, 2G)") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"a size must be positive, got {text!r}")
    return n


# ---------------------------------------------------------------------------------------------- router


def add_router_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.set_defaults(mode="router")


def run_router(args: argparse.Namespace) -> int:
    from services.runtime import Service
    from services.settings import BusConfigError, BusSettings, listen_endpoints, read_config_file

    s = settings_from_args(args)
    try:
        sets_listen = s.config_file is not None and "endpoints" in read_config_file(s.config_file).get("listen", {})
    except BusConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    listen = s.listen or (() if sets_listen else ("tcp/127.0.0.1:7447",))
    settings = BusSettings("router", s.connect, listen, s.config_file, s.prefix)
    with Service("router", settings) as svc:
        print(f"twingrasp router listening on {', '.join(listen_endpoints(settings))}", flush=True)
        svc.run_until_stopped()
    return 0


# ---------------------------------------------------------------------------------------------- record


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, help="output MCAP file")
    p.add_argument("--topics", nargs="+", default=[], metavar="KEYEXPR", help="key expressions (default: prefix/**)")
    p.add_argument("--compression", choices=sorted(COMPRESSION_NAMES), default=DEFAULT_COMPRESSION)
    p.add_argument("--chunk-size", type=_size, default=4_000_000, help="chunk size in bytes (default 4M)")
    p.add_argument("--split-size", type=_size, help="start a new file after this many bytes (e.g. 500M)")
    p.add_argument("--split-duration", type=float, help="start a new file after this many seconds")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--no-viz", action="store_true", help="do not write the Foxglove viz channels")
    p.add_argument(
        "--viz-rate",
        type=float,
        default=5.0,
        help="draw each key's Foxglove view at most this often [Hz] (plans: always; 0: every message)",
    )
    p.add_argument("--metadata", action="append", default=[], metavar="KEY=VALUE", help="mission metadata")
    p.add_argument("--ros2", type=Path, metavar="OUT.mcap", help="also write a ROS 2 (ros2-profile) MCAP")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists (default: refuse)")
    p.add_argument(
        "--memory-budget",
        type=_size,
        default=DEFAULT_BUDGET,
        help="bytes the recorder may hold in memory (default 512 MiB); beyond it the newest camera frames are shed",
    )
    p.add_argument(
        "--max-lag",
        type=float,
        default=DEFAULT_MAX_LAG,
        help="seconds the writer may fall behind before the newest camera frames are shed (default 0.3)",
    )
    add_bus_arguments(p)


def run_record(args: argparse.Namespace) -> int:
    from schemas import topics
    from services.recorder import McapSink, Recorder, RecorderError, RecordOptions
    from services.runtime import Service, install_stop_signals

    settings = settings_from_args(args)
    options = RecordOptions(
        out=args.out,
        key_exprs=tuple(args.topics),
        compression=args.compression,
        chunk_size=args.chunk_size,
        split_size=args.split_size,
        split_duration=args.split_duration,
        metadata=tuple(_pair(m) for m in args.metadata),
        viz=not args.no_viz,
        viz_rate=args.viz_rate,
        overwrite=args.overwrite,
        memory_budget=args.memory_budget,
        max_lag=args.max_lag,
    )
    try:
        sink = McapSink(options, settings.prefix)  # the file first: a bad path fails before the bus is opened
    except RecorderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    failure = ""
    with Service("recorder", settings) as svc:
        recorder = Recorder(svc.session, settings, sink)
        if args.ros2 is not None:
            from services.ros2.mcap_export import LiveRos2Recorder

            svc.own(LiveRos2Recorder(svc.session, settings.prefix, args.ros2))
        try:
            svc.announce()
            install_stop_signals(svc.stop_event)
            exprs = options.key_exprs or (topics.mission_wildcard(settings.prefix),)
            print(f"recording {', '.join(exprs)} to {args.out}", flush=True)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while not svc.stop_event.wait(0.5) and not recorder.failed.is_set():
                _record_counters(svc, recorder, settings.prefix)
                if deadline is not None and time.monotonic() >= deadline:
                    break
        finally:
            try:
                recorder.close()
            except RecorderError as exc:
                failure = str(exc)
        _record_counters(svc, recorder, settings.prefix)
        if failure:
            svc.degrade(failure)
            svc.report_error(str(args.out), failure, kind="WriteFailed")
            svc.publish_status()
    total = sum(recorder.sink.counts.values())
    files = ", ".join(str(f) for f in recorder.sink.files)
    shed = sum(recorder.queue.stats.shed.values())
    if failure:
        print(f"error: {failure}; {total} messages recorded before it", file=sys.stderr)
        return 1
    print(
        f"recorded {total} messages on {len(recorder.sink.counts)} keys to {files}; shed {shed} camera frames",
        flush=True,
    )
    return 0


def _record_counters(svc: Service, recorder: Recorder, prefix: str) -> None:
    from schemas import topics

    own = {topics.STATUS.key(prefix, service="recorder"), topics.ERROR.key(prefix, service="recorder")}
    svc.gauges(
        {
            "recorded": sum(n for k, n in recorder.sink.counts.items() if k not in own),
            "rejected_recorded": sum(recorder.sink.rejected.values()),
            "viz_skipped": recorder.sink.viz_skipped,
            **recorder.counters(),
        }
    )


# ---------------------------------------------------------------------------------------------- info


def add_info_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true", help="machine-readable output")


def run_info(args: argparse.Namespace) -> int:
    from services import mcapfile

    try:
        d = mcapfile.info(args.file)
    except mcapfile.RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(d, indent=2) if args.json else mcapfile.format_info(d))
    return 0


# ---------------------------------------------------------------------------------------------- replay


def _remap(text: str) -> tuple[str, str]:
    src, sep, dst = text.partition(":")
    if not sep or not src or not dst:
        raise argparse.ArgumentTypeError(f"--remap wants FROM:TO, got {text!r}")
    return src, dst


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    p.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument("--topics", nargs="+", default=[], metavar="KEYEXPR")
    p.add_argument("--remap", action="append", type=_remap, default=[], metavar="FROM:TO")
    p.add_argument("--linger", type=float, default=1.0, help="seconds to stay connected after the last message")
    p.add_argument("--through-services", action="store_true", help="re-run the camera clouds through the services")
    p.add_argument("--dry-run", action="store_true", help="read and check the file, say what would be published")
    p.add_argument("--ignore-crc", action="store_true", help="replay a file whose chunks fail their CRC check")
    _add_regression_arguments(p)
    p.add_argument(
        "--wait-for",
        action="append",
        default=[],
        metavar="NAME",
        help="wait for NAME's liveliness token before publishing (repeatable)",
    )
    add_bus_arguments(p)


def _add_regression_arguments(p: argparse.ArgumentParser) -> None:
    """``--through-services``' own flags (services/app/regression.py)."""
    p.add_argument("--write", type=Path, help="record the replayed run to this MCAP file")
    p.add_argument("--downsample", type=int, default=1, metavar="N", help="keep every N-th row/column of clouds")
    p.add_argument("--max-clouds", type=int, metavar="N", help="replay only the last N camera clouds")
    p.add_argument("--workdir", type=Path, help="where the services' logs go (default: a temporary folder, removed)")
    p.add_argument("--quiet", action="store_true")
    add_service_config_arguments(p)


def run_replay(args: argparse.Namespace) -> int:
    if args.through_services:
        from services.app.regression import run_regression

        return run_regression(args)
    from services import mcapfile
    from services.replay import ReplayOptions, dry_run, replay
    from services.runtime import Service, install_stop_signals

    options = ReplayOptions(
        path=args.file,
        rate=args.rate,
        loop=args.loop,
        start_offset=args.start_offset,
        key_exprs=tuple(args.topics),
        remap=tuple(args.remap),
        check_crc=not args.ignore_crc,
    )
    try:
        if not args.ignore_crc:
            mcapfile.info(args.file)  # the whole file checked before anything is published
        if args.dry_run:
            counts = dry_run(options)
            for topic, n in sorted(counts.items()):
                print(f"  {topic}  {n}")
            print(f"would replay {sum(counts.values())} messages on {len(counts)} topics from {args.file}")
            return 0
    except (mcapfile.RecordingError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    settings = settings_from_args(args)
    with Service("replay", settings) as svc:
        if args.wait_for:
            alive = svc.liveliness()
            if not alive.wait_for(set(args.wait_for), timeout=30.0):
                print(f"error: {sorted(set(args.wait_for) - alive.alive)} not alive after 30 s", file=sys.stderr)
                return 1
        svc.announce()
        install_stop_signals(svc.stop_event)
        try:
            sent = replay(svc.session, options, stop=svc.stop_event)
        except (mcapfile.RecordingError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        # Closing a session can drop what is still queued in it: give the last messages time to leave.
        svc.stop_event.wait(args.linger)
    print(f"replayed {sent} messages from {args.file}", flush=True)
    return 0


# ---------------------------------------------------------------------------------------------- recover


def add_recover_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("broken", type=Path)
    p.add_argument("fixed", type=Path)
    p.add_argument("--json", action="store_true")


def run_recover(args: argparse.Namespace) -> int:
    from services import mcapfile

    try:
        report = mcapfile.recover(args.broken, args.fixed)
    except mcapfile.RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({**report.__dict__, "bytes_lost": report.bytes_lost}))
    else:
        print(report.summary())
    if report.messages == 0:
        print(f"error: nothing recovered from {args.broken}", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------------------------- schemas


def add_schemas_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="directory to write <Schema>.json into")


def run_schemas(args: argparse.Namespace) -> int:
    from schemas import codec
    from schemas.messages import MESSAGE_TYPES

    args.out.mkdir(parents=True, exist_ok=True)
    for model in MESSAGE_TYPES:
        path = args.out / f"{model.SCHEMA}.json"
        path.write_text(json.dumps(codec.json_schema(model), indent=2) + "\n")
    print(f"wrote {len(MESSAGE_TYPES)} schemas to {args.out}")
    return 0
