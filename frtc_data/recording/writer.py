"""``RecordingWriter``: one streaming API that writes every supported recording format.

    with RecordingWriter("run.mcap", "mcap") as w:
        w.write("/follower/joint_states", "sensor_msgs/msg/JointState", log_time_ns,
                {"header": {"stamp": {"sec": 1, "nanosec": 0}}, "position": [0.1, 0.2]})

Messages are nested dicts of ROS fields; the writer serialises each one as it arrives
(CDR, ros1, protobuf or JSON, by format) and hands it to a chunked container. An
exception inside the ``with`` block, or a close that fails (a full disk), removes the partial
output.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError, did_you_mean
from frtc_data.recording.codec import CodecFactory, RosCodecs, TopicCodec
from frtc_data.recording.containers import (
    Container,
    McapContainer,
    Rosbag1Container,
    Rosbag2Container,
)
from frtc_data.recording.formats import FORMAT_INFO, RECORDING_FORMATS, FormatInfo
from frtc_data.recording.json_codec import JsonCodecs
from frtc_data.recording.protobuf_codec import ProtobufCodecs
from frtc_data.recording.rostypes import RosTypes, normalize_msgtype

MCAP_CHUNK_SIZE = (
    4 * 1024 * 1024
)  # default bytes per MCAP chunk before it is compressed and flushed
_MCAP_PROFILES = {"mcap": "ros2", "mcap-ros1": "ros1", "mcap-protobuf": "", "mcap-json": ""}


class _Channel:
    """Per-topic state: the type, its codec, the container's handle and a count."""

    __slots__ = ("codec", "count", "handle", "msgtype")

    def __init__(self, msgtype: str, codec: TopicCodec, handle: Any) -> None:
        self.msgtype = msgtype
        self.codec = codec
        self.handle = handle
        self.count = 0


class RecordingWriter:
    """Streaming writer for the formats in :data:`RECORDING_FORMATS`.

    ``path`` must not exist (a file for ``ros1``/``mcap*``, a folder for ``ros2*``).
    ``compression``: ``"auto"`` (the format's default: zstd chunks for MCAP, none for
    bags), ``None``, or one the format takes (ros1: lz4/bz2; mcap*: zstd/lz4).
    ``chunk_size``: bytes buffered per chunk before it goes to disk (None: 4 MiB for MCAP,
    rosbags' 1 MiB for ros1; rosbags fixes it at 1 MiB for the ros2 formats).
    """

    def __init__(
        self,
        path: str | Path,
        fmt: str,
        *,
        compression: str | None = "auto",
        chunk_size: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.info = _format_info(fmt)
        self.fmt = fmt
        compression = _check_compression(self.info, compression)
        if fmt == "ros1" and self.path.suffix != ".bag":
            raise FrtcUserError(
                f"a ros1 recording needs a .bag name (readers detect bags by it), not {self.path}"
            )
        if self.path.exists():
            raise FrtcUserError(f"{self.path} already exists: remove it or choose another path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.types = RosTypes(ros_version=1 if fmt in ("ros1", "mcap-ros1") else 2)
        self.codecs = _codec_factory(fmt, self.types)
        self.container = _open_container(self.path, fmt, self.types, compression, chunk_size)
        self._channels: dict[str, _Channel] = {}
        self._codecs: dict[str, TopicCodec] = {}
        self._names: dict[str, str] = {}
        self._closed = False

    def register_type(self, msgtype: str, msgdef: str) -> None:
        """Define a custom type from ``.msg`` text before its first message is written.

        ``msgdef`` is the type's own definition, optionally followed by its dependencies as
        ``===`` / ``MSG: pkg/Type`` blocks (the layout ROS 1 bags embed).
        """
        name = self.types.register(msgtype, msgdef)
        self._names[msgtype] = name

    def write(self, topic: str, msgtype: str, log_time_ns: int, msg: Any) -> None:
        """Append one message (a nested dict of fields) at ``log_time_ns`` (int, >= 0)."""
        if self._closed:
            raise FrtcUserError(f"{self.path} is already closed; open a new RecordingWriter")
        if isinstance(log_time_ns, np.integer):
            log_time_ns = int(log_time_ns)
        if not isinstance(log_time_ns, int) or isinstance(log_time_ns, bool) or log_time_ns < 0:
            raise FrtcUserError(
                f"log time {log_time_ns!r} on {topic!r} must be a non-negative int of nanoseconds"
            )
        channel = self._channels.get(topic)
        if channel is None:
            name, codec = self._codec(topic, msgtype)
            data = codec.encode(msg)  # a bad first message registers no channel
            channel = _Channel(name, codec, self.container.add_channel(topic, name, codec))
            self._channels[topic] = channel
        else:
            if msgtype != channel.msgtype and self._name(msgtype) != channel.msgtype:
                raise FrtcUserError(
                    f"topic {topic!r} was first written as {channel.msgtype}, not {msgtype}: "
                    "one topic carries one message type"
                )
            data = channel.codec.encode(msg)
        self.container.write(channel.handle, log_time_ns, data)
        channel.count += 1

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, by topic."""
        return {topic: channel.count for topic, channel in self._channels.items()}

    def close(self) -> None:
        """Finish the recording (indexes, summary, metadata.yaml). Idempotent."""
        if not self._closed:
            self._closed = True
            self.container.close()

    def abort(self) -> None:
        """Stop writing and remove the partial output."""
        if self._closed:
            return
        self._closed = True
        try:
            self.container.abort()
        finally:
            self._remove_output()

    def _remove_output(self) -> None:
        if self.path.is_dir():
            shutil.rmtree(self.path, ignore_errors=True)
        else:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            try:
                self.close()
            except BaseException:  # a full disk while finishing: no half-written recording
                self._remove_output()
                raise
        else:
            self.abort()

    def _name(self, msgtype: str) -> str:
        name = self._names.get(msgtype)
        if name is None:
            name = normalize_msgtype(msgtype)
            self._names[msgtype] = name
        return name

    def _codec(self, topic: str, msgtype: str) -> tuple[str, TopicCodec]:
        """The normalised type name and codec of a new topic's type."""
        if not isinstance(topic, str) or not topic:
            raise FrtcUserError(f"topic {topic!r} must be a non-empty string")
        name = self.types.require(self._name(msgtype))
        codec = self._codecs.get(name)
        if codec is None:
            codec = self.codecs.codec(name)
            self._codecs[name] = codec
        return name, codec


def _format_info(fmt: str) -> FormatInfo:
    info = FORMAT_INFO.get(fmt)
    if info is None:
        raise FrtcUserError(
            f"unknown recording format {fmt!r}{did_you_mean(fmt, RECORDING_FORMATS)}; "
            f"choose one of {', '.join(RECORDING_FORMATS)}"
        )
    return info


def _check_compression(info: FormatInfo, compression: str | None) -> str | None:
    if compression == "auto":
        return info.default_compression
    if compression not in info.compressions:
        allowed = ", ".join(str(c) for c in info.compressions)
        raise FrtcUserError(
            f"format {info.name!r} does not take compression {compression!r}; use one of {allowed}"
        )
    return compression


def _codec_factory(fmt: str, types: RosTypes) -> CodecFactory:
    if fmt == "mcap-protobuf":
        return ProtobufCodecs(types)
    if fmt == "mcap-json":
        return JsonCodecs(types)
    return RosCodecs(types)


def _open_container(
    path: Path, fmt: str, types: RosTypes, compression: str | None, chunk_size: int | None
) -> Container:
    if chunk_size is not None and chunk_size < 1:
        raise FrtcUserError(f"chunk_size must be a positive number of bytes, got {chunk_size}")
    if fmt == "ros1":
        return Rosbag1Container(path, types, compression, chunk_size)
    if fmt == "ros2":
        return Rosbag2Container(path, types, "mcap")
    if fmt == "ros2-sqlite3":
        return Rosbag2Container(path, types, "sqlite3")
    return McapContainer(path, _MCAP_PROFILES[fmt], compression, chunk_size or MCAP_CHUNK_SIZE)
