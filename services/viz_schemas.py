"""The JSON Schemas of the Foxglove messages twingrasp writes, for MCAP ``jsonschema`` records and live channels.

They are the published schemas of ``@foxglove/schemas`` 2.1.0 (foxglove-sdk ``schemas/jsonschema/``), built here
without their descriptions; ``tests/test_viz.py`` checks them against the vendored originals in
``tests/data/foxglove/``. The ``contentEncoding: base64`` of ``data`` fields matters: it is how Foxglove knows a
JSON string carries bytes (https://docs.foxglove.dev/docs/getting-started/custom/custom-schema-encodings).
"""

from __future__ import annotations

from typing import Any

POINT_CLOUD = "foxglove.PointCloud"
SCENE_UPDATE = "foxglove.SceneUpdate"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"


def _object(title: str | None, properties: dict[str, Any], *, required: bool = True) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": properties}
    if title is not None:
        out["title"] = title
    if required:
        out["required"] = list(properties)
    return out


def _numbers(title: str, names: str) -> dict[str, Any]:
    return _object(title, {n: {"type": "number"} for n in names})


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


def _enum(title: str, names: tuple[str, ...]) -> dict[str, Any]:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def _stamp_schema(title: str, signed: bool) -> dict[str, Any]:
    sec: dict[str, Any] = {"type": "integer"} if signed else {"type": "integer", "minimum": 0}
    nsec = {"type": "integer", "minimum": 0, "maximum": 999_999_999}
    return _object(title, {"sec": sec, "nsec": nsec}, required=False)


def _build_schemas() -> dict[str, dict[str, Any]]:
    vec3 = _numbers("foxglove.Vector3", "xyz")
    quat = _numbers("foxglove.Quaternion", "xyzw")
    pose = _object("foxglove.Pose", {"position": vec3, "orientation": quat})
    colour = _numbers("foxglove.Color", "rgba")
    point3 = _numbers("foxglove.Point3", "xyz")
    time = _stamp_schema("time", signed=False)
    string, number, boolean = {"type": "string"}, {"type": "number"}, {"type": "boolean"}
    indices = _array({"type": "integer", "minimum": 0})
    bytes_b64 = {"type": "string", "contentEncoding": "base64"}
    numeric = _enum("foxglove.NumericType", ("UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32"))
    numeric["oneOf"] += [{"title": "FLOAT32", "const": 7}, {"title": "FLOAT64", "const": 8}]
    field = _object(
        "foxglove.PackedElementField", {"name": string, "offset": {"type": "integer", "minimum": 0}, "type": numeric}
    )
    point_cloud = {
        "timestamp": time,
        "frame_id": string,
        "pose": pose,
        "point_stride": {"type": "integer", "minimum": 0},
        "fields": _array(field),
        "data": bytes_b64,
    }
    prim = {
        "arrows": ("Arrow", {"pose": pose, "shaft_length": number, "shaft_diameter": number}),
        "cubes": ("Cube", {"pose": pose, "size": vec3, "color": colour}),
        "spheres": ("Sphere", {"pose": pose, "size": vec3, "color": colour}),
        "cylinders": ("Cylinder", {"pose": pose, "size": vec3, "bottom_scale": number, "top_scale": number}),
        "lines": ("Line", {"type": _enum("foxglove.LineType", ("LINE_STRIP", "LINE_LOOP", "LINE_LIST"))}),
        "triangles": ("TriangleList", {"pose": pose, "points": _array(point3), "color": colour}),
        "texts": ("Text", {"pose": pose, "billboard": boolean, "font_size": number, "scale_invariant": boolean}),
        "models": ("Model", {"pose": pose, "scale": vec3, "color": colour, "override_color": boolean}),
    }
    prim["arrows"][1].update(head_length=number, head_diameter=number, color=colour)
    prim["cylinders"][1]["color"] = colour
    prim["lines"][1].update(pose=pose, thickness=number, scale_invariant=boolean, points=_array(point3), color=colour)
    prim["lines"][1].update(colors=_array(colour), indices=indices)
    prim["triangles"][1].update(colors=_array(colour), indices=indices)
    prim["texts"][1].update(color=colour, text=string)
    prim["models"][1].update(url=string, media_type=string, data=bytes_b64)
    entity = {
        "timestamp": time,
        "frame_id": string,
        "id": string,
        "lifetime": _stamp_schema("duration", signed=True),
        "frame_locked": boolean,
        "metadata": _array(_object("foxglove.KeyValuePair", {"key": string, "value": string})),
    }
    entity |= {name: _array(_object(f"foxglove.{kind}Primitive", props)) for name, (kind, props) in prim.items()}
    deletion = {
        "timestamp": time,
        "type": _enum("foxglove.SceneEntityDeletionType", ("MATCHING_ID", "ALL")),
        "id": string,
    }
    scene_update = {
        "deletions": _array(_object("foxglove.SceneEntityDeletion", deletion)),
        "entities": _array(_object("foxglove.SceneEntity", entity)),
    }
    transform = {
        "timestamp": time,
        "parent_frame_id": string,
        "child_frame_id": string,
        "translation": vec3,
        "rotation": quat,
    }
    frame_transforms = {"transforms": _array(_object("foxglove.FrameTransform", transform))}
    return {
        POINT_CLOUD: _object(POINT_CLOUD, point_cloud),
        SCENE_UPDATE: _object(SCENE_UPDATE, scene_update),
        FRAME_TRANSFORMS: _object(FRAME_TRANSFORMS, frame_transforms),
    }


FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = _build_schemas()
"""Foxglove schema name -> its JSON Schema (for an MCAP ``jsonschema`` schema record or a WebSocket channel)."""
