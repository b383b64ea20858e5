"""``twingrasp campaign``'s flags; the run imports the campaign only when it runs."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Run N seeded random missions in the simulated tank and judge each grasp against the ground truth; "
        "writes campaign.json, campaign.md and failures.png to --out."
    )
    p.add_argument("--missions", type=int, default=100, metavar="N", help="missions to draw (default 100)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--jobs", type=int, default=1, metavar="J",
                   help="processes for the in-process missions; as many missions run through the bus at once")
    p.add_argument(
        "--through-bus", type=int, default=0, metavar="K",
        help="run the first K missions again through the real bus (router, services and agents as processes) "
        "and require the same outcomes",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from services.app.campaign.campaign import run as run_campaign

    return run_campaign(args)
