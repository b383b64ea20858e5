"""``--config`` never widens exposure, is read with a size limit, and its errors never echo its contents."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from procs import Process, free_port, wait_port

from services.settings import BusConfigError, BusSettings, listen_endpoints


def _conf(tmp: Path, text: str, mode: str | None = None) -> dict[str, object]:
    p = tmp / "z.json5"
    p.write_text(text)
    c = BusSettings(mode=mode, config_file=p).zenoh_config()
    return {k: json.loads(c.get_json(k)) for k in ("mode", "scouting/multicast/enabled", "listen/endpoints")}


def test_empty_config_keeps_scouting_off_and_loopback(tmp_path: Path) -> None:
    got = _conf(tmp_path, "{}")
    assert got == {"mode": "peer", "scouting/multicast/enabled": False, "listen/endpoints": ["tcp/127.0.0.1:0"]}
    got = _conf(tmp_path, "{}", mode="router")
    assert got["scouting/multicast/enabled"] is False and got["listen/endpoints"] == ["tcp/127.0.0.1:0"]


def test_what_the_file_sets_explicitly_is_kept(tmp_path: Path) -> None:
    got = _conf(
        tmp_path, "{mode: 'router', scouting: {multicast: {enabled: true}}, listen: {endpoints: ['tcp/127.0.0.1:7']}}"
    )
    assert got == {"mode": "router", "scouting/multicast/enabled": True, "listen/endpoints": ["tcp/127.0.0.1:7"]}


def test_oversized_config_refused(tmp_path: Path) -> None:
    p = tmp_path / "big.json5"
    p.write_text("{" + " " * 300_000 + "}")
    with pytest.raises(BusConfigError, match="more than the limit"):
        BusSettings(config_file=p).zenoh_config()


@pytest.mark.parametrize(
    "text", ["{ password: 'hunter2-secret' ", "{ unknownkey: 'hunter2-secret' }", "[ 'hunter2-secret' ]"]
)
def test_config_errors_do_not_echo_contents(tmp_path: Path, text: str) -> None:
    p = tmp_path / "bad.json5"
    p.write_text(text)
    with pytest.raises(BusConfigError) as info:
        BusSettings(config_file=p).zenoh_config()
    assert "hunter2" not in str(info.value) and str(p) in str(info.value)


def test_listen_endpoints_reports_the_configured_ones() -> None:
    assert listen_endpoints(BusSettings(mode="router", listen=("tcp/127.0.0.1:9",))) == ["tcp/127.0.0.1:9"]


def _wait_for_line(proc: Process, text: str, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.popen.poll() is None:
        if text in proc.stdout:
            return True
        time.sleep(0.05)  # polling the process's log file, with a deadline
    return text in proc.stdout


@pytest.mark.service
@pytest.mark.parametrize("how", ["flag", "file"])
def test_router_prints_what_it_listens_on(tmp_path: Path, how: str) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    conf = tmp_path / "z.json5"
    conf.write_text("{}" if how == "flag" else json.dumps({"listen": {"endpoints": [endpoint]}}))
    proc = Process(["router", "--config", str(conf), *(["--listen", endpoint] if how == "flag" else [])], tmp_path, how)
    try:
        wait_port(port)
        assert _wait_for_line(proc, f"twingrasp router listening on {endpoint}"), proc.stdout + proc.stderr
    finally:
        proc.stop()


@pytest.mark.service
def test_router_refuses_a_bad_config_with_a_clear_line(tmp_path: Path) -> None:
    conf = tmp_path / "z.json5"
    conf.write_text("{ secret: 'hunter2'")
    proc = Process(["router", "--config", str(conf)], tmp_path, "bad")
    assert proc.wait(30) == 2
    assert "is not valid JSON5" in proc.stderr and "hunter2" not in proc.stderr + proc.stdout
