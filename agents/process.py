"""The vehicle agent process: one simulated Girona 500 + Bravo 7 on the bus.

It holds a liveliness token ``<vehicle>/alive``, publishes AgentState at 10 Hz on ``<vehicle>/state``, answers
``<vehicle>/reach`` (GraspCandidates in, ReachReport out, from its own body and arms), streams its simulated
stereo camera on ``<vehicle>/camera/points`` when it is placed in a simulated tank, and carries out the
``assignment/plan``: the approach (pre-grasp) pose first, then the grasp, reporting its phase and joints.

Before an arm moves the plan passes every check of ``agents.plan_check`` (well formed, fresh, for candidates
this vehicle answered, within limits, on target by its own kinematics); a plan that fails one is refused: an
ErrorReport on ``<vehicle>/error``, phase ``refused`` with the reason, and the arms stay where they are. One
executor drives the arms: a withdrawal stops the running motion and waits for it before anything else moves.
An infeasible plan (no plan for the newest candidates) leaves a running or finished grasp as it is.

The station of a vehicle in the vehicle file is given for the reference pipe centre ``REFERENCE_PIPE_CENTRE``;
in a simulated tank the vehicle hovers at the same place relative to the tank's pipe, unless the mission gives
its station (``MissionBase.stations``). The camera model is the mission's (fast or stereo).
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agents.body import hull_capsules, link_capsules
from agents.executor import Executor
from agents.kinematics import from_reported
from agents.missions import MissionBase, load_mission_base
from agents.plan_check import AnsweredSets, PlanLimits, PlanRefused, check_plan
from agents.reach import (
    ReachError,
    ReachMemory,
    UnsupportedFrameError,
    execute_plan_steps,
    reach_maps_for,
    reach_report,
)
from agents.vehicle import DEFAULT_VEHICLES_FILE, ArmConfig, VehicleConfig, load_vehicles, vehicle_by_name
from schemas import topics
from schemas.geometry import Capsule, Pose
from schemas.messages import (
    AgentState,
    ArmState,
    AssignmentStatus,
    CameraCloud,
    GraspAssignment,
    Health,
    ReachQuery,
    ReachReport,
    TaskPhase,
)
from services.runtime import Service
from services.settings import BusSettings

if TYPE_CHECKING:
    from agents.scene import Scenario, Tank

log = logging.getLogger(__name__)

REFERENCE_PIPE_CENTRE = np.array([2.0, 0.0, 3.0])  # world NED [m], see agents/default_vehicles.toml
# The camera: at the bow, below the hull line, looking forward and steeply down at the work area.
CAMERA_IN_BODY = (0.75, 0.0, 0.25)  # body FRD [m]
CAMERA_PITCH = float(np.deg2rad(72.0))  # downward tilt of the optical axis [rad]


@dataclass(frozen=True)
class AgentOptions:
    name: str
    vehicles_file: Path = DEFAULT_VEHICLES_FILE
    scenario: str | None = None  # a mission (name or TOML file, agents/missions): its tank; None: no camera
    camera_rate: float = 2.0  # Hz
    resolution: str = "640x480"
    seed: int = 0
    state_rate: float = 10.0  # Hz
    execution_steps: int = 20
    step_period: float = 0.05  # s between commanded arm configurations while executing
    max_plan_age: float = 10.0  # a plan stamped longer ago than this is refused [s]


class SimCamera:
    """The vehicle's camera in a simulated tank."""

    def __init__(self, scenario: Scenario, resolution: str, seed: int, model: str = "fast") -> None:
        from agents.camera import intrinsics_for

        self.scenario = scenario
        self.intrinsics = intrinsics_for(resolution)
        self.seed = seed
        self.model = model  # "fast" or "stereo" (agents.camera.CameraModel)

    @cached_property
    def tank(self) -> Tank:
        """The raycasting scene, built at the first frame: a vehicle whose camera stays off never imports open3d."""
        from agents.scene import build_tank

        return build_tank(self.scenario)

    @property
    def pipe_centre(self) -> np.ndarray | None:
        return None if self.scenario.pipe is None else np.asarray(self.scenario.pipe.center, dtype=float)

    def frame(self, T_world_vehicle: np.ndarray, vehicle: str, stamp: int, seq: int) -> CameraCloud:
        from agents.camera import camera_cloud_message, render
        from agents.scene import camera_pose

        p = T_world_vehicle[:3, :3] @ np.asarray(CAMERA_IN_BODY) + T_world_vehicle[:3, 3]
        yaw = float(np.arctan2(T_world_vehicle[1, 0], T_world_vehicle[0, 0]))
        T_world_camera = camera_pose(tuple(p), yaw, CAMERA_PITCH)
        f = render(self.tank, T_world_camera, self.intrinsics, self.scenario.water, self.seed + seq, self.model)  # type: ignore[arg-type]
        return camera_cloud_message(f, vehicle, T_world_camera, self.intrinsics, stamp, seq)


def station_in_tank(vehicle: VehicleConfig, pipe_centre: np.ndarray | None) -> VehicleConfig:
    """The vehicle moved with the tank's pipe (stations are given for REFERENCE_PIPE_CENTRE)."""
    if pipe_centre is None:
        return vehicle
    T = vehicle.T_world_vehicle.copy()
    T[:3, 3] += pipe_centre - REFERENCE_PIPE_CENTRE
    return vehicle.with_pose(T)


def placed(vehicle: VehicleConfig, mission: MissionBase | None, pipe_centre: np.ndarray | None) -> VehicleConfig:
    """Where the vehicle hovers: the mission's station for it if it gives one, else the vehicle file's moved
    with the tank's pipe (:func:`station_in_tank`)."""
    if mission is not None and vehicle.name in mission.stations:
        return vehicle.with_pose(mission.stations[vehicle.name].pose_rpy().matrix())
    return station_in_tank(vehicle, pipe_centre)


class Agent:
    """A vehicle's state and behaviour; the bus entities belong to the Service it runs in."""

    def __init__(self, svc: Service, vehicle: VehicleConfig, options: AgentOptions, camera: SimCamera | None):
        self.svc = svc
        self.vehicle = vehicle
        self.options = options
        self.camera = camera
        self.maps = reach_maps_for(vehicle)
        self.hull = hull_capsules(vehicle.hull, vehicle.T_world_vehicle, f"{vehicle.name}/")
        self.joints = {arm.name: tuple(float(x) for x in arm.zero_offsets) for arm in vehicle.arms}
        self.phase = TaskPhase.IDLE
        self.plan_seq: int | None = None
        self.detail = ""
        self._lock = threading.Lock()
        self.executor = Executor(f"{vehicle.name}:execute")
        self.limits = PlanLimits(max_age_s=options.max_plan_age)
        self.answered = AnsweredSets()  # the reachable answers given, per candidate set: plans must match them
        self._plan_stamp = 0  # stamp of the plan being carried out (older withdrawals are ignored)
        p = svc.prefix
        self.state_pub = svc.publisher(topics.STATE.key(p, vehicle=vehicle.name), AgentState)
        self.camera_pub = svc.publisher(topics.CAMERA.key(p, vehicle=vehicle.name), CameraCloud)
        self.frames_rendered = 0  # the camera's frame index: it seeds the frame's noise
        self._reach_cache: dict[tuple[int, int, str], ReachReport] = {}
        self._memory = ReachMemory()  # warm starts from the last answer per candidate id

    # ------------------------------------------------------------------------------------ state, camera

    def _links(self, arm: ArmConfig, joints: tuple[float, ...]) -> tuple[Capsule, ...]:
        kin = arm.kinematics()
        q = from_reported(np.asarray(joints), arm.zero_offsets, kin)
        T_world_armbase = self.vehicle.T_world_vehicle @ arm.mount.matrix()
        return link_capsules(kin.frames(q), T_world_armbase, arm.link_radius, f"{self.vehicle.name}/{arm.name}/")

    def state(self) -> AgentState:
        with self._lock:
            arms = tuple(
                ArmState(
                    arm=arm.name,
                    joint_names=arm.joint_names,
                    joints=self.joints[arm.name],
                    T_vehicle_armbase=arm.mount.pose(),
                    links=self._links(arm, self.joints[arm.name]),
                )
                for arm in self.vehicle.arms
            )
            msg = AgentState(
                stamp=time.time_ns(),
                vehicle=self.vehicle.name,
                T_world_vehicle=Pose.of_matrix(self.vehicle.T_world_vehicle),
                arms=arms,
                hull=self.hull,
                health=Health.OK if self.phase != TaskPhase.FAILED else Health.DEGRADED,
                phase=self.phase,
                plan_seq=self.plan_seq,
                detail=self.detail,
            )
        return msg

    def state_loop(self) -> None:
        period = 1.0 / self.options.state_rate
        self.state_pub.put(self.state())  # at once: the token follows, and peers count a vehicle by its state
        while not self.svc.stop_event.wait(period):
            self.state_pub.put(self.state())

    def camera_loop(self) -> None:
        if self.camera is None or self.options.camera_rate <= 0:
            return
        period = 1.0 / self.options.camera_rate
        next_due = time.monotonic()
        while not self.svc.stop_event.is_set():
            t0 = time.monotonic()
            try:
                cloud = self.camera.frame(
                    self.vehicle.T_world_vehicle, self.vehicle.name, time.time_ns(), self.frames_rendered
                )
            except Exception as exc:  # a render failure is reported; the camera keeps trying
                self.svc.report_error(self.camera_pub.key, exc)
            else:
                self.camera_pub.put(cloud)
                self.frames_rendered += 1
                self.svc.count("frames")
                self.svc.gauge("render_ms", int((time.monotonic() - t0) * 1e3))
            next_due = max(next_due + period, time.monotonic())
            self.svc.stop_event.wait(max(0.0, next_due - time.monotonic()))

    # ------------------------------------------------------------------------------------ reach

    def on_reach(self, query: ReachQuery) -> ReachReport:
        """Answer a reach query; the same candidate set asked again (plan loop and solve queries) is answered
        from a small cache instead of solving IK twice. The cache is keyed on the poses themselves (a digest of
        the packed records), so a query that reuses a set's seq and stamp with other poses is solved afresh."""
        self.svc.count("reach_queries")
        if query.frame_id != "world":
            exc = UnsupportedFrameError(
                f"vehicle {self.vehicle.name!r} places candidates in 'world' only, got frame_id {query.frame_id!r}"
            )
            self.svc.report_error(topics.REACH.key(self.svc.prefix, vehicle=self.vehicle.name), exc)
            raise exc
        digest = hashlib.sha256(query.poses.to_records().tobytes()).hexdigest()
        ident = (query.candidates_seq, query.candidates_stamp, digest)
        cached = self._reach_cache.get(ident)
        if cached is not None:
            self.svc.count("reach_cache_hits")
            with self._lock:
                self.answered.note(query.candidates_seq, query.candidates_stamp, cached)
            return cached
        try:
            report = reach_report(
                self.vehicle, query, self.maps, stamp=time.time_ns(), seq=query.candidates_seq, memory=self._memory
            )
        except ReachError as exc:
            self.svc.report_error(topics.REACH.key(self.svc.prefix, vehicle=self.vehicle.name), exc)
            raise
        self._reach_cache[ident] = report
        with self._lock:
            self.answered.note(query.candidates_seq, query.candidates_stamp, report)
        while len(self._reach_cache) > 8:
            self._reach_cache.pop(next(iter(self._reach_cache)))
        self.svc.gauge("reach_ms", int(report.seconds * 1e3))
        return report

    # ------------------------------------------------------------------------------------ plans

    def on_plan(self, key: str, plan: GraspAssignment) -> None:
        if plan.status == AssignmentStatus.WITHDRAWN:
            self._on_void(plan)
            return
        if plan.status != AssignmentStatus.OPTIMAL:
            # no plan for the newest candidates (a bad frame, say) does not void the grasp being carried out
            self.svc.count(f"plans_{plan.status.value}")
            return
        if not any(a.vehicle == self.vehicle.name for a in plan.arms):
            return
        with self._lock:
            busy = self.phase in (TaskPhase.APPROACHING, TaskPhase.GRASPING, TaskPhase.GRASPED)
        if busy:
            self.svc.count("plans_while_busy")
            return  # one grasp at a time: a newer optimal plan does not interrupt a running execution
        try:
            with self._lock:
                mine = check_plan(self.vehicle, plan, self.answered, time.time_ns(), self.limits)
        except PlanRefused as exc:
            self.refuse(key, plan, exc)
            return
        self.executor.replace(lambda abort: self._execute(key, plan, mine, abort))
        self.svc.gauges({"motions": self.executor.started, "most_motions_at_once": self.executor.most_running})

    def refuse(self, key: str, plan: GraspAssignment, exc: Exception) -> None:
        """Refuse a plan: the arms do not move; the reason is in the state and an ErrorReport."""
        with self._lock:
            self.phase = TaskPhase.REFUSED
            self.plan_seq = plan.seq
            self.detail = f"plan {plan.seq} refused: {exc}"
        self.svc.count("plans_refused")
        self.svc.report_error(key, exc, kind="PlanRefused")
        self.state_pub.put(self.state())

    def _on_void(self, plan: GraspAssignment) -> None:
        """A withdrawal: stop the running motion, wait for it, then report."""
        with self._lock:
            if plan.stamp < self._plan_stamp:
                self.svc.count("void_plans_older_than_motion")
                return  # older than the plan being carried out: it voids an earlier plan, not this one
        stopped = self.executor.stop()
        with self._lock:
            if stopped or self.phase in (TaskPhase.APPROACHING, TaskPhase.GRASPING, TaskPhase.GRASPED):
                self.phase = TaskPhase.ABORTED
                self.detail = f"plan {plan.seq} {plan.status.value}: {'; '.join(plan.reasons)}"

    def _execute(self, key: str, plan: GraspAssignment, mine: list, abort: threading.Event) -> None:  # type: ignore[type-arg]
        with self._lock:
            self.plan_seq = plan.seq
            self._plan_stamp = plan.stamp
        results = []
        try:
            steppers = [
                execute_plan_steps(self.vehicle, a, self.joints[a.arm], steps=self.options.execution_steps)
                for a in mine
            ]
            for a, steps in zip(mine, steppers, strict=True):
                for step in steps:
                    if abort.is_set():
                        return
                    with self._lock:
                        self.joints[a.arm] = step.joints
                        self.phase = step.phase
                        self.detail = step.detail
                    if step.done:
                        results.append(bool(step.success))
                        break
                    if abort.wait(self.options.step_period) or self.svc.stop_event.is_set():
                        return
        except Exception as exc:  # a motion that cannot go on stops where it is and says why
            with self._lock:
                self.phase = TaskPhase.FAILED
                self.detail = f"plan {plan.seq}: execution stopped: {type(exc).__name__}: {exc}"
            self.svc.count("failed")
            self.svc.report_error(key, exc, kind="ExecutionFailed")
            self.state_pub.put(self.state())
            return
        with self._lock:
            self.phase = TaskPhase.GRASPED if all(results) else TaskPhase.FAILED
        self.svc.count("grasped" if all(results) else "failed")
        self.state_pub.put(self.state())


def main(settings: BusSettings, options: AgentOptions) -> None:
    vehicle = vehicle_by_name(load_vehicles(options.vehicles_file), options.name)
    camera = None
    mission = load_mission_base(options.scenario) if options.scenario else None
    if mission is not None:
        camera = SimCamera(mission.tank_scenario(), options.resolution, options.seed, mission.camera)
    vehicle = placed(vehicle, mission, camera.pipe_centre if camera else None)
    with Service(vehicle.name, settings) as svc:
        agent = Agent(svc, vehicle, options, camera)
        svc.serve(topics.REACH.key(svc.prefix, vehicle=vehicle.name), ReachQuery, agent.on_reach)
        svc.subscribe(topics.PLAN.key(svc.prefix), GraspAssignment, agent.on_plan)
        threads = [
            threading.Thread(target=f, daemon=True, name=f"{vehicle.name}:{f.__name__}")
            for f in (agent.state_loop, agent.camera_loop)
        ]
        for t in threads:
            t.start()
        svc.run_until_stopped()
        agent.executor.stop()
        for t in threads:
            t.join(5.0)
