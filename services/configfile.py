"""A service's config file (TOML, or JSON by its ``.json`` suffix) read into its pydantic model.

Missing keys take the model's defaults; a top-level table named after the section (``[planner]``) is used when
present, so one file can hold several services' settings. Every failure is raised as the service's own error
type, naming the file and what is wrong with it, never what the file holds (a config may carry a secret): a
file larger than ``MAX_CONFIG_BYTES`` is refused after reading that much, and errors give keys and line
numbers, not values. ``read_text_bounded`` is the one reader of every text file a command is handed (service
configs, vehicle files, mission files).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)
MAX_CONFIG_BYTES = 1 << 20  # 1 MiB: the largest config, vehicle or mission file read


def read_text_bounded(path: str | Path, what: str, error: type[Exception], limit: int = MAX_CONFIG_BYTES) -> str:
    """The UTF-8 text of ``path``, at most ``limit`` bytes read; ``error`` with one line otherwise."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise error(f"cannot read {what} {p}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise error(f"{what} {p} is larger than {limit} bytes: not a {what}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {p} is not UTF-8 text (byte {exc.start})") from None


def describe_validation(exc: ValidationError) -> str:
    """Each problem as ``location: message``, without the offending values."""
    return "; ".join(
        f"{'.'.join(str(x) for x in e['loc']) or '<root>'}: {e['msg']}" for e in exc.errors(include_url=False)
    )


def read_config(path: str | Path, model: type[M], section: str, error: type[Exception]) -> M:
    """Read ``path`` into ``model``; raise ``error`` with the file and the problem."""
    p = Path(path)
    text = read_text_bounded(p, f"{section} config", error)
    fmt = "JSON" if p.suffix.lower() == ".json" else "TOML"
    try:
        data: Any = json.loads(text) if fmt == "JSON" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise error(f"{section} config {p} is not valid {fmt}: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get(section), dict):
        data = data[section]
    return validate_config(data, model, section, error, source=str(p))


def validate_config(data: Any, model: type[M], section: str, error: type[Exception], source: str = "<mapping>") -> M:
    """A mapping (parsed from a file, or built in code) into ``model``; ``error`` names each bad key."""
    if not isinstance(data, dict):
        raise error(f"{section} config {source} must be a table/object, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise error(f"{section} config {source} is invalid: {describe_validation(exc)}") from None
