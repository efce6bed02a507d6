"""Decoders for MCAP payloads that are not ROS: protobuf and JSON channels.

Protobuf payloads decode to protobuf messages built from the channel's
``FileDescriptorSet``. JSON payloads decode to ``dict``; string fields that the
channel's JSON Schema marks ``"contentEncoding": "base64"`` (the Foxglove image
schemas' ``data``) are decoded to ``bytes``.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Callable
from typing import Any

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from frtc_data.errors import RecordingError

Decoder = Callable[[bytes | memoryview], Any]

# Foxglove schemas whose ``data`` is base64 in JSON even when a schema omits the hint.
_BASE64_DATA_SCHEMAS = frozenset(
    {
        "foxglove.CompressedImage",
        "foxglove.RawImage",
        "foxglove.CompressedVideo",
        "foxglove.PointCloud",
        "foxglove.Grid",
    }
)


def protobuf_decoder(topic: str, name: str, data: bytes) -> Decoder | None:
    """A decoder for protobuf channel ``topic`` with schema ``name`` (None if unusable)."""
    try:
        inner = ProtobufDecoderFactory().decoder_for(
            "protobuf", Schema(id=1, name=name, encoding="protobuf", data=data)
        )
    except Exception:  # any broken descriptor set means "no definition"
        return None
    if inner is None:
        return None

    def decode(raw: bytes | memoryview) -> Any:
        try:
            return inner(bytes(raw))
        except Exception as err:  # protobuf raises its own DecodeError
            raise RecordingError(f"a message on {topic} does not decode as {name}") from err

    return decode


def json_decoder(topic: str, name: str, schema_text: str) -> Decoder:
    """A decoder for JSON channel ``topic``: bytes -> dict, base64 fields -> bytes."""
    paths = base64_paths(schema_text)
    if not paths and name in _BASE64_DATA_SCHEMAS:
        paths = [("data",)]

    def decode(raw: bytes | memoryview) -> Any:
        try:
            value = json.loads(bytes(raw))
            for path in paths:
                _decode_base64(value, path)
        except (ValueError, binascii.Error) as err:
            raise RecordingError(f"a message on {topic} is not valid JSON ({err})") from err
        return value

    return decode


def base64_paths(schema_text: str) -> list[tuple[str, ...]]:
    """Paths of the object properties a JSON Schema marks ``contentEncoding: base64``."""
    try:
        schema = json.loads(schema_text) if schema_text.strip() else {}
    except ValueError:
        return []
    found: list[tuple[str, ...]] = []
    _collect(schema, (), found)
    return found


def _collect(node: Any, prefix: tuple[str, ...], found: list[tuple[str, ...]]) -> None:
    if not isinstance(node, dict):
        return
    if node.get("contentEncoding") == "base64" and prefix:
        found.append(prefix)
    properties = node.get("properties")
    if isinstance(properties, dict) and len(prefix) < 8:
        for key, child in properties.items():
            _collect(child, (*prefix, str(key)), found)


def _decode_base64(value: Any, path: tuple[str, ...]) -> None:
    for key in path[:-1]:
        if not isinstance(value, dict):
            return
        value = value.get(key)
    if isinstance(value, dict) and isinstance(value.get(path[-1]), str):
        value[path[-1]] = base64.b64decode(value[path[-1]])
