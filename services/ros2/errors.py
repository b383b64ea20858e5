"""What can be wrong with input from the ROS side; each error's ``kind`` goes into the ErrorReport."""

from __future__ import annotations

from services.errors import TwingraspError


class Ros2Error(TwingraspError):
    """Root of the ROS 2 bridge's errors."""

    @property
    def kind(self) -> str:
        return type(self).__name__


class UnknownTypeHash(Ros2Error):
    """A sample whose key names another type or another RIHS01 hash than the topic's."""


class MissingAttachment(Ros2Error):
    """A sample without the rmw_zenoh attachment (sequence number, source time, GID)."""


class BadAttachment(Ros2Error):
    """An attachment that is not rmw_zenoh's 33 bytes."""


class BadCdr(Ros2Error):
    """A payload that does not deserialise as the topic's type."""


class BadPointCloud(Ros2Error):
    """A PointCloud2 whose fields, sizes or data disagree."""


class NoCameraPose(Ros2Error):
    """A cloud whose frame has no pose in the world yet (no TF for it and no --camera-pose)."""


class BadRosKey(Ros2Error):
    """A key that is not an rmw_zenoh data key."""
