"""JSON codecs for ``mcap-json`` recordings (schema encoding ``jsonschema``).

Images use the Foxglove JSON image schemas: ``foxglove.CompressedImage``
(``timestamp``, ``frame_id``, ``data``, ``format``) and ``foxglove.RawImage``
(``timestamp``, ``frame_id``, ``width``, ``height``, ``encoding``, ``step``, ``data``),
``data`` base64-encoded and ``timestamp`` as ``{"sec": s, "nsec": ns}``.

Every other ROS type ``pkg/msg/Type`` gets a JSON Schema titled ``pkg.Type`` with the ROS
fields; ``header: Header`` becomes ``timestamp`` ``{sec, nsec}`` + ``frame_id`` (as in the
protobuf layout), ``Time``/``Duration`` become ``{sec, nsec}``, ``uint8``/``char`` arrays
base64 strings (``contentEncoding: base64``), other arrays JSON arrays.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from rosbags.typesys.base import Nodetype, normalize_fieldname

from frtc_data.recording.codec import TopicCodec
from frtc_data.recording.protobuf_codec import foxglove_image_format, little_endian_pixels
from frtc_data.recording.rostypes import BYTE_TYPES, TIME_TYPES, RosTypes, is_flat_header

_TIME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_B64: dict[str, Any] = {"type": "string", "contentEncoding": "base64"}
_STRING: dict[str, Any] = {"type": "string"}
_UINT32: dict[str, Any] = {"type": "integer", "minimum": 0}
_FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "CompressedImage": {
        "timestamp": _TIME_SCHEMA, "frame_id": _STRING, "data": _B64, "format": _STRING,
    },
    "RawImage": {
        "timestamp": _TIME_SCHEMA, "frame_id": _STRING, "width": _UINT32, "height": _UINT32,
        "encoding": _STRING, "step": _UINT32, "data": _B64,
    },
}  # fmt: skip

ToJson = Callable[[Any], Any]  # rosbags dataclass -> JSON-ready value


def _time(stamp: Any) -> dict[str, int]:
    return {"sec": int(stamp.sec), "nsec": int(stamp.nanosec)}


def _b64(data: Any) -> str:
    raw = data if isinstance(data, bytes) else np.asarray(data, dtype=np.uint8).tobytes()
    return base64.b64encode(raw).decode("ascii")


def _float(value: float) -> float | str:
    """JSON has no NaN/inf: they are written as the strings "nan", "inf", "-inf"."""
    return value if math.isfinite(value) else str(value)


class JsonCodecs:
    """Builds JSON Schemas and encoders from ROS 2 types."""

    def __init__(self, types: RosTypes) -> None:
        self.types = types
        self._converters: dict[str, ToJson] = {}

    def codec(self, msgtype: str) -> TopicCodec:
        """The JSON codec of ``msgtype`` (Foxglove JSON schemas for images)."""
        convert: ToJson
        if msgtype == "sensor_msgs/msg/CompressedImage":
            name, convert = "foxglove.CompressedImage", _compressed_image
            schema = _object_schema(name, _FOXGLOVE_SCHEMAS["CompressedImage"])
        elif msgtype == "sensor_msgs/msg/Image":
            name, convert = "foxglove.RawImage", _raw_image
            schema = _object_schema(name, _FOXGLOVE_SCHEMAS["RawImage"])
        else:
            pkg, _, short = msgtype.split("/")
            name, convert = f"{pkg}.{short}", self._converter(msgtype)
            schema = self._schema(msgtype)
            schema["title"] = name
            schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        types = self.types

        def encode(msg: Any) -> bytes:
            payload = convert(types.build(msgtype, msg))
            return json.dumps(payload, separators=(",", ":")).encode()

        return TopicCodec(name, "jsonschema", json.dumps(schema).encode(), "json", encode)

    def _schema(self, msgtype: str) -> dict[str, Any]:
        props: dict[str, Any] = {}
        for name, desc in self.types.fields(msgtype):
            if is_flat_header(name, desc):
                props["timestamp"] = _TIME_SCHEMA
                props["frame_id"] = _STRING
            else:
                props[name] = self._field_schema(desc)
        return {"type": "object", "title": msgtype, "properties": props}

    def _field_schema(self, desc: Any) -> dict[str, Any]:
        kind, args = desc
        if kind == Nodetype.BASE:
            return _base_schema(args[0])
        if kind == Nodetype.NAME:
            return _TIME_SCHEMA if args in TIME_TYPES else self._schema(args)
        (sub_kind, sub_args), length = args
        if sub_kind == Nodetype.BASE and sub_args[0] in BYTE_TYPES:
            return _B64
        schema: dict[str, Any] = {
            "type": "array",
            "items": self._field_schema((sub_kind, sub_args)),
        }
        if kind == Nodetype.ARRAY and length:
            schema["minItems"] = schema["maxItems"] = length
        return schema

    def _converter(self, msgtype: str) -> ToJson:
        convert = self._converters.get(msgtype)
        if convert is None:
            steps = [self._field_converter(name, desc) for name, desc in self.types.fields(msgtype)]

            def convert(obj: Any) -> dict[str, Any]:
                out: dict[str, Any] = {}
                for step in steps:
                    step(obj, out)
                return out

            self._converters[msgtype] = convert
        return convert

    def _field_converter(self, name: str, desc: Any) -> Callable[[Any, dict[str, Any]], None]:
        attr = normalize_fieldname(name)
        if is_flat_header(name, desc):

            def header(obj: Any, out: dict[str, Any]) -> None:
                value = getattr(obj, attr)
                out["timestamp"] = _time(value.stamp)
                out["frame_id"] = value.frame_id

            return header
        value_of = self._value_converter(desc)

        def field(obj: Any, out: dict[str, Any]) -> None:
            out[name] = value_of(getattr(obj, attr))

        return field

    def _value_converter(self, desc: Any) -> ToJson:
        kind, args = desc
        if kind == Nodetype.BASE:
            return _float if args[0].startswith("float") else (lambda value: value)
        if kind == Nodetype.NAME:
            return _time if args in TIME_TYPES else (lambda value: self._converter(args)(value))
        (sub_kind, sub_args), _ = args
        if sub_kind == Nodetype.BASE and sub_args[0] in BYTE_TYPES:
            return _b64
        if sub_kind == Nodetype.BASE and sub_args[0].startswith("float"):
            return lambda values: [_float(v) for v in np.asarray(values).tolist()]
        if sub_kind == Nodetype.BASE:
            return lambda values: (
                values.tolist() if isinstance(values, np.ndarray) else list(values)
            )
        item = self._value_converter((sub_kind, sub_args))
        return lambda values: [item(v) for v in values]


def _base_schema(type_name: str) -> dict[str, Any]:
    if type_name == "string":
        return {"type": "string"}
    if type_name == "bool":
        return {"type": "boolean"}
    if type_name.startswith("float"):
        return {"type": "number"}
    return {"type": "integer"}


def _object_schema(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": props,
    }


def _compressed_image(msg: Any) -> dict[str, Any]:
    return {
        "timestamp": _time(msg.header.stamp),
        "frame_id": msg.header.frame_id,
        "data": _b64(msg.data),
        "format": foxglove_image_format(msg.format),
    }


def _raw_image(msg: Any) -> dict[str, Any]:
    return {
        "timestamp": _time(msg.header.stamp),
        "frame_id": msg.header.frame_id,
        "width": int(msg.width),
        "height": int(msg.height),
        "encoding": msg.encoding,
        "step": int(msg.step),
        "data": _b64(little_endian_pixels(msg)),
    }
