"""Connection settings shared by every command: turn --mode/--connect/--listen/--config into a Zenoh config.

The default is a peer on loopback with multicast scouting off: nothing leaves the machine unless asked.

A ``--config`` file never widens that silently: multicast scouting stays off and the listeners stay on
loopback unless the file itself sets ``scouting.multicast.enabled`` or ``listen.endpoints``. The file is read
with a size limit, and an error about it names the file and the place, never its contents (a config holds
key paths and, when secured, certificate paths).
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas.prefix import DEFAULT_PREFIX
from services.errors import TwingraspError

MAX_CONFIG_BYTES = 256 * 1024  # a Zenoh config is a few kB; anything larger is not one


class BusConfigError(TwingraspError):
    """A Zenoh config file that cannot be used; the message names the file, never its contents."""


def read_config_file(path: Path, max_bytes: int = MAX_CONFIG_BYTES) -> dict[str, Any]:
    """The JSON5 object in ``path`` (BusConfigError when unreadable, too large, not JSON5 or not an object)."""
    import json5

    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise BusConfigError(f"Zenoh config {path} is {size} bytes, more than the limit of {max_bytes}")
        with open(path, "rb") as f:
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise BusConfigError(f"cannot read Zenoh config {path}: {exc.strerror or type(exc).__name__}") from None
    if len(raw) > max_bytes:
        raise BusConfigError(f"Zenoh config {path} is more than the limit of {max_bytes} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BusConfigError(f"Zenoh config {path} is not UTF-8 (byte {exc.start})") from None
    try:
        data = json5.loads(text)
    except Exception as exc:  # json5 raises ValueError subclasses whose text quotes the input: not passed on
        m = re.search(r":(\d+)\b", str(exc))
        where = f" (near line {m.group(1)})" if m else ""
        raise BusConfigError(f"Zenoh config {path} is not valid JSON5{where}") from None
    if not isinstance(data, dict):
        raise BusConfigError(f"Zenoh config {path} must hold one JSON5 object, got a {type(data).__name__}")
    return data


def _sets(data: dict[str, Any], path: str) -> bool:
    """Whether the config object sets the slash-separated ``path`` explicitly."""
    node: Any = data
    for part in path.split("/"):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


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

        data: dict[str, Any] = {}
        conf = zenoh.Config()
        if self.config_file:
            data = read_config_file(Path(self.config_file))
            try:
                conf = zenoh.Config.from_json5(json.dumps(data))
            except Exception as exc:  # Zenoh's message may quote the file: name the file and the failure only
                raise BusConfigError(
                    f"Zenoh refused the config {self.config_file} ({type(exc).__name__}: an unknown key or a value "
                    "of the wrong type)"
                ) from None
        mode = self.resolved_mode
        if mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {mode!r}")
        if self.mode is not None or not _sets(data, "mode"):
            conf.insert_json5("mode", json.dumps(mode))
        else:
            mode = str(data["mode"])
        if not _sets(data, "scouting/multicast/enabled"):
            conf.insert_json5("scouting/multicast/enabled", "false")
        if self.listen or not _sets(data, "listen/endpoints"):
            listen = list(self.listen) or (["tcp/127.0.0.1:0"] if mode != "client" else [])
            conf.insert_json5("listen/endpoints", json.dumps(listen))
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

    def shared_memory(self) -> bool:
        """Whether this process's Zenoh config leaves shared memory on (Zenoh's default), so that its publishers
        may write packed payloads into a pool of their own."""
        return json.loads(self.zenoh_config().get_json("transport/shared_memory/enabled")) is True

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


def listen_endpoints(settings: BusSettings) -> list[str]:
    """The endpoints a session opened with these settings listens on (as configured)."""
    value = json.loads(settings.zenoh_config().get_json("listen/endpoints"))
    if isinstance(value, dict):  # per-mode endpoints: {"router": [...], "peer": [...]}
        value = value.get(settings.resolved_mode, [])
    return [str(v) for v in value]
