"""Per-topic codecs: how one message type is described (schema) and serialised (bytes).

A :class:`TopicCodec` is what a container needs to register a channel and write its
messages. :class:`RosCodecs` produces CDR (ROS 2) or ros1-serialised messages with
``ros2msg`` / ``ros1msg`` schema text generated from the typestore.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from frtc_data.errors import FrtcUserError
from frtc_data.recording.rostypes import RosTypes, ros1_msgtype


@dataclass(frozen=True)
class TopicCodec:
    """Schema and serialiser of one message type in one format."""

    schema_name: str  # e.g. sensor_msgs/msg/Image, sensor_msgs/Image, foxglove.RawImage
    schema_encoding: str  # ros2msg | ros1msg | protobuf | jsonschema
    schema_data: bytes  # definition text, FileDescriptorSet or JSON Schema
    message_encoding: str  # cdr | ros1 | protobuf | json
    encode: Callable[[Any], bytes | memoryview]  # nested dict -> serialised message


class CodecFactory(Protocol):
    """Builds the codec of a (normalised, known) ROS message type."""

    types: RosTypes

    def codec(self, msgtype: str) -> TopicCodec: ...


class RosCodecs:
    """ROS-native codecs: CDR + ros2msg (``ros_version`` 2) or ros1 + ros1msg (1)."""

    def __init__(self, types: RosTypes) -> None:
        self.types = types

    def codec(self, msgtype: str) -> TopicCodec:
        """The codec of ``msgtype`` (``pkg/msg/Type``)."""
        types = self.types
        store = types.store
        text, _ = store.generate_msgdef(msgtype, ros_version=types.ros_version)
        serialize: Callable[[object, str], memoryview]
        if types.ros_version == 2:
            name, schema_encoding, message_encoding = msgtype, "ros2msg", "cdr"
            serialize = store.serialize_cdr
        else:
            name, schema_encoding, message_encoding = ros1_msgtype(msgtype), "ros1msg", "ros1"
            serialize = store.serialize_ros1

        def encode(msg: Any) -> memoryview:
            built = types.build(msgtype, msg)
            try:
                return serialize(built, msgtype)
            except Exception as exc:  # struct.error / OverflowError on out-of-range values
                raise FrtcUserError(
                    f"cannot serialise a {msgtype} message: {exc}; check the field values"
                ) from exc

        return TopicCodec(name, schema_encoding, text.encode(), message_encoding, encode)
