"""Cooperative grasp assignment: one grasp per arm, optimal under reach, separation and clearance (a MILP).

The pure core is :func:`services.assignment.solver.solve`; it sees each arm only through the vehicles'
ReachReports, so a vehicle of another kind joins without any change here.
"""

from __future__ import annotations

from services.errors import TwingraspError


class AssignmentError(TwingraspError):
    """Root of every error raised by the assignment core."""


class InputError(AssignmentError):
    """Candidates or reach reports that cannot be assigned as given (wrong frame, duplicate ids, ...)."""


class AssignmentConfigError(AssignmentError):
    """An assignment configuration that cannot be loaded or contradicts itself."""


class HighsError(AssignmentError):
    """HiGHS returned a status other than optimal or infeasible."""
