"""A service's config file (TOML, or JSON by its ``.json`` suffix) read into its pydantic model.

Missing keys take the model's defaults; a top-level table named after the section (``[planner]``) is used when
present, so one file can hold several services' settings. Every failure is raised as the service's own error
type, naming the file and what is wrong with it.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


def read_config(path: str | Path, model: type[M], section: str, error: type[Exception]) -> M:
    """Read ``path`` into ``model``; raise ``error`` with the file and the problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {section} config {p}: {exc}") from None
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
        problems = "; ".join(
            f"{'.'.join(str(x) for x in e['loc']) or '<root>'}: {e['msg']}" for e in exc.errors(include_url=False)
        )
        raise error(f"{section} config {source} is invalid: {problems}") from None
