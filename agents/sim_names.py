"""Names of the simulator's choices (scenarios, camera models, resolutions), without building the scenes.

Command lines declare their choices from here, so that ``--help`` loads no numpy; ``agents.scene`` and
``agents.camera`` check at import that what they build is exactly what is named here.
"""

from __future__ import annotations

from typing import Literal, get_args

SCENARIO_NAMES: tuple[str, ...] = ("clean", "turbid", "marine_snow", "occluded", "clutter", "far", "no_pipe")
CameraModel = Literal["fast", "stereo"]
CAMERA_MODELS: tuple[str, ...] = get_args(CameraModel)  # "fast": raycast + noise model; "stereo": SGBM
RESOLUTIONS: tuple[str, ...] = ("640x480", "1280x720")
