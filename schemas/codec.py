"""The wire codec: message models <-> bytes, with one typed error for every way bytes can be bad.

Two formats, both defined by the models alone:

- JSON: UTF-8 JSON of the model, Zenoh encoding ``application/json;<Schema>/<version>``; MCAP channels carry
  it with a ``jsonschema`` schema from ``model_json_schema()``. Packed arrays are standard base64 inside.
- packed (:mod:`schemas.packed`): the same JSON with the one bulk array's bytes left out, then those bytes raw;
  Zenoh encoding ``application/x-twingrasp-packed;<Schema>/<version>``. The models whose ``WIRE`` says so (the
  camera clouds) travel packed on the bus; every reader decodes both formats, by the encoding or by the
  payload's first byte, into the same model.
"""

from __future__ import annotations

import json
from typing import Any, TypeVar

import pybase64
import pydantic

from schemas import packed
from schemas.errors import TwingraspError
from schemas.messages import MESSAGE_TYPES, Message

M = TypeVar("M", bound=Message)

ENCODING_PREFIX = "application/json"
PACKED_PREFIX = "application/x-twingrasp-packed"
PREFIXES = (ENCODING_PREFIX, PACKED_PREFIX)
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


class BadMagic(DecodeError):
    """A payload said to be packed does not start with the packed format's magic bytes."""


class TruncatedPayload(DecodeError):
    """A packed payload shorter (or longer) than its own lengths say: cut in transit, or two glued together."""


class BadHeader(DecodeError):
    """A packed payload's header is not a JSON object of the named schema with its bulk array left out."""


def encoding_of(model: type[Message] | Message) -> str:
    """The JSON encoding of a model (what MCAP ``json`` channels and JSON payloads carry)."""
    cls = model if isinstance(model, type) else type(model)
    return f"{ENCODING_PREFIX};{cls.SCHEMA}/{cls.VERSION}"


def packed_encoding_of(model: type[Message] | Message) -> str:
    cls = model if isinstance(model, type) else type(model)
    return f"{PACKED_PREFIX};{cls.SCHEMA}/{cls.VERSION}"


def wire_encoding_of(model: type[Message] | Message) -> str:
    """The encoding a model travels with on the bus: packed for the models whose ``WIRE`` is "packed"."""
    cls = model if isinstance(model, type) else type(model)
    return packed_encoding_of(cls) if cls.WIRE == "packed" else encoding_of(cls)


def is_twingrasp(encoding: str) -> bool:
    """Whether an encoding is one of ours (JSON or packed), whatever schema it names."""
    return encoding.partition(";")[0] in PREFIXES and ";" in encoding


def parse_encoding(encoding: str) -> tuple[str, int]:
    """``application/json;CameraCloud/1`` (or ``application/x-twingrasp-packed;...``) -> ('CameraCloud', 1)."""
    head, sep, schema = encoding.partition(";")
    if head not in PREFIXES or not sep:
        raise UnknownSchema(f"encoding {encoding!r} is not '{ENCODING_PREFIX};<Schema>/<version>' "
                            f"nor '{PACKED_PREFIX};<Schema>/<version>'")  # fmt: skip
    name, slash, version = schema.rpartition("/")
    if not slash or not version.isdigit():
        raise UnknownSchema(f"encoding {encoding!r} has no '<Schema>/<version>' suffix")
    return name, int(version)


_EMPTY_DATA = b'"data":""'


def encode(message: Message) -> bytes:
    """UTF-8 JSON bytes of a message.

    A message with a bulk array is dumped with the array's data empty and the base64 spliced in: pydantic
    writing a 6.6 MB string through a serializer takes ~10x longer (base64 needs no JSON escaping; a quote
    inside any string is escaped, so an empty ``"data":""`` can only be the key itself)."""
    name = packed.bulk_field(type(message))
    if name is None or len(getattr(message, name).data) < 4096:
        return message.model_dump_json().encode("utf-8")
    points = getattr(message, name)
    head = _header(message, name)
    at = head.find(_EMPTY_DATA)
    if at < 0 or head.find(_EMPTY_DATA, at + 1) >= 0:
        return message.model_dump_json().encode("utf-8")
    cut = at + len(_EMPTY_DATA) - 1
    return b"".join((head[:cut], pybase64.b64encode(points.data), head[cut:]))


def _header(message: Message, name: str) -> bytes:
    """The JSON of ``message`` with its bulk array ``name``'s data left out (the empty string)."""
    points = getattr(message, name)
    return message.model_copy(update={name: points.model_copy(update={"data": b""})}).model_dump_json().encode()


def pack(message: Message) -> bytes:
    """The packed bytes of a message with one bulk array (see :mod:`schemas.packed`)."""
    return b"".join(pack_parts(message))


def pack_parts(message: Message) -> tuple[bytes, bytes]:
    """The packed payload of ``message`` in two parts, its lead (prefix and header) and its array's bytes (the
    message's own, not copied): ``pack`` joins them; a writer into shared memory copies each once."""
    name = packed.bulk_field(type(message))
    if name is None:
        raise TypeError(f"{message.SCHEMA} has no single packed array to carry raw; send it as JSON")
    data = getattr(message, name).data
    return packed.lead(_header(message, name), len(data)), data


def encode_wire(message: Message) -> bytes:
    """The bytes of a message in its wire format (``wire_encoding_of``)."""
    return pack(message) if type(message).WIRE == "packed" else encode(message)


def is_packed(payload: bytes | bytearray | memoryview, encoding: str | None = None) -> bool:
    """Whether to read ``payload`` as packed: by the encoding when it is one of ours, else by its magic."""
    if encoding is not None and is_twingrasp(encoding):
        return encoding.startswith(PACKED_PREFIX + ";")
    return bytes(payload[: len(packed.MAGIC)]) == packed.MAGIC


def model_for(encoding: str) -> type[Message]:
    name, version = parse_encoding(encoding)
    model = MODELS.get(name)
    if model is None:
        raise UnknownSchema(f"unknown schema {name!r}; known: {', '.join(sorted(MODELS))}")
    if version != model.VERSION and version not in model.UPGRADES:
        raise VersionMismatch(f"{name} version {version} is not supported (this build speaks {model.VERSION})")
    return model


def screen(payload: bytes, encoding: str, model: type[Message] | None) -> DecodeError | None:
    """What is certainly wrong with a sample before it is decoded, from its encoding and first bytes.

    Cheap enough for a Zenoh callback: a keep-newest inbox may replace a sample unread, and a sample that is
    plainly not a ``model`` (or, with no model, names no known schema) must be reported even then. A foreign
    encoding (zenoh's default) is let through when a model is given: the bytes are judged on decoding. A packed
    payload has its fixed prefix read: magic, and lengths that add up to the payload's (no header parsed).
    """
    if is_packed(payload, encoding):
        what = model.SCHEMA if model is not None else encoding
        problem = packed.problem(payload)
        if problem is not None:
            return _ERRORS[problem[0]](f"{what}: {problem[1]}")
    elif bytes(payload[:64]).lstrip()[:1] != b"{":
        what = model.SCHEMA if model is not None else encoding
        return NotJson(f"{what}: payload of {len(payload)} bytes is not a JSON object (starts {bytes(payload[:8])!r})")
    if model is not None and not is_twingrasp(encoding):
        return None
    try:
        name, _ = parse_encoding(encoding)
        if model is not None and name != model.SCHEMA:
            return UnknownSchema(f"encoding {encoding!r} names {name}, but this key carries {model.SCHEMA}")
        model_for(encoding)  # a schema this build does not know, or another version of it
    except DecodeError as exc:
        return exc
    return None


def decode(payload: bytes | bytearray | memoryview, model: type[M] | str, *, encoding: str | None = None) -> M:
    """Decode bytes into ``model`` (a class, or an encoding string naming it), JSON or packed.

    The format is the one the encoding (``model`` when a string, else ``encoding``) names, or, for a foreign or
    no encoding, the one the payload's first bytes show. JSON: the fast path is pydantic's own JSON parser
    (about 3x faster than ``json.loads`` on a 6.6 MB cloud); bytes that fail it are parsed again the slow way,
    only to say exactly what is wrong with them. Packed: the header is parsed and validated with the array's
    bytes put back as a read-only view of ``payload`` (no copy when ``payload`` is ``bytes``).
    """
    if isinstance(model, str):
        encoding = model
    cls: type[Any] = model_for(model) if isinstance(model, str) else model
    if is_packed(payload, encoding):
        return _unpack(payload, cls)  # type: ignore[no-any-return]
    data = bytes(payload)
    try:
        return cls.model_validate_json(data)  # type: ignore[no-any-return]
    except pydantic.ValidationError:
        pass
    return _decode_slow(data, cls)


def _unpack(payload: bytes | bytearray | memoryview, cls: type[Any]) -> Any:
    problem = packed.problem(payload)
    if problem is not None:
        raise _ERRORS[problem[0]](f"{cls.SCHEMA}: {problem[1]}")
    name = packed.bulk_field(cls)
    if name is None:
        raise UnknownSchema(f"{cls.SCHEMA} has no packed array; it travels as JSON only")
    header, array = packed.split(payload)
    obj = _parse_json(header, cls, ("packed header", "packed header"), BadHeader)
    bulk = obj.get(name) if isinstance(obj, dict) else None
    if not isinstance(bulk, dict) or bulk.get("data") != "":
        got = "not a JSON object" if not isinstance(obj, dict) else f"{name!r} is not an array header with empty data"
        raise BadHeader(f"{cls.SCHEMA}: packed header is not a {cls.SCHEMA} with its array left out: {got}")
    obj[name] = {**bulk, "data": array}
    return validate(obj, cls)


def _decode_slow(payload: bytes, cls: type[Any]) -> Any:
    return validate(_parse_json(payload, cls, ("JSON", "payload"), NotJson), cls)


def _parse_json(data: bytes | memoryview, cls: type[Any], names: tuple[str, str], bad: type[DecodeError]) -> Any:
    """``data`` parsed as UTF-8 JSON with non-finite literals refused; ``names``: what holds a literal and what
    is not JSON, in the messages; ``bad``: the error of bytes that are not JSON."""
    try:
        return json.loads(bytes(data).decode("utf-8"), parse_constant=_reject_constant)
    except _NonFiniteLiteral as exc:
        raise NonFinite(f"{cls.SCHEMA}: {names[0]} holds the non-finite literal {exc.args[0]}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise bad(f"{cls.SCHEMA}: {names[1]} of {len(data)} bytes is not UTF-8 JSON: {exc}") from None


def validate(obj: Any, model: type[M]) -> M:
    """Validate already-parsed JSON into ``model``, mapping pydantic's errors onto the typed ones."""
    if not isinstance(obj, dict):
        raise ValidationFailed(f"{model.SCHEMA}: expected a JSON object, got {type(obj).__name__}")
    version = obj.get("schema_version", model.VERSION)
    if version != model.VERSION:
        upgrade = model.UPGRADES.get(version) if isinstance(version, int) else None
        if upgrade is None:
            raise VersionMismatch(
                f"{model.SCHEMA} schema_version {version!r} is not supported (this build speaks {model.VERSION})"
            )
        try:
            obj = upgrade(obj)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValidationFailed(f"{model.SCHEMA} version {version}: {exc}") from None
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


_ERRORS: dict[str, type[DecodeError]] = {
    "magic": BadMagic, "truncated": TruncatedPayload, "header": BadHeader, "array": BadArray,
}  # fmt: skip


def json_schema(model: type[Message]) -> dict[str, Any]:
    """The JSON Schema of a model, as written to MCAP and by ``twingrasp schemas``."""
    schema = model.model_json_schema()
    schema.setdefault("title", model.SCHEMA)
    schema["$id"] = f"twingrasp/{model.SCHEMA}/{model.VERSION}"
    return schema

