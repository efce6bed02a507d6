"""What every container reader shares: channels, time-ordered block merging, the Recording.

A container is read through one or more *sources* (a ROS1 bag, one MCAP file, one
rosbag2 storage file). A source lists its channels and yields *entries*
``(log_time_ns, order, position, key, raw)`` in log-time order; ``(order, position)``
is the entry's place in the files, so equal log times keep file order (a stable sort).
Sources that store messages in blocks (ROS1 chunks, MCAP chunks) load a block only
when the merge reaches its start time, so memory holds the blocks that overlap in
time, never the whole recording.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from frtc_data.errors import FrtcUserError, did_you_mean
from frtc_data.readers.base import Message, SalvageInfo, TopicInfo
from frtc_data.readers.payloads import json_decoder, protobuf_decoder
from frtc_data.readers.types import ROS_ENCODINGS, Decoder, TypeResolver, missing_decoder

Entry = tuple[int, int, int, int, bytes | memoryview]
"""``(log_time_ns, order, position, channel key, raw payload)``."""

FILE_ORDER_SHIFT = 40
"""``order = file_index << FILE_ORDER_SHIFT | byte offset`` keeps split files in order."""


@dataclass
class Channel:
    """One channel (ROS1 connection, MCAP channel, rosbag2 topic row) of a source.

    ``schema`` is the definition the recording carries (text or protobuf descriptor
    bytes; empty when none) in ``schema_encoding`` (``ros1msg``, ``ros2msg``,
    ``ros2idl``, ``protobuf``, ``jsonschema`` or ``""``). ``key`` is assigned by the
    recording and is unique across its sources.
    """

    topic: str
    msgtype: str
    encoding: str
    schema_encoding: str = ""
    schema: bytes = b""
    count: int = 0
    key: int = -1
    digest: str = ""  # ROS1 md5sum of the definition, when the container gives one


@dataclass(frozen=True)
class Block:
    """Messages read in one go (a chunk). ``load(keys)`` returns the block's entries of
    the channel ``keys``, sorted; ``keys`` of the block is None when unknown."""

    start_ns: int
    order: int
    keys: frozenset[int] | None
    load: Callable[[frozenset[int]], list[Entry]]


def merge_blocks(blocks: Iterable[Block], keys: frozenset[int]) -> Iterator[Entry]:
    """Entries of ``keys`` from ``blocks`` in (log time, file order); loads lazily."""
    pending = sorted(
        (b for b in blocks if b.keys is None or not b.keys.isdisjoint(keys)),
        key=lambda b: (b.start_ns, b.order),
    )
    heap: list[Entry] = []
    index, count = 0, len(pending)
    while index < count or heap:
        if not heap:
            entries = pending[index].load(keys)
            index += 1
            next_start = pending[index].start_ns if index < count else None
            if entries and (next_start is None or entries[-1][0] < next_start):
                yield from entries  # no later block overlaps: skip the heap
                continue
            heap = entries  # sorted lists are valid heaps
            continue
        while index < count and pending[index].start_ns <= heap[0][0]:
            for entry in pending[index].load(keys):
                heapq.heappush(heap, entry)
            index += 1
        yield heapq.heappop(heap)


class Source(Protocol):
    """One file (or bag) of a recording."""

    channels: list[Channel]
    salvage: SalvageInfo

    def start_ns(self) -> int | None: ...

    def end_ns(self) -> int | None: ...

    def entries(self, keys: frozenset[int]) -> Iterator[Entry]: ...

    def close(self) -> None: ...


@dataclass
class _Route:
    topic: str
    msgtype: str
    decoder: Decoder
    found: bool
    parse_error: str = ""


class MergedRecording:
    """A :class:`~frtc_data.readers.base.Recording` over one or more sources."""

    def __init__(
        self,
        path: Path,
        container: str,
        sources: Sequence[Source],
        msg_dirs: Iterable[str | Path] = (),
        *,
        detail: str = "",
        cleanup: Callable[[], None] | None = None,
    ) -> None:
        self.path = path
        self.container = container
        self.detail = detail
        self._sources = list(sources)
        self._cleanup = cleanup
        channels = [ch for src in self._sources for ch in src.channels]
        for key, channel in enumerate(channels):
            channel.key = key
        self._routes = _routes(channels, TypeResolver(msg_dirs))
        self._channels = channels
        self.salvage = self._combined_salvage()

    def topics(self) -> dict[str, TopicInfo]:
        """All topics, by name (a topic split over files or connections is one entry)."""
        found: dict[str, TopicInfo] = {}
        for channel in self._channels:
            route = self._routes[channel.key]
            have = found.get(channel.topic)
            if have is None:
                found[channel.topic] = TopicInfo(
                    channel.topic,
                    route.msgtype,
                    channel.encoding,
                    channel.count,
                    route.found,
                    route.parse_error,
                )
            else:
                found[channel.topic] = TopicInfo(
                    have.name,
                    have.msgtype,
                    have.encoding,
                    have.count + channel.count,
                    have.definition_found and route.found,
                    have.definition_error or route.parse_error,
                )
        return dict(sorted(found.items()))

    def start_ns(self) -> int | None:
        """Log time of the first message (None when empty)."""
        starts = [t for s in self._sources if (t := s.start_ns()) is not None]
        return min(starts) if starts else None

    def end_ns(self) -> int | None:
        """Log time of the last message (None when empty)."""
        ends = [t for s in self._sources if (t := s.end_ns()) is not None]
        return max(ends) if ends else None

    def messages(self, topics: Collection[str] | None = None) -> Iterator[Message]:
        """Messages of ``topics`` (all when None) in log-time order, stable for ties.

        An unknown topic raises at once (with the closest names), before any reading.
        """
        keys = self._keys(topics)
        return self._stream(keys, everything=topics is None)

    def _stream(self, keys: frozenset[int], *, everything: bool) -> Iterator[Message]:
        streams = [s.entries(keys) for s in self._sources]
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams)
        routes = self._routes
        yielded = 0
        for log_time, order, pos, key, raw in merged:
            route = routes[key]
            yield Message(
                route.topic, route.msgtype, log_time, raw, route.decoder, None, order, pos
            )
            yielded += 1
        self.salvage = self._combined_salvage()
        if self.salvage.damaged and everything:
            self.salvage.messages_recovered = yielded

    def _combined_salvage(self) -> SalvageInfo:
        """One :class:`SalvageInfo` over all sources (counts cover the intact files too)."""
        parts = [s.salvage for s in self._sources]
        if not any(p.damaged for p in parts):
            return SalvageInfo()
        return SalvageInfo(
            damaged=True,
            detail="; ".join(p.detail for p in parts if p.detail),
            messages_recovered=sum(ch.count for ch in self._channels),
            last_good_log_time_ns=self.end_ns(),
        )

    def _keys(self, topics: Collection[str] | None) -> frozenset[int]:
        if topics is None:
            return frozenset(ch.key for ch in self._channels)
        names = {ch.topic for ch in self._channels}
        for topic in topics:
            if topic not in names:
                raise FrtcUserError(
                    f"topic {topic} is not in {self.path}{did_you_mean(topic, names)}"
                )
        wanted = set(topics)
        return frozenset(ch.key for ch in self._channels if ch.topic in wanted)

    def close(self) -> None:
        """Release file handles (and temporary files)."""
        for source in self._sources:
            source.close()
        self._sources = []
        if self._cleanup is not None:
            self._cleanup()
            self._cleanup = None

    def __enter__(self) -> MergedRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _routes(channels: list[Channel], resolver: TypeResolver) -> list[_Route]:
    for channel in channels:
        if channel.encoding in ROS_ENCODINGS:
            text = channel.schema.decode("utf-8", errors="replace")
            resolver.add(
                channel.encoding, channel.msgtype, channel.schema_encoding, text, channel.digest
            )
    return [_route(channel, resolver) for channel in channels]


def _route(channel: Channel, resolver: TypeResolver) -> _Route:
    topic, msgtype, encoding = channel.topic, channel.msgtype, channel.encoding
    decoder: Decoder | None
    if encoding in ROS_ENCODINGS:
        if not msgtype:  # an MCAP channel with schema id 0: no type name to look up
            why = (
                f"its channel has no schema, so the type of its {encoding} messages is unknown "
                "(--msg-dir cannot help); record the topic with its message definition"
            )
            return _Route(topic, msgtype, missing_decoder(msgtype, topic, why), False)
        if resolver.has_definition(encoding, msgtype):
            return _Route(topic, msgtype, resolver.decoder(encoding, msgtype, topic), True)
        why = resolver.parse_error(encoding, msgtype)
        return _Route(topic, msgtype, missing_decoder(msgtype, topic, parse_error=why), False, why)
    if encoding == "protobuf":
        decoder = protobuf_decoder(topic, msgtype, channel.schema)
        if decoder is None:
            why = "its protobuf schema is missing or unreadable in the recording"
            return _Route(topic, msgtype, missing_decoder(msgtype, topic, why), False)
        return _Route(topic, msgtype, decoder, True)
    if encoding == "json":
        text = channel.schema.decode("utf-8", errors="replace")
        return _Route(topic, msgtype, json_decoder(topic, msgtype, text), True)
    why = f"message encoding {encoding!r} is not supported (cdr, ros1, protobuf, json are)"
    return _Route(topic, msgtype, missing_decoder(msgtype, topic, why), False)
