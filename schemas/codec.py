"""The wire codec: message models <-> UTF-8 JSON bytes, with one typed error for every way bytes can be bad.

The Zenoh encoding of a message is ``application/json;<Schema>/<version>``; MCAP channels carry the same JSON
with a ``jsonschema`` schema from ``model_json_schema()``.
"""

from __future__ import annotations

import json
from typing import Any, TypeVar

import pydantic

from schemas.errors import TwingraspError
from schemas.messages import MESSAGE_TYPES, Message

M = TypeVar("M", bound=Message)

ENCODING_PREFIX = "application/json"
MODELS: dict[str, type[Message]] = {m.SCHEMA: m for m in MESSAGE_TYPES}


class DecodeError(TwingraspError, ValueError):
    """Bytes that are not a valid twingrasp message. ``kind`` is the subclass name."""

    @property
    def kind(self) -> str:
        return type(self).__name__


class NotJson(DecodeError):
    """The payload is not UTF-8 JSON."""


class UnknownSchema(DecodeError):
    """The encoding names no schema this build knows, or another one than expected."""


class VersionMismatch(DecodeError):
    """The schema version is not the one this build speaks."""


class ValidationFailed(DecodeError):
    """The JSON does not fit the model: missing, extra or wrongly typed fields."""


class BadArray(DecodeError):
    """Packed array data is not base64 or its length is not a multiple of the stride."""


class NonFinite(DecodeError):
    """NaN or infinity where only finite numbers are allowed."""


def encoding_of(model: type[Message] | Message) -> str:
    cls = model if isinstance(model, type) else type(model)
    return f"{ENCODING_PREFIX};{cls.SCHEMA}/{cls.VERSION}"


def parse_encoding(encoding: str) -> tuple[str, int]:
    """``application/json;CameraCloud/1`` -> ('CameraCloud', 1)."""
    head, sep, schema = encoding.partition(";")
    if head != ENCODING_PREFIX or not sep:
        raise UnknownSchema(f"encoding {encoding!r} is not '{ENCODING_PREFIX};<Schema>/<version>'")
    name, slash, version = schema.rpartition("/")
    if not slash or not version.isdigit():
        raise UnknownSchema(f"encoding {encoding!r} has no '<Schema>/<version>' suffix")
    return name, int(version)


def encode(message: Message) -> bytes:
    """UTF-8 JSON bytes of a message."""
    return message.model_dump_json().encode("utf-8")


def model_for(encoding: str) -> type[Message]:
    name, version = parse_encoding(encoding)
    model = MODELS.get(name)
    if model is None:
        raise UnknownSchema(f"unknown schema {name!r}; known: {', '.join(sorted(MODELS))}")
    if version != model.VERSION:
        raise VersionMismatch(f"{name} version {version} is not supported (this build speaks {model.VERSION})")
    return model


def screen(payload: bytes, encoding: str, model: type[Message] | None) -> DecodeError | None:
    """What is certainly wrong with a sample before it is decoded, from its encoding and first bytes.

    Cheap enough for a Zenoh callback: a keep-newest inbox may replace a sample unread, and a sample that is
    plainly not a ``model`` (or, with no model, names no known schema) must be reported even then. A foreign
    encoding (zenoh's default) is let through when a model is given: the bytes are judged on decoding.
    """
    head = bytes(payload[:64]).lstrip()[:1]
    if head != b"{":
        what = model.SCHEMA if model is not None else encoding
        return NotJson(f"{what}: payload of {len(payload)} bytes is not a JSON object (starts {bytes(payload[:8])!r})")
    if model is not None and not encoding.startswith(ENCODING_PREFIX + ";"):
        return None
    try:
        name, _ = parse_encoding(encoding)
        if model is not None and name != model.SCHEMA:
            return UnknownSchema(f"encoding {encoding!r} names {name}, but this key carries {model.SCHEMA}")
        model_for(encoding)  # a schema this build does not know, or another version of it
    except DecodeError as exc:
        return exc
    return None


def decode(payload: bytes | bytearray | memoryview, model: type[M] | str) -> M:
    """Decode bytes into ``model`` (a class, or an encoding string naming it).

    The fast path is pydantic's own JSON parser (about 3x faster than ``json.loads`` on a 6.6 MB cloud); bytes
    that fail it are parsed again the slow way, only to say exactly what is wrong with them.
    """
    cls: type[Any] = model_for(model) if isinstance(model, str) else model
    data = bytes(payload)
    try:
        return cls.model_validate_json(data)  # type: ignore[no-any-return]
    except pydantic.ValidationError:
        pass
    return _decode_slow(data, cls)


def _decode_slow(payload: bytes, cls: type[Any]) -> Any:
    try:
        obj = json.loads(bytes(payload).decode("utf-8"), parse_constant=_reject_constant)
    except _NonFiniteLiteral as exc:
        raise NonFinite(f"{cls.SCHEMA}: JSON holds the non-finite literal {exc.args[0]}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NotJson(f"{cls.SCHEMA}: payload of {len(payload)} bytes is not UTF-8 JSON: {exc}") from None
    return validate(obj, cls)


def validate(obj: Any, model: type[M]) -> M:
    """Validate already-parsed JSON into ``model``, mapping pydantic's errors onto the typed ones."""
    if not isinstance(obj, dict):
        raise ValidationFailed(f"{model.SCHEMA}: expected a JSON object, got {type(obj).__name__}")
    version = obj.get("schema_version", model.VERSION)
    if version != model.VERSION:
        raise VersionMismatch(
            f"{model.SCHEMA} schema_version {version!r} is not supported (this build speaks {model.VERSION})"
        )
    try:
        return model.model_validate(obj)
    except pydantic.ValidationError as exc:
        raise _classify(model, exc) from None


def _classify(model: type[Message], exc: pydantic.ValidationError) -> DecodeError:
    problems = []
    cls: type[DecodeError] = ValidationFailed
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err["loc"]) or "<root>"
        msg = err["msg"]
        if err["type"] == "finite_number" or (err["type"] == "value_error" and "is not finite" in msg):
            cls = NonFinite
        elif err["type"] == "value_error" and ("point_stride" in msg or "base64" in msg):
            cls = BadArray if cls is ValidationFailed else cls
        elif err["type"] == "missing":
            msg = "missing field"
        elif err["type"] == "extra_forbidden":
            msg = "extra field not allowed"
        problems.append(f"{where}: {msg}")
    shown = "; ".join(problems[:5]) + (f"; and {len(problems) - 5} more" if len(problems) > 5 else "")
    return cls(f"{model.SCHEMA}: {shown}")


class _NonFiniteLiteral(TwingraspError):
    """A NaN or infinity literal met inside ``json.loads``; :func:`decode` turns it into :class:`NonFinite`."""


def _reject_constant(name: str) -> float:
    raise _NonFiniteLiteral(name)


def json_schema(model: type[Message]) -> dict[str, Any]:
    """The JSON Schema of a model, as written to MCAP and by ``twingrasp schemas``."""
    schema = model.model_json_schema()
    schema.setdefault("title", model.SCHEMA)
    schema["$id"] = f"twingrasp/{model.SCHEMA}/{model.VERSION}"
    return schema

