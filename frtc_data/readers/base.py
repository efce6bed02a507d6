"""The reader contract every container (ROS1 bag, ROS2 bag, MCAP) implements.

A ``Recording`` lists its topics and streams its messages in log-time order. Decoding
is lazy: ``Message.decode()`` deserialises on demand, so a timestamp-only pass over an
image topic never builds pixel arrays it does not need.

Decoded payloads are attribute objects (rosbags dataclasses, mcap-ros decoded
messages, protobuf messages) or, for JSON channels, ``dict``s; field access in the
converter goes through :mod:`frtc_data.convert.fields`, which handles both.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol


@dataclass(frozen=True)
class TopicInfo:
    """One topic (channel) of a recording.

    ``msgtype`` is the ROS-style name (``sensor_msgs/msg/Image`` for ROS2,
    ``sensor_msgs/Image`` for ROS1, ``foxglove.CompressedImage`` for protobuf, the
    schema name for JSON). ``encoding`` is one of ``cdr``, ``ros1``, ``protobuf``,
    ``json``. ``definition_found`` is False when neither the recording, the stock
    typestores nor ``--msg-dir`` define the type: such a topic is listed, never
    decoded. ``definition_error`` then says why the recording's own definition did not
    parse ("" when it carries none, or it parsed).
    """

    name: str
    msgtype: str
    encoding: str
    count: int
    definition_found: bool = True
    definition_error: str = ""


@dataclass
class Message:
    """One message: raw bytes plus a decoder bound by the reader.

    ``file_order`` and ``file_position`` give its place in the files (split file and
    block, then position within the block): sorting by them restores the order in which
    the recorder wrote the messages, which ``messages()``'s log-time order hides.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    raw: bytes | memoryview
    decoder: Callable[[bytes | memoryview], Any] = field(repr=False)
    _decoded: Any = field(default=None, repr=False)
    file_order: int = field(default=0, repr=False)
    file_position: int = field(default=0, repr=False)

    def decode(self) -> Any:
        """The deserialised payload (cached)."""
        if self._decoded is None:
            self._decoded = self.decoder(self.raw)
        return self._decoded


@dataclass
class SalvageInfo:
    """What a ``salvage=True`` read recovered from a damaged recording."""

    damaged: bool = False
    detail: str = ""
    messages_recovered: int = 0
    last_good_log_time_ns: int | None = None


class Recording(Protocol):
    """An opened recording (use as a context manager)."""

    path: Path
    salvage: SalvageInfo

    def topics(self) -> dict[str, TopicInfo]:
        """All topics, by name."""
        ...

    def start_ns(self) -> int | None:
        """Log time of the first message (None when empty)."""
        ...

    def end_ns(self) -> int | None:
        """Log time of the last message (None when empty)."""
        ...

    def messages(self, topics: Collection[str] | None = None) -> Iterator[Message]:
        """Messages of ``topics`` (all when None) in log-time order (stable for ties)."""
        ...

    def close(self) -> None:
        """Release file handles."""
        ...

    def __enter__(self) -> Recording: ...

    def __exit__(self, *exc: object) -> None: ...


def capture_stamp_ns(payload: Any) -> int | None:
    """The message's own capture stamp in ns: ``header.stamp`` (ROS) or ``timestamp`` (Foxglove).

    Returns None when the message has no such stamp or it is zero.
    """
    header = _get(payload, "header")
    stamp = _get(header, "stamp") if header is not None else _get(payload, "timestamp")
    if stamp is None:
        return None
    sec = _get(stamp, "sec")
    if sec is None:
        sec = _get(stamp, "secs")
    nsec = _get(stamp, "nanosec")
    if nsec is None:
        nsec = _get(stamp, "nsec")
    if nsec is None:
        nsec = _get(stamp, "nsecs")
    if nsec is None:
        nsec = _get(stamp, "nanos")
    if sec is None:
        sec = _get(stamp, "seconds")
    if sec is None or nsec is None:
        return None
    value = int(sec) * 1_000_000_000 + int(nsec)
    return value or None


def _get(obj: Any, name: str) -> Any:
    if obj is None:
        return None
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)
