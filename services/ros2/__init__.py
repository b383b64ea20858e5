"""ROS 2 interop over rmw_zenoh: the bridge service (export and import), message conversion, the rmw_zenoh wire
format (keys, attachments, liveliness tokens) and MCAP export in the ``ros2`` profile.

ROS 2 Jazzy's rmw_zenoh makes ROS topics plain Zenoh keys, so twingrasp needs no DDS and no ROS installation:
CDR comes from ``rosbags`` (its Jazzy typestore), type hashes are RIHS01 as rosbags computes them.
"""
