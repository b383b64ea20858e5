"""``twingrasp demo``: the flags of the simulated mission; the mission itself is :mod:`services.app.demo`."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from agents.missions import mission_names
    from services.app.config_flags import add_service_config_arguments

    p.add_argument("--scenario", default="clean", help=f"mission: {', '.join(mission_names())} or a TOML file")
    p.add_argument("--out", type=Path, help="recording (default out/demo-<scenario>.mcap)")
    p.add_argument("--timeout", type=float, default=240.0, help="give up after this many seconds")
    p.add_argument("--prefix", default="twingrasp", help="key prefix of the mission")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--secure",
        action="store_true",
        help="mutual TLS and access control by certificate (a fresh CA in the log directory)",
    )
    add_service_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    from services.app.demo import run_mission

    return run_mission(args)
