"""``twingrasp viz``: the live Foxglove view's flags and its run (the view is :mod:`services.viz_live`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.settings import add_bus_arguments, settings_from_args

DEFAULT_HOST = "127.0.0.1"  # the WebSocket is not exposed beyond the machine unless asked
DEFAULT_PORT = 8765


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=DEFAULT_HOST, help="WebSocket bind address (default %(default)s)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="WebSocket port, 0 = any free (%(default)s)")
    parser.add_argument(
        "--republish", type=float, default=2.0, help="resend the latest pipe/candidates/plan every N s, 0 = never"
    )
    parser.add_argument(
        "--write-layout", type=Path, metavar="FILE", help="write the Foxglove layout for --prefix to FILE and exit"
    )
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.viz_live import layout_document, main

    if args.write_layout is not None:
        args.write_layout.write_text(json.dumps(layout_document(args.prefix), indent=2) + "\n")
        print(f"twingrasp viz: wrote the layout for prefix {args.prefix!r} to {args.write_layout}")
        return 0
    main(settings_from_args(args), args.host, args.port, args.republish)
    return 0
