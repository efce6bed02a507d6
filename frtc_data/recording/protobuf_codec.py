"""Protobuf codecs for ``mcap-protobuf`` recordings.

Images use Foxglove's own schemas with their real field numbers:
``foxglove.CompressedImage`` (timestamp=1, data=2, format=3, frame_id=4) and
``foxglove.RawImage`` (timestamp=1, width=2, height=3, encoding=4, step=5, data=6,
frame_id=7), ``timestamp`` being a ``google.protobuf.Timestamp``.

Every other ROS type ``pkg/msg/Type`` becomes a proto3 message ``pkg.Type`` (file
``pkg/Type.proto``) with the ROS fields in ROS order, numbered from 1. A field
``header`` of type ``std_msgs/Header`` becomes two fields, ``timestamp``
(google.protobuf.Timestamp, the capture stamp) and ``frame_id``; ``Time``/``Duration``
become ``google.protobuf.Timestamp``/``Duration``; ``uint8``/``char`` arrays become
``bytes``; other arrays become ``repeated`` fields; nested types nested messages.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, duration_pb2, timestamp_pb2
from google.protobuf.message_factory import GetMessageClass
from rosbags.typesys.base import Nodetype, normalize_fieldname

from frtc_data.errors import FrtcUserError
from frtc_data.recording.codec import TopicCodec
from frtc_data.recording.rostypes import BYTE_TYPES, RosTypes, is_flat_header

FDP = descriptor_pb2.FieldDescriptorProto
_SCALARS: dict[str, int] = {
    "bool": FDP.TYPE_BOOL,
    "int8": FDP.TYPE_INT32,
    "int16": FDP.TYPE_INT32,
    "int32": FDP.TYPE_INT32,
    "int64": FDP.TYPE_INT64,
    "uint8": FDP.TYPE_UINT32,
    "byte": FDP.TYPE_UINT32,
    "char": FDP.TYPE_UINT32,
    "octet": FDP.TYPE_UINT32,
    "uint16": FDP.TYPE_UINT32,
    "uint32": FDP.TYPE_UINT32,
    "uint64": FDP.TYPE_UINT64,
    "float32": FDP.TYPE_FLOAT,
    "float64": FDP.TYPE_DOUBLE,
    "string": FDP.TYPE_STRING,
}
_WELL_KNOWN = {  # ROS type -> (protobuf type name, its file)
    "builtin_interfaces/msg/Time":
        (".google.protobuf.Timestamp", "google/protobuf/timestamp.proto"),
    "builtin_interfaces/msg/Duration":
        (".google.protobuf.Duration", "google/protobuf/duration.proto"),
}  # fmt: skip
_FOXGLOVE_FIELDS = {
    "CompressedImage": [
        ("timestamp", 1, FDP.TYPE_MESSAGE), ("data", 2, FDP.TYPE_BYTES),
        ("format", 3, FDP.TYPE_STRING), ("frame_id", 4, FDP.TYPE_STRING),
    ],
    "RawImage": [
        ("timestamp", 1, FDP.TYPE_MESSAGE), ("width", 2, FDP.TYPE_FIXED32),
        ("height", 3, FDP.TYPE_FIXED32), ("encoding", 4, FDP.TYPE_STRING),
        ("step", 5, FDP.TYPE_FIXED32), ("data", 6, FDP.TYPE_BYTES),
        ("frame_id", 7, FDP.TYPE_STRING),
    ],
}  # fmt: skip
# Multi-byte pixel encodings Foxglove defines as little endian.
_SWAP_DTYPES = {"mono16": np.uint16, "16UC1": np.uint16, "16SC1": np.int16, "32FC1": np.float32}

Filler = Callable[[Any, Any], None]  # (protobuf message, rosbags dataclass) -> None


def foxglove_image_format(ros_format: str) -> str:
    """ROS ``CompressedImage.format`` (``"bgr8; jpeg compressed bgr8"``) -> ``jpeg``/``png``."""
    text = ros_format.lower()
    if "compresseddepth" in text:
        raise FrtcUserError(
            f"CompressedImage format {ros_format!r} (compressedDepth) has no Foxglove "
            "equivalent; write the depth as sensor_msgs/msg/Image 16UC1 instead"
        )
    for name in ("jpeg", "png", "webp", "avif"):
        if name in text or (name == "jpeg" and "jpg" in text):
            return name
    return ros_format


class ProtobufCodecs:
    """Builds protobuf schemas (FileDescriptorSets) and encoders from ROS 2 types."""

    def __init__(self, types: RosTypes) -> None:
        self.types = types
        self.pool = descriptor_pool.DescriptorPool()
        self.files: dict[str, descriptor_pb2.FileDescriptorProto] = {}
        self._fillers: dict[str, Filler] = {}
        for module in (timestamp_pb2, duration_pb2):
            proto = descriptor_pb2.FileDescriptorProto()
            module.DESCRIPTOR.CopyToProto(proto)
            self._add_file(proto)

    def codec(self, msgtype: str) -> TopicCodec:
        """The protobuf codec of ``msgtype`` (Foxglove schemas for images)."""
        fill: Filler
        if msgtype == "sensor_msgs/msg/CompressedImage":
            full_name, fill = self._foxglove("CompressedImage"), _fill_compressed_image
        elif msgtype == "sensor_msgs/msg/Image":
            full_name, fill = self._foxglove("RawImage"), _fill_raw_image
        else:
            full_name, fill = self._message(msgtype), self._filler(msgtype)
        cls = GetMessageClass(self.pool.FindMessageTypeByName(full_name))
        file_name = self.pool.FindMessageTypeByName(full_name).file.name
        types = self.types

        def encode(msg: Any) -> bytes:
            pb = cls()
            fill(pb, types.build(msgtype, msg))
            return pb.SerializeToString()

        schema = self._descriptor_set(file_name).SerializeToString()
        return TopicCodec(full_name, "protobuf", schema, "protobuf", encode)

    # --- schemas -----------------------------------------------------------------------

    def _add_file(self, proto: descriptor_pb2.FileDescriptorProto) -> None:
        self.pool.Add(proto)
        self.files[proto.name] = proto

    def _descriptor_set(self, file_name: str) -> descriptor_pb2.FileDescriptorSet:
        out = descriptor_pb2.FileDescriptorSet()
        seen: set[str] = set()

        def visit(name: str) -> None:
            if name in seen:
                return
            seen.add(name)
            for dep in self.files[name].dependency:
                visit(dep)
            out.file.append(self.files[name])

        visit(file_name)
        return out

    def _foxglove(self, name: str) -> str:
        file_name = f"foxglove/{name}.proto"
        if file_name not in self.files:
            proto = descriptor_pb2.FileDescriptorProto(
                name=file_name, package="foxglove", syntax="proto3",
                dependency=["google/protobuf/timestamp.proto"],
            )  # fmt: skip
            message = proto.message_type.add(name=name)
            for field_name, number, kind in _FOXGLOVE_FIELDS[name]:
                field = message.field.add(
                    name=field_name, number=number, type=kind, label=FDP.LABEL_OPTIONAL
                )
                if kind == FDP.TYPE_MESSAGE:
                    field.type_name = ".google.protobuf.Timestamp"
            self._add_file(proto)
        return f"foxglove.{name}"

    def _message(self, msgtype: str) -> str:
        """Add ``pkg/Type.proto`` (and its dependencies) to the pool; return ``pkg.Type``."""
        pkg, _, name = msgtype.split("/")
        file_name = f"{pkg}/{name}.proto"
        if file_name in self.files:
            return f"{pkg}.{name}"
        proto = descriptor_pb2.FileDescriptorProto(name=file_name, package=pkg, syntax="proto3")
        message = proto.message_type.add(name=name)
        deps: list[str] = []
        for number, (field_name, desc) in enumerate(self._proto_fields(msgtype), start=1):
            kind, label, type_name, dep = self._field_type(desc)
            field = message.field.add(name=field_name, number=number, type=kind, label=label)
            if type_name:
                field.type_name = type_name
            if dep and dep not in deps and dep != file_name:
                deps.append(dep)
        proto.dependency.extend(deps)
        self._add_file(proto)
        return f"{pkg}.{name}"

    def _proto_fields(self, msgtype: str) -> list[tuple[str, Any]]:
        """ROS fields with ``header: Header`` flattened to ``timestamp`` + ``frame_id``."""
        out: list[tuple[str, Any]] = []
        for name, desc in self.types.fields(msgtype):
            if is_flat_header(name, desc):
                out.append(("timestamp", (Nodetype.NAME, "builtin_interfaces/msg/Time")))
                out.append(("frame_id", (Nodetype.BASE, ("string", 0))))
            else:
                out.append((name, desc))
        return out

    def _field_type(self, desc: Any) -> tuple[int, int, str, str]:
        """(type, label, type_name, dependency file) of a ROS field descriptor."""
        kind, args = desc
        optional, repeated = FDP.LABEL_OPTIONAL, FDP.LABEL_REPEATED
        if kind == Nodetype.BASE:
            return _SCALARS[args[0]], optional, "", ""
        if kind == Nodetype.NAME:
            return (FDP.TYPE_MESSAGE, optional, *self._message_ref(args))
        (sub_kind, sub_args), _ = args
        if sub_kind == Nodetype.BASE:
            if sub_args[0] in BYTE_TYPES:
                return FDP.TYPE_BYTES, optional, "", ""
            return _SCALARS[sub_args[0]], repeated, "", ""
        return (FDP.TYPE_MESSAGE, repeated, *self._message_ref(sub_args))

    def _message_ref(self, msgtype: str) -> tuple[str, str]:
        if msgtype in _WELL_KNOWN:
            return _WELL_KNOWN[msgtype]
        full_name = self._message(msgtype)
        return "." + full_name, self.pool.FindMessageTypeByName(full_name).file.name

    # --- encoding ----------------------------------------------------------------------

    def _filler(self, msgtype: str) -> Filler:
        filler = self._fillers.get(msgtype)
        if filler is None:
            steps = [self._field_filler(name, desc) for name, desc in self.types.fields(msgtype)]

            def filler(pb: Any, obj: Any) -> None:
                for step in steps:
                    step(pb, obj)

            self._fillers[msgtype] = filler
        return filler

    def _field_filler(self, name: str, desc: Any) -> Filler:
        attr = normalize_fieldname(name)
        kind, args = desc
        if is_flat_header(name, desc):
            return lambda pb, obj: _fill_header(pb, getattr(obj, attr))
        if kind == Nodetype.BASE:
            return lambda pb, obj: setattr(pb, name, getattr(obj, attr))
        if kind == Nodetype.NAME:
            if args in _WELL_KNOWN:
                return lambda pb, obj: _fill_time(getattr(pb, name), getattr(obj, attr))
            return lambda pb, obj: self._filler(args)(getattr(pb, name), getattr(obj, attr))
        (sub_kind, sub_args), _ = args
        if sub_kind == Nodetype.BASE and sub_args[0] in BYTE_TYPES:
            return lambda pb, obj: setattr(pb, name, np.asarray(getattr(obj, attr)).tobytes())
        if sub_kind == Nodetype.BASE:
            return lambda pb, obj: getattr(pb, name).extend(_as_list(getattr(obj, attr)))
        if sub_args in _WELL_KNOWN:

            def fill_times(pb: Any, obj: Any) -> None:
                for item in getattr(obj, attr):
                    _fill_time(getattr(pb, name).add(), item)

            return fill_times

        def fill_messages(pb: Any, obj: Any) -> None:
            fill = self._filler(sub_args)
            for item in getattr(obj, attr):
                fill(getattr(pb, name).add(), item)

        return fill_messages


def _as_list(values: Any) -> list[Any]:
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


def _fill_time(pb: Any, stamp: Any) -> None:
    pb.seconds = int(stamp.sec)
    pb.nanos = int(stamp.nanosec)


def _fill_header(pb: Any, header: Any) -> None:
    _fill_time(pb.timestamp, header.stamp)
    pb.frame_id = header.frame_id


def _fill_compressed_image(pb: Any, msg: Any) -> None:
    _fill_header(pb, msg.header)
    pb.format = foxglove_image_format(msg.format)
    pb.data = np.asarray(msg.data).tobytes()


def _fill_raw_image(pb: Any, msg: Any) -> None:
    _fill_header(pb, msg.header)
    pb.width, pb.height, pb.step = msg.width, msg.height, msg.step
    pb.encoding = msg.encoding
    pb.data = little_endian_pixels(msg)


def little_endian_pixels(msg: Any) -> bytes:
    """Image bytes in little-endian order (Foxglove's convention for 16/32-bit encodings)."""
    data = np.asarray(msg.data, dtype=np.uint8)
    dtype = _SWAP_DTYPES.get(msg.encoding)
    if msg.is_bigendian and dtype is not None:
        return data.view(np.dtype(dtype).newbyteorder(">")).astype(dtype).tobytes()
    return data.tobytes()
