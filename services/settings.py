"""Connection settings shared by every command: turn --mode/--connect/--listen/--config into a Zenoh config.

The default is a peer on loopback with multicast scouting off: nothing leaves the machine unless asked.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas.topics import DEFAULT_PREFIX


@dataclass(frozen=True)
class BusSettings:
    """How a process joins the mission's Zenoh network."""

    mode: str | None = None  # peer | client | router; None: client when connecting to endpoints, else peer
    connect: tuple[str, ...] = ()  # e.g. ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()  # e.g. ("tcp/127.0.0.1:7447",); default: an ephemeral loopback port
    config_file: Path | None = None  # a Zenoh JSON5 config file; the flags above override it
    prefix: str = DEFAULT_PREFIX
    extra: dict[str, Any] = field(default_factory=dict)  # further "path": json-value overrides

    def zenoh_config(self) -> Any:
        """A ``zenoh.Config`` for these settings."""
        import zenoh

        conf = zenoh.Config.from_file(str(self.config_file)) if self.config_file else zenoh.Config()
        mode = self.resolved_mode
        if mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {mode!r}")
        if not self.config_file or self.mode is not None:
            conf.insert_json5("mode", json.dumps(mode))
        if not self.config_file:
            conf.insert_json5("scouting/multicast/enabled", "false")
            listen = list(self.listen) or (["tcp/127.0.0.1:0"] if mode != "client" else [])
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        elif self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        for path, value in self.extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf

    @property
    def resolved_mode(self) -> str:
        """A process that connects to endpoints (a router) is its client, so everything it sends goes through
        the router to every subscriber the router knows, the recorder included, from its first message on."""
        if self.mode is not None:
            return self.mode
        return "client" if self.connect and not self.listen else "peer"

    def with_prefix(self, prefix: str) -> BusSettings:
        return BusSettings(self.mode, self.connect, self.listen, self.config_file, prefix, dict(self.extra))


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every twingrasp command shares."""
    group = parser.add_argument_group("Zenoh network")
    group.add_argument(
        "--mode",
        choices=("peer", "client", "router"),
        default=None,
        help="Zenoh mode (default: client with --connect, else peer)",
    )
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (default: an ephemeral port on 127.0.0.1)",
    )
    group.add_argument("--config", dest="zenoh_config", type=Path, help="a Zenoh JSON5 config file")
    group.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix of the mission (default %(default)s)")


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    return BusSettings(
        mode=args.mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.zenoh_config,
        prefix=args.prefix,
    )
