"""MCAP files: standalone (ros2, ros1, protobuf, JSON channels) and rosbag2 mcap storage.

The summary section (read with the ``mcap`` package) gives channels, schemas, counts
and the chunk index; chunks are then read one at a time and merged in log-time order.
A file without a usable summary (none written, unchunked messages, or cut off and
opened with ``salvage=True``) is scanned record by record instead, which yields the
same channels and blocks.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel as McapChannel
from mcap.records import Schema as McapSchema
from mcap.summary import Summary

from frtc_data.errors import RecordingError, TruncatedRecordingError
from frtc_data.readers.base import SalvageInfo
from frtc_data.readers.merge import FILE_ORDER_SHIFT, Block, Channel, Entry, merge_blocks

MAGIC = b"\x89MCAP0\r\n"
_U16 = struct.Struct("<H").unpack_from
_U64 = struct.Struct("<Q").unpack_from
_CHUNK_HEAD = struct.Struct("<QQQII").unpack_from
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END = 2, 3, 4, 5, 6, 15
_RUN_BYTES = 4 << 20  # unchunked messages are read in runs of about this size


class _CorruptError(Exception):
    """A record does not parse."""


_SCAN_ERRORS = (_CorruptError, McapError, struct.error, EOFError, ValueError, RuntimeError)


@dataclass
class _BlockInfo:
    """A chunk (``chunk=True``) or a run of top-level message records."""

    pos: int
    end: int
    chunk: bool
    partial: bool = False  # salvage: the file ends inside this chunk
    start_ns: int = -1
    end_ns: int = -1
    channels: set[int] | None = field(default_factory=set)

    def add(self, channel: int, log_time: int) -> None:
        """Account one message of ``channel``."""
        self.start_ns = log_time if self.start_ns < 0 else min(self.start_ns, log_time)
        self.end_ns = max(self.end_ns, log_time)
        if self.channels is not None:
            self.channels.add(channel)


def _decompress_chunk(body: bytes, *, partial: bool = False) -> bytes:
    """The records of a Chunk record body, decompressed.

    ``partial``: the body is cut off; return what decompresses of it.
    """
    _start, _end, size, _crc, comp_len = _CHUNK_HEAD(body, 0)
    compression = body[32 : 32 + comp_len]
    (rec_len,) = _U64(body, 32 + comp_len)
    records = body[40 + comp_len : 40 + comp_len + rec_len]
    if len(records) != rec_len and not partial:
        raise _CorruptError("chunk records run past the chunk")
    if compression == b"":
        return records
    if compression == b"zstd":
        if partial:
            return zstandard.ZstdDecompressor().decompressobj().decompress(records)
        return zstandard.ZstdDecompressor().decompress(records, max_output_size=size)
    if compression == b"lz4":
        if partial:
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(records))
        return bytes(lz4.frame.decompress(records))
    raise _CorruptError(f"unsupported chunk compression {compression.decode(errors='replace')!r}")


def _records(buf: bytes, *, partial: bool = False) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body end) of each record in ``buf``.

    ``partial``: ``buf`` is cut off; stop quietly at the first incomplete record.
    """
    pos, size = 0, len(buf)
    while pos + 9 <= size:
        op = buf[pos]
        (length,) = _U64(buf, pos + 1)
        end = pos + 9 + length
        if end > size:
            if partial:
                return
            raise _CorruptError("a record runs past its container")
        yield op, pos + 9, end
        pos = end


def _message_entries(
    buf: bytes, order: int, wanted: dict[int, int], *, partial: bool = False
) -> list[Entry]:
    """Sorted entries of the channels in ``wanted`` (channel id -> key) in ``buf``."""
    view = memoryview(buf)
    out: list[Entry] = []
    for op, start, end in _records(buf, partial=partial):
        if op == _OP_MESSAGE:
            key = wanted.get(_U16(buf, start)[0])
            if key is not None:
                (log_time,) = _U64(buf, start + 6)
                out.append((log_time, order, start, key, view[start + 22 : end]))
    out.sort(key=_sort_key)
    return out


def _sort_key(entry: Entry) -> tuple[int, int]:
    return entry[0], entry[2]


def _lists_channels(summary: Summary) -> bool:
    """Whether the summary has statistics and repeats every channel and schema the file uses.

    Writers may leave channels and schemas out of the summary (the C++ writer's
    ``noRepeatedChannels`` / ``noRepeatedSchemas``, offered by rosbag2's mcap storage
    options); they are then only in the data section, which is scanned instead.
    """
    stats = summary.statistics
    if stats is None:
        return False
    used = set(stats.channel_message_counts)
    for index in summary.chunk_indexes:
        used.update(index.message_index_offsets)
    schemas = {ch.schema_id for ch in summary.channels.values()} - {0}
    return (
        len(summary.channels) >= stats.channel_count
        and used <= set(summary.channels)
        and len(summary.schemas) >= stats.schema_count
        and schemas <= set(summary.schemas)
    )


class McapFile:
    """One MCAP file as a source of :mod:`frtc_data.readers.merge`."""

    def __init__(
        self,
        path: Path,
        *,
        salvage: bool = False,
        file_index: int = 0,
        decompress: Callable[[bytes | memoryview], bytes | memoryview] | None = None,
    ) -> None:
        """``decompress``: applied to every payload (rosbag2 ``compression_mode: MESSAGE``)."""
        self.path = path
        self._decompress = decompress
        self._file: BinaryIO = path.open("rb")
        self._size = path.stat().st_size
        self._order_base = file_index << FILE_ORDER_SHIFT
        self._schemas: dict[int, McapSchema] = {}
        self._channels: dict[int, McapChannel] = {}
        self._counts: dict[int, int] = {}
        self._blocks: list[_BlockInfo] = []
        self._range: tuple[int, int] | None = None
        self.profile = ""
        self.salvage = SalvageInfo()
        try:
            self._open(salvage)
        except BaseException:
            self._file.close()
            raise
        self._by_id = {cid: self._channel(ch) for cid, ch in sorted(self._channels.items())}
        self.channels = list(self._by_id.values())

    def _read(self, pos: int, size: int) -> bytes:
        self._file.seek(pos)
        return self._file.read(size)

    def _open(self, salvage: bool) -> None:
        if self._read(0, len(MAGIC)) != MAGIC:
            raise RecordingError(f"{self.path} is not an MCAP file (bad magic)")
        self.profile = self._profile()
        if self._size < 2 * len(MAGIC) or self._read(self._size - 8, 8) != MAGIC:
            if not salvage:
                raise TruncatedRecordingError(
                    f"{self.path} is cut off (no MCAP footer at its end); pass --salvage "
                    "to read the messages before the cut"
                )
            self._scan(damaged="it is cut off (no MCAP footer)")
            return
        try:
            self._file.seek(0)
            summary = SeekingReader(self._file).get_summary()
        except (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError) as err:
            if not salvage:
                raise RecordingError(f"{self.path} has a corrupt MCAP summary ({err})") from err
            self._scan(damaged=f"its summary is unreadable ({err})")
            return
        if summary is None or not summary.chunk_indexes or not _lists_channels(summary):
            self._scan(damaged="")
        else:
            self._use_summary(summary)

    def _profile(self) -> str:
        try:
            head = self._read(8, 9)
            (length,) = _U64(head, 1)
            body = self._read(17, min(length, 1 << 16))
            (size,) = struct.unpack_from("<I", body, 0)
            return body[4 : 4 + size].decode()
        except (struct.error, UnicodeDecodeError):
            return ""

    def _use_summary(self, summary: Summary) -> None:
        stats = summary.statistics
        assert stats is not None
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        self._counts = dict(stats.channel_message_counts)
        if stats.message_count:
            self._range = (stats.message_start_time, stats.message_end_time)
        for index in summary.chunk_indexes:
            channels = set(index.message_index_offsets) or None
            info = _BlockInfo(index.chunk_start_offset, 0, True, channels=channels)
            info.start_ns, info.end_ns = index.message_start_time, index.message_end_time
            self._blocks.append(info)

    # -- scanning (no summary, unchunked, or salvage) -----------------------------

    def _scan(self, damaged: str) -> None:
        pos, stop = len(MAGIC), ""
        run: _BlockInfo | None = None
        while pos + 9 <= self._size:
            head = self._read(pos, 9)
            op, (length,) = head[0], _U64(head, 1)
            end = pos + 9 + length
            if op in (_OP_FOOTER, _OP_DATA_END):
                break
            if end > self._size:
                stop = f"the file ends inside the record at byte {pos}"
                if op == _OP_CHUNK:
                    self._scan_partial_chunk(pos)
                break
            try:
                body = self._read(pos + 9, length)
                if op == _OP_MESSAGE:
                    if run is None or end - run.pos > _RUN_BYTES:
                        run = _BlockInfo(pos, end, False)
                        self._blocks.append(run)
                    run.end = end
                    self._count(run, body, 0)
                    pos = end
                    continue
                run = None
                if op == _OP_CHUNK:
                    block = _BlockInfo(pos, end, True)
                    self._scan_records(block, _decompress_chunk(body))
                    self._blocks.append(block)
                else:
                    self._define(op, body)
            except _SCAN_ERRORS as err:
                stop = f"the record at byte {pos} is unreadable ({err})"
                break
            pos = end
        self._blocks = [b for b in self._blocks if b.start_ns >= 0]
        starts = [b.start_ns for b in self._blocks]
        if starts:
            self._range = (min(starts), max(b.end_ns for b in self._blocks))
        if damaged or stop:
            total = sum(self._counts.values())
            self.salvage = SalvageInfo(
                damaged=True,
                detail=f"{self.path.name}: {damaged or 'damaged'}; "
                f"{stop or 'scanned to the end'}; recovered {total} messages",
                messages_recovered=total,
                last_good_log_time_ns=self._range[1] if self._range else None,
            )

    def _scan_partial_chunk(self, pos: int) -> None:
        """Salvage the complete messages at the start of a chunk the file cuts."""
        try:
            body = self._read(pos + 9, self._size - pos - 9)
            block = _BlockInfo(pos, self._size, True, partial=True)
            self._scan_records(block, _decompress_chunk(body, partial=True), partial=True)
        except _SCAN_ERRORS:
            return
        self._blocks.append(block)

    def _scan_records(self, block: _BlockInfo, buf: bytes, *, partial: bool = False) -> None:
        for op, start, end in _records(buf, partial=partial):
            if op == _OP_MESSAGE:
                self._count(block, buf, start)
            else:
                self._define(op, buf[start:end])

    def _count(self, block: _BlockInfo, buf: bytes, start: int) -> None:
        (channel,) = _U16(buf, start)
        (log_time,) = _U64(buf, start + 6)
        block.add(channel, log_time)
        self._counts[channel] = self._counts.get(channel, 0) + 1

    def _define(self, op: int, body: bytes) -> None:
        if op == _OP_SCHEMA:
            schema = McapSchema.read(ReadDataStream(BytesIO(body)))
            self._schemas.setdefault(schema.id, schema)
        elif op == _OP_CHANNEL:
            channel = McapChannel.read(ReadDataStream(BytesIO(body)))
            self._channels.setdefault(channel.id, channel)

    # -- reading ---------------------------------------------------------------------

    def _channel(self, channel: McapChannel) -> Channel:
        schema = self._schemas.get(channel.schema_id)
        return Channel(
            topic=channel.topic,
            msgtype=schema.name if schema else "",
            encoding=channel.message_encoding,
            schema_encoding=schema.encoding if schema else "",
            schema=bytes(schema.data) if schema else b"",
            count=self._counts.get(channel.id, 0),
        )

    def start_ns(self) -> int | None:
        """Log time of the first message."""
        return self._range[0] if self._range else None

    def end_ns(self) -> int | None:
        """Log time of the last message."""
        return self._range[1] if self._range else None

    def entries(self, keys: frozenset[int]) -> Iterator[Entry]:
        """Entries of channel ``keys`` in log-time order, block by block."""
        key_of = {cid: ch.key for cid, ch in self._by_id.items()}
        wanted = {cid: key for cid, key in key_of.items() if key in keys}
        blocks = [
            Block(
                start_ns=info.start_ns,
                order=self._order_base | info.pos,
                keys=None
                if info.channels is None
                else frozenset(key_of[c] for c in info.channels if c in key_of),
                load=functools.partial(self._load, info, wanted),
            )
            for info in self._blocks
        ]
        merged = merge_blocks(blocks, keys)
        unpack = self._decompress
        if unpack is None:
            return merged
        return ((t, o, p, k, unpack(raw)) for t, o, p, k, raw in merged)

    def _load(self, info: _BlockInfo, wanted: dict[int, int], _keys: frozenset[int]) -> list[Entry]:
        order = self._order_base | info.pos
        try:
            if not info.chunk:
                return _message_entries(self._read(info.pos, info.end - info.pos), order, wanted)
            head = self._read(info.pos, 9)
            (length,) = _U64(head, 1)
            if head[0] != _OP_CHUNK:
                raise _CorruptError(f"no chunk at byte {info.pos}")
            body = self._read(info.pos + 9, length)
            if len(body) != length and not info.partial:
                raise _CorruptError("the file ends inside the chunk")
            records = _decompress_chunk(body, partial=info.partial)
            return _message_entries(records, order, wanted, partial=info.partial)
        except (_CorruptError, struct.error, zstandard.ZstdError, RuntimeError, ValueError) as err:
            raise RecordingError(
                f"{self.path} is corrupt: the chunk at byte {info.pos} is unreadable ({err})"
            ) from err

    def close(self) -> None:
        """Close the file."""
        self._file.close()
