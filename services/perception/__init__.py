"""Perception: segment the painted pipe from camera clouds (the pure core; the bus wrapper lives elsewhere).

Public API: :class:`PerceptionConfig`, :func:`load_config`, :func:`segment` -> :class:`SegmentResult`,
:func:`perceive_clouds` -> ``PipeCloud``, :func:`load_cloud_file`; errors derive from :class:`PerceptionError`.
"""

from services.perception.cloud_io import load_cloud_file
from services.perception.config import PerceptionConfig, load_config
from services.perception.errors import (
    CloudFileError,
    MalformedCloudError,
    PerceptionConfigError,
    PerceptionError,
)
from services.perception.pipeline import SegmentResult, perceive_clouds, precision_recall, segment

__all__ = [
    "CloudFileError",
    "MalformedCloudError",
    "PerceptionConfig",
    "PerceptionConfigError",
    "PerceptionError",
    "SegmentResult",
    "load_cloud_file",
    "load_config",
    "perceive_clouds",
    "precision_recall",
    "segment",
]
