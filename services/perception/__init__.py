"""Perception: segment the painted pipe from camera clouds (the pure core; the bus wrapper lives elsewhere).

Public API: :class:`PerceptionConfig`, :func:`load_config`, :func:`segment` -> :class:`SegmentResult`,
:func:`perceive_clouds` -> ``PipeCloud``, :func:`load_cloud_file`; errors derive from :class:`PerceptionError`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from services.lazy import lazy_names
from services.perception.errors import (
    CloudFileError,
    MalformedCloudError,
    PerceptionConfigError,
    PerceptionError,
)

if TYPE_CHECKING:
    from services.perception.cloud_io import load_cloud_file
    from services.perception.config import PerceptionConfig, load_config
    from services.perception.pipeline import SegmentResult, perceive_clouds, precision_recall, segment

# loaded on first use, so that a command's --help does not pull numpy in with the package
_LAZY = {
    "load_cloud_file": "services.perception.cloud_io",
    "PerceptionConfig": "services.perception.config",
    "load_config": "services.perception.config",
    "SegmentResult": "services.perception.pipeline",
    "perceive_clouds": "services.perception.pipeline",
    "precision_recall": "services.perception.pipeline",
    "segment": "services.perception.pipeline",
}

__getattr__ = lazy_names(__name__, _LAZY)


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
