"""The planner: fit a pipe to segmented points and generate 6-DoF grasp candidates on it.

Public core (pure functions, no bus): :func:`fit_pipe`, :func:`generate_candidates`, :func:`plan`, with
:class:`PlannerConfig`; errors derive from :class:`PlannerError`. The names load on first use, so that a
command's ``--help`` does not pull numpy in with the package.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from services.lazy import lazy_names
from services.planner.errors import ConfigError, PlannerError, PointArrayError

if TYPE_CHECKING:
    from services.planner.candidates import candidate_set, generate_candidates
    from services.planner.config import PlannerConfig
    from services.planner.fit import fit_pipe
    from services.planner.planning import plan

_LAZY = {
    "candidate_set": "services.planner.candidates",
    "generate_candidates": "services.planner.candidates",
    "PlannerConfig": "services.planner.config",
    "fit_pipe": "services.planner.fit",
    "plan": "services.planner.planning",
}

__getattr__ = lazy_names(__name__, _LAZY)


__all__ = [
    "ConfigError",
    "PlannerConfig",
    "PlannerError",
    "PointArrayError",
    "candidate_set",
    "fit_pipe",
    "generate_candidates",
    "plan",
]
