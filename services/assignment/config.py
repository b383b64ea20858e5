"""Settings of the assignment: constraint limits, objective weights and the expected vehicles.

Loadable from TOML (``[assignment]`` table or top level) or JSON; unknown keys are rejected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from services.assignment import AssignmentConfigError
from services.configfile import read_config, validate_config


def _default_highs_options() -> dict[str, bool | int | float | str]:
    return {"mip_heuristic_run_feasibility_jump": False, "mip_heuristic_effort": 0.0}


class Weights(BaseModel):
    """Objective weights, each >= 0. The objective is maximised; see ``solver.py`` for every term."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    quality: float = Field(default=1.0, ge=0, description="per arm: candidate score total in [0, 1]")
    manipulability: float = Field(
        default=0.5,
        ge=0,
        description="per arm: Yoshikawa measure / the arm's best over its reachable candidates",
    )
    load_sharing: float = Field(
        default=2.0, ge=0, description="moment imbalance |sum of chosen axial offsets from the CoM| / length"
    )
    bending: float = Field(
        default=1.0,
        ge=0,
        description="per arm: axial distance to the nearest ideal support position / length",
    )


class AssignmentConfig(BaseModel):
    """Everything the assignment core needs besides candidates and reach reports."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    min_grasp_separation: float = Field(
        default=1.0, ge=0, description="least axial distance between any two grasps on the real pipe [m]"
    )
    separation_margin: float = Field(
        default=0.03,
        ge=0,
        description="planned grasps lie min_grasp_separation plus this apart [m]: room for the fit's axial "
        "error and each arm's IK residual (max_position_error), so the grasps made are still far enough apart",
    )
    min_clearance: float = Field(
        default=0.3, ge=0, description="least distance between hulls/links of different vehicles [m]"
    )
    max_position_error: float = Field(
        default=0.01,
        ge=0,
        description="largest IK residual accepted at a grasp [m] (Bravo 7 accuracy < 1 cm)",
    )
    require_com_between_supports: bool = Field(
        default=True,
        description="the pipe's centre of mass must lie between the outermost chosen grasps (no grip pushes down)",
    )
    weights: Weights = Field(default_factory=Weights, description="objective weights")
    expected_vehicles: tuple[str, ...] = Field(
        default=(), description="vehicles the mission needs; empty = whoever reported"
    )
    min_arms: int = Field(default=2, ge=1, description="fewest arms a plan may use (one arm cannot share a load)")
    presolve: bool = Field(
        default=True,
        description="drop variables whose upper bound is below a feasible plan (keeps optimality)",
    )
    mip_rel_gap: float = Field(default=1e-9, ge=0, description="HiGHS relative MIP gap")
    highs_options: dict[str, bool | int | float | str] = Field(
        default_factory=_default_highs_options,
        description="extra HiGHS options; the defaults drop MIP heuristics, whose fixed ~10-20 ms cost "
        "dominates the small presolved MILPs (measured in benchmarks/bench_assignment.py)",
    )
    max_clearance_rounds: int = Field(
        default=30, ge=1, description="lazy clearance rounds before all conflict rows are added at once"
    )

    @property
    def planned_separation(self) -> float:
        """The least axial distance between two chosen grasps that the plan keeps [m]."""
        return self.min_grasp_separation + self.separation_margin

    def separation_text(self) -> str:
        """``min_grasp_separation 1.00 m + margin 0.03 m``, for reasons."""
        text = f"min_grasp_separation {self.min_grasp_separation:.2f} m"
        return text + (f" + margin {self.separation_margin:.2f} m" if self.separation_margin else "")


def load_config(path: str | Path) -> AssignmentConfig:
    """Read a TOML or JSON file; settings may sit under ``[assignment]`` (see services/configfile.py)."""
    return read_config(path, AssignmentConfig, "assignment", AssignmentConfigError)


def config_from_mapping(data: Any, source: str = "<mapping>") -> AssignmentConfig:
    return validate_config(data, AssignmentConfig, "assignment", AssignmentConfigError, source)
