"""Planner exceptions: raised for programmer errors and malformed input, never for 'this is not a pipe'.

A cloud that is empty, too small, degenerate or not a cylinder is a normal outcome: :func:`plan` answers it
with a :class:`~schemas.messages.GraspCandidates` holding no candidates and a ``note``.
"""

from __future__ import annotations

from services.errors import TwingraspError


class PlannerError(TwingraspError):
    """Root of every planner error."""


class PointArrayError(PlannerError, ValueError):
    """The points are not an (N, 3) array of numbers."""


class ConfigError(PlannerError, ValueError):
    """A planner configuration file cannot be read or does not validate."""
