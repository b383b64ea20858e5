"""Seeded fuzz of the recording readers: mutated MCAP files through `info`, `replay --dry-run` and `recover`.

    python benchmarks/bench_fuzz_mcap.py [--quick] [--files 1000] [--seed 15] [--timeout 20]

Seeds are real recordings written by the recorder's own sink (states, statuses, small camera clouds, their
Foxglove views, a rejected message and a shed-frame marker; no compression, lz4 and zstd; small and large
chunks) and, for one file in ten, the sample mission `recordings/short_pipe.mcap`. Each file gets one to three
mutations, seeded: flipped bytes, a record's length or size field set to an extreme value, a cut, inserted or
deleted bytes, a zeroed range, a chunk of another file spliced in. Every command runs in-process through
`services.app.cli.main` under an alarm (a hang is a call still running after `--timeout` s). Counted: tracebacks
(any exception escaping a command, or "Traceback" in its output), hangs, exit codes, and the process's peak RSS
during each call (VmHWM, reset before each call through /proc/self/clear_refs).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import signal
import statistics
import sys
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from factories import agent_state, camera_cloud, service_status  # noqa: E402

from schemas import codec, topics  # noqa: E402
from services import bus  # noqa: E402
from services.app import cli  # noqa: E402
from services.recorder import McapSink, RecordOptions  # noqa: E402
from services.recordqueue import ShedMarker  # noqa: E402

EXTREMES = [0, 1, 2**31, 2**32 - 1, 2**63 - 1, 2**63, 2**64 - 1, 1_500_000_000, 10**12]


def seeds(tmp: Path) -> list[bytes]:
    out = []
    for i, (comp, chunk) in enumerate(
        [("none", 2_000), ("none", 64_000), ("lz4", 3_000), ("zstd", 3_000), ("zstd", 10**6)]
    ):
        path = tmp / f"seed{i}.mcap"
        sink = McapSink(RecordOptions(out=path, compression=comp, chunk_size=chunk), "f")
        t = 1_700_000_000_000_000_000
        for k in range(12):
            for key, msg in (
                (topics.STATE.key("f", vehicle="alpha"), agent_state(k)),
                (topics.STATUS.key("f", service="planner"), service_status(k)),
            ):
                sink.write(bus.RawSample(key, codec.encode(msg), codec.encoding_of(msg), t + k * 10**8, None))
            if k % 4 == 0:
                cloud = camera_cloud(k, width=32, height=24, seq=k)
                sink.write(
                    bus.RawSample(
                        topics.CAMERA.key("f", vehicle="alpha"),
                        codec.encode(cloud),
                        codec.encoding_of(cloud),
                        t + k * 10**8 + 1,
                        None,
                    )
                )
        sink.write(bus.RawSample(topics.PLAN.key("f"), b"{not json", "application/json", t + 2 * 10**9, None))
        sink.write_shed(ShedMarker(topics.CAMERA.key("f", vehicle="beta"), t + 2 * 10**9 + 1, t, 3, 6_600_000, "lag"))
        sink.close()
        out.append(path.read_bytes())
    return out


def mutate(data: bytes, rng: random.Random, others: list[bytes]) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        if not b:
            b = bytearray(rng.randbytes(rng.randint(1, 64)))
            continue
        kind = rng.choice(["flip", "field", "field", "cut", "insert", "delete", "zero", "splice", "byte"])
        at = rng.randrange(len(b))
        if kind == "flip":
            for j in range(at, min(len(b), at + rng.randint(1, 64))):
                b[j] ^= 1 << rng.randrange(8)
        elif kind == "field":  # 8 or 4 little-endian bytes at a random offset: lengths, sizes, times, counts
            width = rng.choice([8, 4])
            value = rng.choice(EXTREMES) % (2 ** (8 * width))
            b[at : at + width] = value.to_bytes(width, "little")
        elif kind == "cut":
            del b[at:]
        elif kind == "insert":
            b[at:at] = rng.randbytes(rng.randint(1, 32))
        elif kind == "delete":
            del b[at : at + rng.randint(1, 32)]
        elif kind == "zero":
            b[at : at + rng.randint(1, 4096)] = bytes(min(len(b) - at, rng.randint(1, 4096)))
        elif kind == "splice":
            other = rng.choice(others)
            start = rng.randrange(len(other))
            b[at:at] = other[start : start + rng.randint(16, 4096)]
        else:
            b[at] = rng.randrange(256)
    return bytes(b)


class Hang(Exception):
    pass


def _alarm(_signum: int, _frame: object) -> None:
    raise Hang()


def _peak_reset() -> None:
    with contextlib.suppress(OSError), open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _peak_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@dataclass
class Result:
    files: int = 0
    calls: int = 0
    tracebacks: list[str] = field(default_factory=list)
    hangs: list[str] = field(default_factory=list)
    rcs: Counter[str] = field(default_factory=Counter)
    peak_mb: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)


def run_one(argv: list[str], timeout: float, res: Result, label: str) -> None:
    out, err = io.StringIO(), io.StringIO()
    _peak_reset()
    t0 = time.perf_counter()
    signal.alarm(int(timeout))
    rc: object = None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = cli.main(argv)
    except Hang:
        res.hangs.append(f"{label}: {argv[0]} still running after {timeout:g} s")
    except SystemExit as exc:  # argparse; not expected here
        rc = exc.code
    except BaseException:
        res.tracebacks.append(f"{label}: {argv[0]}: {traceback.format_exc(limit=3)[-600:]}")
    finally:
        signal.alarm(0)
    res.seconds.append(time.perf_counter() - t0)
    res.peak_mb.append(_peak_mb())
    res.calls += 1
    text = out.getvalue() + err.getvalue()
    if "Traceback" in text:
        res.tracebacks.append(f"{label}: {argv[0]} printed a traceback: {text[-600:]}")
    res.rcs[f"{argv[0]} rc={rc}"] += 1


def fuzz(n: int, seed: int, timeout: float, tmp: Path) -> Result:
    rng = random.Random(seed)
    base = seeds(tmp)
    sample = ROOT / "recordings" / "short_pipe.mcap"
    big = sample.read_bytes() if sample.exists() else base[0]
    res = Result()
    signal.signal(signal.SIGALRM, _alarm)
    path, fixed = tmp / "fuzzed.mcap", tmp / "fixed.mcap"
    control = Result()  # the unmutated seeds must pass every command: the readers do not refuse everything
    for i, data in enumerate(base):
        path.write_bytes(data)
        for argv in (["info", str(path)], ["replay", str(path), "--dry-run"], ["recover", str(path), str(fixed)]):
            run_one(argv, timeout, control, f"seed {i}")
    if set(control.rcs) != {"info rc=0", "replay rc=0", "recover rc=0"} or control.tracebacks:
        raise SystemExit(f"an unmutated seed fails: {dict(control.rcs)} {control.tracebacks[:1]}")
    for i in range(n):
        src = big if rng.random() < 0.1 else rng.choice(base)
        path.write_bytes(mutate(src, rng, base))
        label = f"file {i} (seed {seed})"
        for argv in (["info", str(path)], ["replay", str(path), "--dry-run"], ["recover", str(path), str(fixed)]):
            run_one(argv, timeout, res, label)
        res.files += 1
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="25 files")
    ap.add_argument("--files", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--timeout", type=float, default=20.0)
    a = ap.parse_args()
    n = 25 if a.quick else a.files
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        res = fuzz(n, a.seed, a.timeout, Path(tmp))
        wall = time.monotonic() - t0
    print(f"fuzzed {res.files} mutated MCAP files (seed {a.seed}), {res.calls} command runs in {wall:.0f} s")
    print(f"tracebacks: {len(res.tracebacks)}")
    print(f"hangs: {len(res.hangs)}")
    print(f"peak RSS per run: median {statistics.median(res.peak_mb):.0f} MB, max {max(res.peak_mb):.0f} MB")
    print(f"time per run: median {statistics.median(res.seconds) * 1e3:.0f} ms, max {max(res.seconds):.2f} s")
    print("exit codes: " + ", ".join(f"{k} x{v}" for k, v in sorted(res.rcs.items())))
    for line in (res.tracebacks + res.hangs)[:10]:
        print("  " + line)
    if res.tracebacks or res.hangs or max(res.peak_mb) >= 500:
        sys.exit(1)


if __name__ == "__main__":
    main()
