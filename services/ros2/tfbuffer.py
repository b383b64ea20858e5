"""The newest transform of each frame from ROS TF messages, and a frame's pose in the world (NED).

tf2 gives each frame one parent; a frame's pose in ``world`` is the product along its parents. A chain that
ends in ``world_enu`` (the z-up frame RViz users pick) is turned into NED by the fixed half turn between them.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from schemas.geometry import Pose, xyzw_to_matrix
from services.ros2.convert import Q_ENU_NED, WORLD, WORLD_ENU

MAX_DEPTH = 64


def _matrix(transform: Any) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    T = np.eye(4)
    T[:3, :3] = xyzw_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    T[:3, 3] = (t.x, t.y, t.z)
    return T


T_ENU_NED = np.eye(4)
T_ENU_NED[:3, :3] = xyzw_to_matrix(np.array(Q_ENU_NED))


class TfBuffer:
    def __init__(self, world: str = WORLD) -> None:
        self.world = world
        self._lock = threading.Lock()
        self._parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, tf_message: Any) -> int:
        """Take every transform of a tf2_msgs/TFMessage; how many."""
        with self._lock:
            for t in tf_message.transforms:
                self._parent[t.child_frame_id.lstrip("/")] = (t.header.frame_id.lstrip("/"), _matrix(t.transform))
        return len(tf_message.transforms)

    def pose(self, frame: str) -> Pose | None:
        """T_world_frame, or None when the frame's chain does not reach the world."""
        T = np.eye(4)
        f = frame.lstrip("/")
        with self._lock:
            for _ in range(MAX_DEPTH):
                if f == self.world:
                    return Pose.of_matrix(T)
                if f == WORLD_ENU and self.world == WORLD:
                    return Pose.of_matrix(np.linalg.inv(T_ENU_NED) @ T)
                link = self._parent.get(f)
                if link is None:
                    return None
                f, T = link[0], link[1] @ T
        return None

    def frames(self) -> list[str]:
        with self._lock:
            return sorted(self._parent)
