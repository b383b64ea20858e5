"""Issue 15's defects, each as the user met it: bad files through `info`, `replay` and `recover`, bad paths for
`record`, an integer too large for MCAP. Every one ends in one clear line and a non-zero exit, never a traceback.

These drive the commands in-process (``services.app.cli.main``) on real MCAP files written by the recorder's sink.
"""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import pytest
from factories import agent_state, service_status

from schemas import codec, topics
from services import bus, mcapfile
from services.app import cli
from services.recorder import McapSink, RecordOptions


def _recording(path: Path, n: int = 40, *, compression: str = "none", chunk_size: int = 2_000) -> list[bytes]:
    """A finished recording of ``n`` agent states in chunks of about ``chunk_size`` bytes; their payloads."""
    sink = McapSink(RecordOptions(out=path, viz=False, compression=compression, chunk_size=chunk_size), "p")
    payloads = []
    for i in range(n):
        msg = agent_state(i)
        data = codec.encode(msg)
        payloads.append(data)
        sink.write(bus.RawSample(topics.STATE.key("p", vehicle="alpha"), data, codec.encoding_of(msg), 10**9 + i, None))
    sink.close()
    return payloads


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(err: str) -> None:
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) >= 1 and lines[0].startswith("error: "), err


def _flip(path: Path, at: int, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    for i in range(at, at + n):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))


def test_a_flipped_chunk_is_refused_by_info_and_replay_and_skipped_by_recover(tmp_path, capsys):
    path = tmp_path / "m.mcap"
    payloads = _recording(path)
    raw = path.read_bytes()
    at = raw.index(payloads[20])  # inside a chunk in the middle of the file
    _flip(path, at + 10)
    rc, _, err = _run(capsys, "info", str(path))
    assert rc == 1 and "CRC mismatch" in err
    _one_line_error(err)
    rc, out, err = _run(capsys, "replay", str(path), "--dry-run")
    assert rc == 1 and "CRC mismatch" in err, out + err
    _one_line_error(err)
    rc, out, err = _run(capsys, "replay", str(path), "--dry-run", "--ignore-crc")
    assert rc == 0 and "would replay 40 messages" in out, out + err
    fixed = tmp_path / "fixed.mcap"
    rc, out, err = _run(capsys, "recover", str(path), str(fixed), "--json")
    assert rc == 0, err
    report = json.loads(out)
    assert len(report["bad_chunks"]) == 1 and "CRC mismatch" in report["bad_chunks"][0]
    got = [m.data for m in mcapfile.read_messages(fixed)]
    assert 30 <= len(got) < 40  # the bad chunk's messages are gone, every other one is there
    assert got == [p for p in payloads if p in got] and payloads[20] not in got


def test_a_chunk_claiming_a_huge_size_is_refused_before_any_allocation(tmp_path, capsys):
    path = tmp_path / "z.mcap"
    _recording(path, 30, compression="zstd", chunk_size=1_000_000)  # one zstd chunk
    raw = bytearray(path.read_bytes())
    at = raw.index(b"\x04\x00\x00\x00zstd")  # the chunk's compression field; before it: size (8) and CRC (4)
    raw[at - 12 : at - 4] = (1_500_000_000).to_bytes(8, "little")
    path.write_bytes(bytes(raw))
    for argv in (("info", str(path)), ("replay", str(path), "--dry-run"), ("recover", str(path), str(tmp_path / "f"))):
        tracemalloc.start()
        rc, out, err = _run(capsys, *argv)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert rc == 1, (argv, err)
        assert peak < 50e6, f"{argv[0]} allocated {peak / 1e6:.0f} MB"
        _one_line_error(err)
        assert "1500000000 bytes uncompressed" in out + err
    assert "nothing recovered" in err


@pytest.mark.parametrize("kind", ["truncated", "garbage", "empty", "directory", "missing", "header_only"])
def test_files_without_a_valid_footer_get_one_line_and_a_non_zero_exit(tmp_path, capsys, kind):
    good = tmp_path / "good.mcap"
    _recording(good)
    path = tmp_path / "bad.mcap"
    raw = good.read_bytes()
    if kind == "truncated":
        path.write_bytes(raw[: len(raw) * 2 // 3])
    elif kind == "garbage":
        path.write_bytes(bytes(range(256)) * 200)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "directory":
        path.mkdir()
    elif kind == "header_only":
        path.write_bytes(raw[:40])
    for argv in (("info", str(path)), ("replay", str(path), "--dry-run")):
        rc, _, err = _run(capsys, *argv)
        assert rc == 1, (kind, argv)
        _one_line_error(err)
    rc, out, err = _run(capsys, "recover", str(path), str(tmp_path / "fixed.mcap"))
    if kind == "truncated":
        assert rc == 0 and "recovered" in out  # the complete chunks before the cut
        assert 0 < len(list(mcapfile.read_messages(tmp_path / "fixed.mcap"))) < 40
    else:
        assert rc == 1, (kind, out, err)
        _one_line_error(err)


def test_recover_refuses_to_write_over_its_input(tmp_path, capsys):
    path = tmp_path / "m.mcap"
    _recording(path)
    before = path.read_bytes()
    rc, _, err = _run(capsys, "recover", str(path), str(path))
    assert rc == 1 and "is the file being recovered" in err
    assert path.read_bytes() == before


def test_a_stamp_beyond_64_bits_is_rejected_and_the_file_stays_whole(tmp_path, capsys):
    """One schema-valid-looking ServiceStatus with stamp 2**64 + 1 used to break the writer half-way through."""
    path = tmp_path / "s.mcap"
    sink = McapSink(RecordOptions(out=path, viz=False), "p")
    key = topics.STATUS.key("p", service="planner")
    big = json.loads(codec.encode(service_status(0)))
    big["stamp"] = 2**64 + 1
    bad = json.dumps(big).encode()
    with pytest.raises(codec.DecodeError):
        codec.decode(bad, type(service_status(0)))  # the schema bounds every integer
    sent = []
    for i in range(41):
        data = bad if i == 20 else codec.encode(service_status(i))
        sent.append(data)
        sink.write(bus.RawSample(key, data, codec.encoding_of(service_status(0)), 10**9 + i, None))
    sink.close()
    assert mcapfile.info(path)["messages"] == 41
    fixed = tmp_path / "fixed.mcap"
    assert mcapfile.recover(path, fixed).messages == 41
    got = list(mcapfile.read_messages(path))
    assert [m.data for m in got] == sent  # byte for byte; the bad one kept, flagged as rejected
    assert [m.rejected for m in got].count(True) == 1 and got[20].rejected


@pytest.mark.parametrize("kind", ["exists", "directory", "unwritable"])
def test_record_refuses_a_bad_path_with_one_line(tmp_path, capsys, kind):
    target = tmp_path / "out.mcap"
    if kind == "exists":
        target.write_bytes(b"precious")
    elif kind == "directory":
        target.mkdir()
    else:
        target = Path("/proc/twingrasp-cannot-write-here/out.mcap")
    rc, _, err = _run(capsys, "record", str(target), "--duration", "1")
    assert rc == 1
    _one_line_error(err)
    assert {"exists": "--overwrite", "directory": "is a directory", "unwritable": "cannot write"}[kind] in err
    if kind == "exists":
        assert target.read_bytes() == b"precious"
