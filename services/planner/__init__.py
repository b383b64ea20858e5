"""The planner: fit a pipe to segmented points and generate 6-DoF grasp candidates on it.

Public core (pure functions, no bus): :func:`fit_pipe`, :func:`generate_candidates`, :func:`plan`, with
:class:`PlannerConfig`; errors derive from :class:`PlannerError`.
"""

from services.planner.candidates import candidate_set, generate_candidates
from services.planner.config import PlannerConfig
from services.planner.errors import ConfigError, PlannerError, PointArrayError
from services.planner.fit import fit_pipe
from services.planner.plan import plan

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
