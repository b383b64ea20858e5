"""``twingrasp viz``: the foxglove-sdk WebSocket server speaks to a plain client, and the layout file is current."""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import select
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from schemas import topics
from schemas.arrays import PackedPoints
from schemas.messages import AssignmentStatus, GraspAssignment, PipeCloud
from services import viz, viz_cli, viz_live

PREFIX = "tgvizlive"
ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data" / "foxglove"
PROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")  # foxglove-sdk 0.30 speaks the first
DEADLINE = 20.0  # [s] for anything to arrive


class Client:
    """The smallest WebSocket client the test needs: handshake, read frames, send masked text frames."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=DEADLINE)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {', '.join(PROTOCOLS)}\r\n\r\n"
            ).encode()
        )
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self._recv()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        lines = head.decode().split("\r\n")
        self.status = lines[0]
        self.headers = {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:])}

    def _recv(self) -> bytes:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise ConnectionError("server closed the connection")
        return chunk

    def _exact(self, n: int) -> bytes:
        while len(self.buf) < n:
            self.buf += self._recv()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def ready(self, timeout: float) -> bool:
        return bool(self.buf) or bool(select.select([self.sock], [], [], timeout)[0])

    def frame(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next (unmasked, unfragmented) server frame."""
        b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._exact(8))[0]
        return b0 & 0x0F, self._exact(n)

    def op(self, name: str) -> dict[str, Any]:
        """The next JSON text message with this ``op``, skipping others."""
        while True:
            opcode, data = self.frame()
            if opcode == 1 and (msg := json.loads(data))["op"] == name:
                return msg

    def send(self, obj: dict[str, Any], opcode: int = 0x1) -> None:
        payload = json.dumps(obj).encode() if obj else b""
        assert len(payload) < 126
        mask = os.urandom(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(bytes([0x80 | opcode, 0x80 | len(payload)]) + mask + masked)

    def close(self) -> None:
        with contextlib.suppress(OSError):  # a close frame, so the server does not log a reset connection
            self.send({}, opcode=0x8)
        self.sock.close()


@pytest.fixture
def live() -> Iterator[tuple[viz_live.LiveView, Client]]:
    view = viz_live.LiveView(PREFIX)
    server = view.start_server("127.0.0.1", 0)
    client = Client(server.port)
    try:
        yield view, client
    finally:
        client.close()
        server.stop()
        view.close()


def pipe_cloud(n: int) -> PipeCloud:
    xyz = np.random.default_rng(3).normal(size=(n, 3))
    points = PackedPoints.from_xyz_rgb(xyz, np.full((n, 3), 200, dtype=np.uint8))
    return PipeCloud(stamp=42, sources=("alpha",), source_stamps=(42,), found=True, points=points, stages=())


def test_a_websocket_client_gets_the_converted_point_cloud(live: tuple[viz_live.LiveView, Client]) -> None:
    view, client = live
    assert client.status.startswith("HTTP/1.1 101"), client.status
    assert client.headers["sec-websocket-protocol"] in PROTOCOLS
    assert client.op("serverInfo")["name"] == f"twingrasp {PREFIX}"

    cloud = pipe_cloud(57)
    view.handle(topics.PIPE.key(PREFIX), cloud)
    (channel,) = client.op("advertise")["channels"]
    assert channel["topic"] == viz.viz_topic(PREFIX, "pipe_cloud")
    assert (channel["schemaName"], channel["schemaEncoding"], channel["encoding"]) == (
        "foxglove.PointCloud",
        "jsonschema",
        "json",
    )
    assert json.loads(channel["schema"]) == viz.FOXGLOVE_SCHEMAS["foxglove.PointCloud"]

    client.send({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]})
    end = time.monotonic() + DEADLINE
    while True:  # the subscription is taken asynchronously: log until a message comes back
        assert time.monotonic() < end, "no message data within the deadline"
        view.handle(topics.PIPE.key(PREFIX), cloud)
        if client.ready(0.1) and (frame := client.frame())[0] == 2:
            break
    data = frame[1]
    assert data[0] == 1 and struct.unpack("<I", data[1:5])[0] == 7  # messageData for subscription 7
    payload = json.loads(data[13:])
    jsonschema.validate(payload, json.loads((DATA / "PointCloud.json").read_text()))
    assert len(base64.b64decode(payload["data"])) // payload["point_stride"] == 57


def test_plans_go_out_converted_and_raw_and_are_resent(live: tuple[viz_live.LiveView, Client]) -> None:
    view, client = live
    client.op("serverInfo")
    plan = GraspAssignment(stamp=9, seq=1, status=AssignmentStatus.INFEASIBLE, reasons=("no pair apart",))
    view.handle(topics.PLAN.key(PREFIX), plan)
    advertised = {}
    while len(advertised) < 2:
        advertised |= {c["topic"]: c for c in client.op("advertise")["channels"]}
    assert advertised[viz.viz_topic(PREFIX, "plan")]["schemaName"] == "foxglove.SceneUpdate"
    assert advertised[topics.PLAN.key(PREFIX)]["schemaName"] == "GraspAssignment"
    assert view.republish() == 2  # the plan's scene and the plan itself


def test_subscriptions_cover_the_mission() -> None:
    view = viz_live.LiveView(PREFIX)
    try:
        keys = {k for k, _, _ in view.subscriptions()}
    finally:
        view.close()
    assert keys == {
        topics.PIPE.key(PREFIX),
        topics.CANDIDATES.key(PREFIX),
        topics.PLAN.key(PREFIX),
        topics.STATE.wildcard(PREFIX),
        topics.STATUS.wildcard(PREFIX),
    }


# ------------------------------------------------------------------------------------------------- layout


def test_the_layout_file_is_the_generated_one() -> None:
    on_disk = json.loads((ROOT / "layouts" / "twingrasp_layout.json").read_text())
    assert on_disk == viz_live.layout_document(topics.DEFAULT_PREFIX)


def test_the_layout_shows_every_drawn_viz_topic() -> None:
    doc = viz_live.layout_document("mission7")
    panels = doc["configById"]
    three_d = panels["3D!twingrasp"]
    assert three_d["followTf"] == "world"
    drawn = {viz.viz_topic("mission7", n) for n, s in viz.VIZ_TOPICS.items() if s != viz.FRAME_TRANSFORMS}
    drawn |= {viz.camera_viz_topic("mission7", v) for v in ("alpha", "beta")}  # the recorder's camera views
    assert set(three_d["topics"]) == drawn
    assert all(t["visible"] for t in three_d["topics"].values())
    assert panels["RawMessages!plan"]["topicPath"] == topics.PLAN.key("mission7")
    leaves = {doc["layout"]["first"], doc["layout"]["second"]["first"], doc["layout"]["second"]["second"]}
    assert leaves == set(panels)


def test_write_layout_command(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    viz_cli.add_arguments(parser)
    args = parser.parse_args(["--write-layout", str(tmp_path / "l.json"), "--prefix", "tg-2"])
    assert args.host == "127.0.0.1"
    assert viz_cli.run(args) == 0
    doc = json.loads((tmp_path / "l.json").read_text())
    series = doc["configById"]["StateTransitions!status"]["paths"]
    assert series[0]["value"] == '"tg-2/assignment/plan".status'  # a '-' needs a quoted topic name


# ----------------------------------------------------------------------------------------------- on the bus


@pytest.mark.service
def test_the_bridge_draws_what_the_mission_publishes(router: str, session: object, prefix: str) -> None:
    from procs import wait_alive

    from services import bus
    from services.runtime import Service
    from services.settings import BusSettings

    view = viz_live.LiveView(prefix)
    server = view.start_server("127.0.0.1", 0)
    client = Client(server.port)
    try:
        with Service(viz_live.NAME, BusSettings(connect=(router,), prefix=prefix)) as svc:
            viz_live.bridge(svc, view, republish=0.0)
            svc.announce()
            wait_alive(session, prefix, viz_live.NAME)
            pub = bus.Publisher(session, topics.PIPE.key(prefix), PipeCloud)  # type: ignore[arg-type]
            try:
                pub.put(pipe_cloud(11))
                advertised: dict[str, Any] = {}  # statuses (forwarded raw) may come first
                while viz.viz_topic(prefix, "pipe_cloud") not in advertised:
                    advertised |= {c["topic"]: c for c in client.op("advertise")["channels"]}
            finally:
                pub.close()
        assert advertised[viz.viz_topic(prefix, "pipe_cloud")]["schemaName"] == "foxglove.PointCloud"
        assert svc.health().counters["rejected"] == 0
    finally:
        client.close()
        server.stop()
        view.close()
