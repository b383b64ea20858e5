"""``twingrasp viz``: a live Foxglove view of a mission over the Foxglove WebSocket protocol (foxglove-sdk).

    twingrasp viz [--host 127.0.0.1] [--port 8765] [--prefix twingrasp] [--connect tcp/HOST:7447]

then, in Foxglove, *Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765*, and import
``layouts/twingrasp_layout.json`` (``twingrasp viz --write-layout FILE`` writes it for another prefix).

The bridge subscribes to the mission (pipe, candidates, plan, vehicle states, service statuses), converts each
message with :func:`services.viz.to_foxglove`, and logs the result on foxglove-sdk channels named like the
recording's viz channels. Plans, statuses and states also go out unconverted on their own keys, so the layout's
raw-message and status panels work live as on a recording. The WebSocket protocol does not latch, so the
latest pipe, candidates and plan are sent again every ``--republish`` seconds for clients that join late.
The WebSocket binds to 127.0.0.1 unless ``--host`` says otherwise. foxglove-sdk 0.30 speaks the
``foxglove.sdk.v1`` subprotocol only; a client that offers just the older ``foxglove.websocket.v1`` is refused.
"""

from __future__ import annotations

import json
import re
import threading
import time
from typing import Any

from schemas import codec, topics
from schemas.messages import AgentState, GraspAssignment, GraspCandidates, Message, PipeCloud, ServiceStatus
from services.viz import FOXGLOVE_SCHEMAS, camera_viz_topic, to_foxglove, viz_topic

NAME = "viz_bridge"  # service name: its status is <prefix>/viz_bridge/status, apart from the viz/** topics
RAW_TOPICS = (topics.PLAN, topics.STATUS, topics.STATE)  # also forwarded as they are
LATCHED = ("pipe_cloud", "pipe_model", "candidates", "plan")  # rare messages, sent again for late clients


class LiveView:
    """foxglove-sdk channels for one mission: log converted (and some raw) messages, resend the rare ones."""

    def __init__(self, prefix: str, *, context: Any = None, raw: bool = True) -> None:
        import foxglove

        self._foxglove = foxglove
        self.prefix = prefix
        self.context = context if context is not None else foxglove.Context()
        self.raw = raw
        self.logged = 0
        self._channels: dict[str, Any] = {}  # topic -> foxglove.Channel
        self._latest: dict[str, bytes] = {}  # latched topic -> last payload (JSON)
        self._latched = {viz_topic(prefix, name) for name in LATCHED} | {topics.PLAN.key(prefix)}
        self._lock = threading.Lock()

    def subscriptions(self) -> list[tuple[str, type[Message], dict[str, Any]]]:
        """(key expression, model, subscribe options) for every input the view draws."""
        p = self.prefix
        newest = {"maxlen": 1}
        newest_per_key = {"maxlen": 1, "per_key": True}
        return [
            (topics.PIPE.key(p), PipeCloud, newest),
            (topics.CANDIDATES.key(p), GraspCandidates, newest),
            (topics.PLAN.key(p), GraspAssignment, {}),
            (topics.STATE.wildcard(p), AgentState, newest_per_key),
            (topics.STATUS.wildcard(p), ServiceStatus, newest_per_key),
        ]

    def start_server(self, host: str, port: int) -> Any:
        """Start the WebSocket server on this view's context; port 0 picks a free one (``server.port``)."""
        return self._foxglove.start_server(name=f"twingrasp {self.prefix}", host=host, port=port, context=self.context)

    def handle(self, key: str, message: Message) -> None:
        """Log what ``message`` draws, and the message itself when it is one of ``RAW_TOPICS``."""
        for vm in to_foxglove(key, message, self.prefix):
            self._log(vm.topic, vm.schema_name, FOXGLOVE_SCHEMAS[vm.schema_name], vm.encode())
        if self.raw:
            topic = topics.topic_for_key(key, self.prefix)
            if topic in RAW_TOPICS and isinstance(message, topic.model):
                self._log(key, topic.model.SCHEMA, codec.json_schema(topic.model), codec.encode(message))

    def republish(self) -> int:
        """Send the latest latched messages again; returns how many."""
        with self._lock:
            latest = [(self._channels[t], data) for t, data in self._latest.items()]
        for channel, data in latest:
            channel.log(data, log_time=time.time_ns())
        return len(latest)

    def _log(self, topic: str, schema_name: str, schema: dict[str, Any], data: bytes) -> None:
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                fg = self._foxglove
                record = fg.Schema(name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode())
                channel = fg.Channel(topic, schema=record, message_encoding="json", context=self.context)
                self._channels[topic] = channel
            if topic in self._latched:
                self._latest[topic] = data
            self.logged += 1
        channel.log(data, log_time=time.time_ns())

    def close(self) -> None:
        with self._lock:
            channels, self._channels = list(self._channels.values()), {}
            self._latest.clear()
        for channel in channels:
            channel.close()


def bridge(svc: Any, view: LiveView, republish: float = 2.0) -> threading.Thread:
    """Subscribe ``view`` to the mission through ``svc`` (a running ``services.runtime.Service``) and start the
    thread that resends the latched messages every ``republish`` seconds (none when 0) until ``svc`` stops."""
    for key_expr, model, options in view.subscriptions():
        svc.subscribe(key_expr, model, view.handle, **options)
    resender = threading.Thread(target=_resend, args=(view, svc.stop_event, republish), name="viz:resend", daemon=True)
    resender.start()
    return resender


def main(settings: Any, host: str, port: int, republish: float = 2.0) -> None:
    from services.runtime import Service

    view = LiveView(settings.prefix)
    server = view.start_server(host, port)
    print(f"twingrasp viz: Foxglove WebSocket on ws://{host}:{server.port} for prefix {settings.prefix!r}", flush=True)
    try:
        with Service(NAME, settings) as svc:
            resender = bridge(svc, view, republish)
            svc.run_until_stopped()
            resender.join(5.0)
    finally:
        server.stop()
        view.close()


def _resend(view: LiveView, stop: threading.Event, period: float) -> None:
    while period > 0 and not stop.wait(period):
        view.republish()


# ------------------------------------------------------------------------------------------------- layout


def _path(topic: str, field: str) -> str:
    """A Foxglove message path; topics with characters outside [A-Za-z0-9_/] are quoted."""
    name = topic if re.fullmatch(r"[A-Za-z0-9_/]+", topic) else json.dumps(topic)
    return f"{name}.{field}"


def layout_document(prefix: str = topics.DEFAULT_PREFIX, vehicles: tuple[str, ...] = ("alpha", "beta")) -> dict:
    """A Foxglove layout (the app's import/export format): 3D view, the plan's raw message, a status timeline."""
    import foxglove.layouts as fl

    scene = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    three_d = fl.ThreeDeeConfig(
        follow_tf="world",
        follow_mode="follow-pose",
        camera_state=fl.ThreeDeeCameraState(
            distance=9.0,
            perspective=True,
            phi=60.0,
            theta_offset=-135.0,
            target=(0.0, 0.0, 0.0),
            target_offset=(2.0, 0.0, 3.0),  # the default scene's pipe centre, NED [m]
            target_orientation=(0.0, 0.0, 0.0, 1.0),
            fovy=45.0,
            near=0.05,
            far=5000.0,
        ),
        topics={
            viz_topic(prefix, "pipe_cloud"): fl.BaseRendererPointCloudTopicSettings(
                visible=True, color_mode="rgba-fields", point_size=3.0
            ),
            **{viz_topic(prefix, name): scene for name in ("pipe_model", "candidates", "plan", "vehicles")},
            **{  # the recorder's views of the (packed) camera clouds; the live view does not draw them
                camera_viz_topic(prefix, v): fl.BaseRendererPointCloudTopicSettings(
                    visible=True, color_mode="rgba-fields", point_size=1.5
                )
                for v in vehicles
            },
        },
        transforms={"frame:world": fl.BaseRendererLayerSettingsTransform(visible=True)},
        layers={
            "grid": fl.BaseRendererGridLayerSettings(
                visible=True,
                layer_id="foxglove.Grid",
                instance_id="grid",
                label="Grid (world x-y, NED)",
                order=1,
                frame_id="world",
                size=10.0,
                divisions=10,
            )
        },
    )
    raw = fl.RawMessagesConfig(topic_path=topics.PLAN.key(prefix), expansion="all")
    series = [
        fl.StateTransitionsSeries(
            value=_path(topics.PLAN.key(prefix), "status"), label="plan", timestamp_method="receiveTime", enabled=True
        )
    ]
    series += [
        fl.StateTransitionsSeries(
            value=_path(topics.STATUS.key(prefix, service=s), "state"),
            label=s,
            timestamp_method="receiveTime",
            enabled=True,
        )
        for s in ("perception", "planner", "assignment")
    ]
    series += [
        fl.StateTransitionsSeries(
            value=_path(topics.STATE.key(prefix, vehicle=v), "phase"),
            label=f"{v} phase",
            timestamp_method="receiveTime",
            enabled=True,
        )
        for v in vehicles
    ]
    statuses = fl.StateTransitionsConfig(paths=series, is_synced=True)
    config = {
        "3D!twingrasp": three_d,
        "RawMessages!plan": raw,
        "StateTransitions!status": statuses,
    }
    return {
        "configById": {pid: json.loads(c.to_json()) for pid, c in config.items()},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "first": "3D!twingrasp",
            "second": {
                "first": "RawMessages!plan",
                "second": "StateTransitions!status",
                "direction": "column",
                "splitPercentage": 60,
            },
            "direction": "row",
            "splitPercentage": 65,
        },
    }
