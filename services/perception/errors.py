"""Exceptions of the perception area.

A *bad* frame (empty, all NaN, too large, wrong units, no pipe in view) is not an exception: it yields a
result with ``found=False`` and a reason. Only input that cannot be read as a point cloud at all raises.
"""

from __future__ import annotations

from services.errors import TwingraspError


class PerceptionError(TwingraspError):
    """Root of every perception error."""


class MalformedCloudError(PerceptionError, ValueError):
    """The arrays are not a point cloud: wrong rank or width, xyz/rgb lengths differ, not numeric."""


class PerceptionConfigError(PerceptionError):
    """A perception config file cannot be read, parsed or validated."""


class CloudFileError(PerceptionError):
    """A point-cloud or mesh file cannot be read, or holds nothing usable."""
