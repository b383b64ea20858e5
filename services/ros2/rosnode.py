"""Being a ROS 2 node on an rmw_zenoh network: the node's liveliness token, publishers that put CDR with the
33-byte attachment and announce themselves, and subscription tokens, all on one Zenoh session to the ROS
side's router (rmw_zenohd)."""

from __future__ import annotations

import threading
import time
from typing import Any

import zenoh

from services.ros2 import rostypes, wire


class RosPublisher:
    """One ROS publisher: data key, publisher token, GID, sequence numbers from 1."""

    def __init__(self, node: RosNode, entity_id: int, topic: str, typename: str) -> None:
        self.topic = topic
        self.typename = typename
        self.key = wire.data_key(node.domain, topic, typename)
        self.token_key = node.node.entity_token(entity_id, wire.PUBLISHER, topic, typename, wire.qos())
        self.gid = wire.gid_of(self.token_key)
        # BLOCK: a slow ROS subscriber holds the bridge up rather than losing parts of large clouds; the bridge's
        # inputs keep only the newest cloud per vehicle, so what is skipped is counted there, never lost silently
        self._pub = node.session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = node.session.liveliness().declare_token(self.token_key)
        self._lock = threading.Lock()
        self.sent = 0

    def put(self, message: Any, source_ns: int | None = None) -> int:
        """Serialise and send; the CDR size in bytes."""
        payload = rostypes.serialize(message, self.typename)
        self.put_cdr(payload, source_ns)
        return len(payload)

    def put_cdr(self, payload: bytes | bytearray, source_ns: int | None = None) -> None:
        with self._lock:
            self.sent += 1
            att = wire.Attachment(self.sent, time.time_ns() if source_ns is None else source_ns, self.gid)
            self._pub.put(payload, attachment=att.encode())

    def close(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosNode:
    """A ROS node (namespace, name) in a domain, on a Zenoh session it does not own."""

    def __init__(self, session: zenoh.Session, domain: int, namespace: str, name: str) -> None:
        self.session = session
        self.domain = domain
        self.node = wire.Node(domain, str(session.info.zid()), 0, namespace, name)
        self._lock = threading.Lock()
        self._next_id = 1
        self._tokens = [session.liveliness().declare_token(self.node.token())]
        self._publishers: dict[str, RosPublisher] = {}

    def _entity_id(self) -> int:
        with self._lock:
            self._next_id += 1
            return self._next_id - 1

    def publisher(self, topic: str, typename: str) -> RosPublisher:
        """The publisher of a topic, declared (and announced) on first use."""
        with self._lock:
            pub = self._publishers.get(topic)
        if pub is None:
            pub = RosPublisher(self, self._entity_id(), topic, typename)
            with self._lock:
                self._publishers[topic] = pub
        if pub.typename != typename:
            raise ValueError(f"{topic} carries {pub.typename}, not {typename}")
        return pub

    @property
    def publishers(self) -> dict[str, RosPublisher]:
        with self._lock:
            return dict(self._publishers)

    def announce_subscription(self, topic: str, typename: str) -> str:
        """Declare the subscription token that makes ``ros2 topic info`` count us; its key."""
        key = self.node.entity_token(self._entity_id(), wire.SUBSCRIPTION, topic, typename, wire.qos())
        token = self.session.liveliness().declare_token(key)
        with self._lock:
            self._tokens.append(token)
        return key

    def close(self) -> None:
        for pub in self.publishers.values():
            pub.close()
        for token in reversed(self._tokens):
            token.undeclare()
