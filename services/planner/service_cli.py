"""``twingrasp planner``: the planner service's flags and its run (the service is ``service.py``).

Kept apart from the service so that ``twingrasp planner --help`` loads neither numpy nor the fit.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.settings import add_bus_arguments, settings_from_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner-config", type=Path, help="planner config (TOML or JSON)")
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    from services.planner.config import PlannerConfig, load_config
    from services.planner.service import main

    main(settings_from_args(args), load_config(args.planner_config) if args.planner_config else PlannerConfig())
    return 0
