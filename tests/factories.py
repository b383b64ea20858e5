"""Deterministic sample messages for tests (pure data, no bus)."""

from __future__ import annotations

import numpy as np

from schemas.arrays import PackedPoints
from schemas.geometry import Pose, Quaternion, Vector3
from schemas.messages import (
    AgentState,
    ArmState,
    CameraCloud,
    CameraIntrinsics,
    Message,
    ServiceState,
    ServiceStatus,
)
from schemas.topics import CAMERA, STATE, STATUS


def camera_cloud(seed: int, width: int = 640, height: int = 480, vehicle: str = "alpha", seq: int = 0) -> CameraCloud:
    """An organised cloud; 640x480 is 4.9 MB of records, about 6.6 MB of JSON."""
    rng = np.random.default_rng(seed)
    n = width * height
    xyz = rng.normal(0.0, 1.0, (n, 3)).astype(np.float32)
    xyz[rng.random(n) < 0.1] = np.nan
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return CameraCloud(
        stamp=1_700_000_000_000_000_000 + seq * 100_000_000,
        seq=seq,
        vehicle=vehicle,
        frame_id=f"{vehicle}/camera",
        intrinsics=CameraIntrinsics(width=width, height=height, fx=500.0, fy=500.0, cx=width / 2, cy=height / 2),
        T_world_camera=Pose(position=Vector3(x=1.0, y=2.0, z=3.0), orientation=Quaternion.identity()),
        points=PackedPoints.from_xyz_rgb(xyz, rgb),
    )


def agent_state(seq: int, vehicle: str = "alpha") -> AgentState:
    return AgentState(
        stamp=1_700_000_000_000_000_000 + seq * 100_000_000,
        seq=seq,
        vehicle=vehicle,
        T_world_vehicle=Pose(position=Vector3(x=0.5 * seq, y=0.0, z=2.0), orientation=Quaternion.identity()),
        arms=(
            ArmState(
                arm="bravo",
                joint_names=("a", "b", "c", "d", "e", "f"),
                joints=(0.1 * seq, 1.0, 1.0, 0.0, 1.0, 0.0),
                T_vehicle_armbase=Pose.identity(),
            ),
        ),
    )


def service_status(seq: int, service: str = "planner") -> ServiceStatus:
    return ServiceStatus(
        stamp=1_700_000_000_000_000_000 + seq,
        seq=seq,
        service=service,
        state=ServiceState.UP,
        uptime=float(seq),
        counters={"received": seq},
    )


def message_mix(prefix: str, n_clouds: int = 3, n_small: int = 20) -> list[tuple[str, Message]]:
    """(key, message) in publishing order: small messages interleaved with ~5 MB clouds."""
    out: list[tuple[str, Message]] = []
    cloud_every = max(1, n_small // max(1, n_clouds))
    clouds = 0
    for i in range(n_small):
        out.append((STATE.key(prefix, vehicle="alpha"), agent_state(i)))
        out.append((STATUS.key(prefix, service="planner"), service_status(i)))
        if i % cloud_every == 0 and clouds < n_clouds:
            out.append((CAMERA.key(prefix, vehicle="beta"), camera_cloud(clouds, vehicle="beta", seq=clouds)))
            clouds += 1
    return out
