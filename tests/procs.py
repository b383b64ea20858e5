"""Helpers for service-level tests: the product's process wrapper, free ports, waiting with deadlines."""

from __future__ import annotations

from pathlib import Path

from services import bus
from services.app.process import Process, free_port, wait_port

__all__ = ["ROOT", "Process", "free_port", "start", "wait_alive", "wait_port"]

ROOT = Path(__file__).resolve().parents[1]


def start(procs: list[Process], tmp: Path, name: str, args: list[str], *, module: bool = True) -> Process:
    p = Process(args, tmp, name, module=module)
    procs.append(p)
    return p


def wait_alive(session: object, prefix: str, *names: str, timeout: float = 30.0) -> None:
    """Block until every name holds its liveliness token."""
    alive = bus.Liveliness(session, prefix)  # type: ignore[arg-type]
    try:
        assert alive.wait_for(set(names), timeout), f"{set(names) - alive.alive} not alive after {timeout} s"
    finally:
        alive.close()
