"""The root of every error raised by twingrasp (defined in ``schemas.errors``), and the bus's own errors."""

from __future__ import annotations

from schemas.errors import TwingraspError

__all__ = ["BusError", "RequestFailed", "RequestTimeout", "TwingraspError"]


class BusError(TwingraspError):
    """Something went wrong talking over Zenoh."""


class RequestTimeout(BusError):
    """No reply came before the deadline."""


class RequestFailed(BusError):
    """The queryable replied with an error, or with a payload that does not decode."""
