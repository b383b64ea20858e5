"""The integer bounds every message field shares: each must fit a signed 64-bit integer.

MCAP stores times as unsigned 64-bit and most decoders (Foxglove, ROS 2, numpy) read JSON integers as signed
64-bit, so a message whose integer does not fit would break the recorder's writer or the reader downstream.
Every integer field of every model is one of these two types, so the bound lives in one place.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1

I64 = Annotated[int, Field(ge=INT64_MIN, le=INT64_MAX)]
"""A signed 64-bit integer."""

U63 = Annotated[int, Field(ge=0, le=INT64_MAX)]
"""A non-negative integer below 2**63 (stamps, sequence numbers, counts, ids)."""
