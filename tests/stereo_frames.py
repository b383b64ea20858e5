"""End to end on the simulator's stereo camera: one clean-tank frame at a range, through perception and the planner."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from schemas.messages import GraspCandidates, PipeCloud


def perceive_clean_stereo_frame(distance: float, radius: float | None = None, seed: int = 0) -> tuple[Any, PipeCloud]:
    """(the clean scenario, perception's PipeCloud of its stereo frame taken ``distance`` m from the pipe's centre
    along the camera's line of sight); ``radius`` [m]: the pipe's outer radius instead of the scenario's."""
    from agents import camera as cam
    from agents.scene import SCENARIOS, build_tank, camera_pose
    from services.perception.pipeline import perceive_clouds

    sc = SCENARIOS["clean"]
    if radius is not None:
        assert sc.pipe is not None
        sc = replace(sc, pipe=replace(sc.pipe, outer_diameter=2.0 * radius))
    forward = sc.T_world_camera()[:3, 2]
    T = camera_pose(tuple(np.asarray(sc.pipe.center) - distance * forward), sc.camera_yaw, sc.camera_pitch)
    f = cam.render(build_tank(sc), T, cam.intrinsics_for("640x480"), sc.water, seed, camera="stereo")
    return sc, perceive_clouds([cam.camera_cloud_message(f, "alpha", T, f.intrinsics, stamp=1, seq=0)])


def plan_clean_stereo_frame(distance: float) -> tuple[Any, GraspCandidates]:
    """(the clean scenario, the plan of its stereo frame taken ``distance`` m from the pipe's centre along the
    camera's line of sight): render -> perceive_clouds -> plan along the rays; perception must find a pipe."""
    from services.planner import PlannerConfig
    from services.planner.planning import plan

    sc, pc = perceive_clean_stereo_frame(distance)
    assert pc.found, pc.reason
    return sc, plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())


def campaign_clouds(seed: int, index: int, first_only: bool = False) -> tuple[Any, Any, list[Any]]:
    """(the mission, its truth, the vehicles' camera clouds) of the campaign's mission ``index`` of ``seed``, rendered
    as the campaign renders them; ``first_only``: only the first vehicle's (by name)."""
    from agents.process import SimCamera
    from services.app.campaign.distribution import draw, mission_seed
    from services.app.campaign.runner import render_clouds
    from services.app.campaign.truth import truth_of

    mission, _ = draw(mission_seed(seed, index), name=f"campaign-{seed}-{index}")
    truth = truth_of(mission)
    if not first_only:
        return mission, truth, render_clouds(mission, truth, 1)
    first = min(truth.believed, key=lambda v: v.name)
    camera = SimCamera(mission.tank_scenario(), mission.resolution, mission.seed, mission.camera)
    return mission, truth, [camera.frame(first.T_world_vehicle, first.name, 1, 0)]
