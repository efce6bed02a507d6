"""ROS1 bags (format 2.0): plain, LZ4 and BZ2 chunks, chunks in any time order.

The container is parsed here (records, chunk index) so that messages stream chunk by
chunk in log-time order without a per-message index in memory, and so that a bag
whose index is missing or cut off can be salvaged by scanning its chunks. Payloads
are ROS1-serialised and decode through rosbags (see :mod:`frtc_data.readers.types`).
"""

from __future__ import annotations

import bz2
import functools
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import lz4.frame

from frtc_data.errors import RecordingError, TruncatedRecordingError
from frtc_data.readers.base import SalvageInfo
from frtc_data.readers.merge import FILE_ORDER_SHIFT, Block, Channel, Entry, merge_blocks

MAGIC = b"#ROSBAG V2.0\n"
_U32 = struct.Struct("<I").unpack_from
_U64 = struct.Struct("<Q").unpack_from
_TIME = struct.Struct("<II").unpack_from
_OP_MSG, _OP_BAG_HEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNK_INFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7


class _ShortReadError(Exception):
    """The file ends inside a record."""


class _CorruptError(Exception):
    """A record does not parse."""


_RECORD_ERRORS = (_CorruptError, KeyError, struct.error, OSError, RuntimeError, ValueError)


@dataclass
class _ChunkInfo:
    pos: int
    start_ns: int
    end_ns: int
    counts: dict[int, int]
    partial: bool = False  # salvage: the file ends inside this chunk


def _fields(buf: bytes, start: int, end: int) -> dict[bytes, bytes]:
    """Parse ``len name=value`` header fields of ``buf[start:end]``."""
    out: dict[bytes, bytes] = {}
    pos = start
    while pos < end:
        if pos + 4 > end:
            raise _CorruptError("header field length runs past the header")
        (size,) = _U32(buf, pos)
        pos += 4
        name, sep, value = buf[pos : pos + size].partition(b"=")
        if not sep or pos + size > end:
            raise _CorruptError("header field does not parse")
        out[name] = value
        pos += size
    return out


def _op(fields: dict[bytes, bytes]) -> int:
    op = fields.get(b"op")
    if not op:
        raise _CorruptError("record without op")
    return op[0]


def _time_ns(value: bytes) -> int:
    sec, nsec = _TIME(value, 0)
    return int(sec) * 1_000_000_000 + int(nsec)


def _decompress(compression: bytes, data: bytes, *, partial: bool = False) -> bytes:
    """Chunk records; ``partial``: ``data`` is cut off, return what decompresses of it."""
    if compression == b"none":
        return data
    if compression == b"lz4":
        if partial:
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
        return bytes(lz4.frame.decompress(data))
    if compression == b"bz2":
        return bz2.BZ2Decompressor().decompress(data) if partial else bz2.decompress(data)
    raise _CorruptError(f"unsupported chunk compression {compression.decode(errors='replace')!r}")


class Ros1Bag:
    """A ROS1 bag as a source of :mod:`frtc_data.readers.merge`."""

    def __init__(self, path: Path, *, salvage: bool = False, file_index: int = 0) -> None:
        self.path = path
        self._file: BinaryIO = path.open("rb")
        self._size = path.stat().st_size
        self._order_base = file_index << FILE_ORDER_SHIFT
        self._conn_channels: dict[int, Channel] = {}
        self._chunks: list[_ChunkInfo] = []
        self.salvage = SalvageInfo()
        self.channels: list[Channel] = []
        try:
            self._open(salvage)
        except BaseException:
            self._file.close()
            raise
        counts: dict[int, int] = {}
        for chunk in self._chunks:
            for conn, count in chunk.counts.items():
                counts[conn] = counts.get(conn, 0) + count
        for conn, channel in self._conn_channels.items():
            channel.count = counts.get(conn, 0)
        self.channels = list(self._conn_channels.values())

    # -- opening -------------------------------------------------------------------

    def _read(self, pos: int, size: int) -> bytes:
        self._file.seek(pos)
        data = self._file.read(size)
        if len(data) != size:
            raise _ShortReadError(pos)
        return data

    def _record(self, pos: int) -> tuple[dict[bytes, bytes], int, int]:
        """The record at ``pos``: (header fields, data position, data length)."""
        (hlen,) = _U32(self._read(pos, 4), 0)
        if hlen > self._size:
            raise _CorruptError(f"record header at byte {pos} claims {hlen} bytes")
        head = self._read(pos + 4, hlen + 4)
        fields = _fields(head, 0, hlen)
        (dlen,) = _U32(head, hlen)
        return fields, pos + 8 + hlen, dlen

    def _open(self, salvage: bool) -> None:
        if self._read(0, len(MAGIC)) != MAGIC:
            raise RecordingError(f"{self.path} is not a ROS1 bag of format 2.0")
        try:
            fields, data_pos, dlen = self._record(len(MAGIC))
            if _op(fields) != _OP_BAG_HEADER:
                raise _CorruptError("first record is not the bag header")
            index_pos = _U64(fields[b"index_pos"], 0)[0]
            conn_count = _U32(fields[b"conn_count"], 0)[0]
            chunk_count = _U32(fields[b"chunk_count"], 0)[0]
        except (_ShortReadError, _CorruptError, KeyError, struct.error) as err:
            raise RecordingError(f"{self.path} has a damaged bag header ({err})") from err
        first_record = data_pos + dlen
        problem = ""
        if index_pos == 0:
            problem = "has no index (the recorder did not close it)"
        elif index_pos > self._size:
            problem = f"is cut off: its index should start at byte {index_pos} of {self._size}"
        else:
            try:
                self._read_index(index_pos, conn_count, chunk_count)
            except _ShortReadError:
                problem = f"is cut off inside its index ({self._size} bytes)"
            except (_CorruptError, KeyError, struct.error) as err:
                raise RecordingError(f"{self.path} has a corrupt index ({err})") from err
        if not problem:
            return
        if not salvage:
            raise TruncatedRecordingError(
                f"{self.path} {problem}; pass --salvage to read the messages it holds"
            )
        self._conn_channels, self._chunks = {}, []
        self._scan(first_record, problem)

    def _read_index(self, pos: int, conn_count: int, chunk_count: int) -> None:
        for _ in range(conn_count):
            fields, data_pos, dlen = self._record(pos)
            if _op(fields) != _OP_CONNECTION:
                raise _CorruptError(f"expected a connection record at byte {pos}")
            self._add_connection(fields, self._read(data_pos, dlen))
            pos = data_pos + dlen
        for _ in range(chunk_count):
            fields, data_pos, dlen = self._record(pos)
            if _op(fields) != _OP_CHUNK_INFO:
                raise _CorruptError(f"expected a chunk info record at byte {pos}")
            data = self._read(data_pos, dlen)
            counts = {_U32(data, i)[0]: _U32(data, i + 4)[0] for i in range(0, dlen - 7, 8)}
            chunk_pos = _U64(fields[b"chunk_pos"], 0)[0]
            if chunk_pos >= self._size:
                raise _ShortReadError(chunk_pos)
            start, end = _time_ns(fields[b"start_time"]), _time_ns(fields[b"end_time"])
            self._chunks.append(_ChunkInfo(chunk_pos, start, end, counts))
            pos = data_pos + dlen

    def _add_connection(self, fields: dict[bytes, bytes], data: bytes) -> None:
        conn = _U32(fields[b"conn"], 0)[0]
        if conn in self._conn_channels:
            return
        info = _fields(data, 0, len(data))
        topic = (info.get(b"topic") or fields.get(b"topic", b"")).decode()
        self._conn_channels[conn] = Channel(
            topic=topic,
            msgtype=info.get(b"type", b"").decode(),
            encoding="ros1",
            schema_encoding="ros1msg",
            schema=info.get(b"message_definition", b""),
            digest=info.get(b"md5sum", b"").decode(errors="replace"),
        )

    def _scan(self, pos: int, problem: str) -> None:
        """Salvage: walk the records from ``pos``, keeping every chunk that reads."""
        stop = ""
        while pos < self._size and not stop:
            try:
                fields, data_pos, dlen = self._record(pos)
                op = _op(fields)
                still_open = op == _OP_CHUNK and _open_chunk(fields, dlen, data_pos, self._size)
                cut = still_open or data_pos + dlen > self._size
                if op == _OP_CHUNK:
                    size = self._size - data_pos if cut else dlen
                    raw = self._read(data_pos, size)
                    data = _decompress(fields.get(b"compression", b""), raw, partial=cut)
                    self._chunks.append(self._scan_chunk(pos, data, partial=cut))
                elif op == _OP_CONNECTION and not cut:
                    self._add_connection(fields, self._read(data_pos, dlen))
                if still_open:
                    stop = f"the chunk at byte {pos} was still being written (read to the end)"
                elif cut:
                    raise _ShortReadError(pos)
                pos = data_pos + dlen
            except _ShortReadError:
                stop = f"the file ends inside the record at byte {pos}"
            except _RECORD_ERRORS as err:
                stop = f"the record at byte {pos} is unreadable ({err})"
        total = sum(sum(c.counts.values()) for c in self._chunks)
        ends = [c.end_ns for c in self._chunks if c.counts]
        self.salvage = SalvageInfo(
            damaged=True,
            detail=f"{self.path.name} {problem}; {stop or 'scanned to the end'}; "
            f"recovered {total} messages",
            messages_recovered=total,
            last_good_log_time_ns=max(ends) if ends else None,
        )

    def _scan_chunk(self, pos: int, data: bytes, *, partial: bool) -> _ChunkInfo:
        counts: dict[int, int] = {}
        start, end = -1, -1
        for op, fields, data_pos, dlen in _records(data, partial=partial):
            if op == _OP_MSG:
                conn = _U32(fields[b"conn"], 0)[0]
                counts[conn] = counts.get(conn, 0) + 1
                t = _time_ns(fields[b"time"])
                start = t if start < 0 else min(start, t)
                end = max(end, t)
            elif op == _OP_CONNECTION:
                self._add_connection(fields, data[data_pos : data_pos + dlen])
        return _ChunkInfo(pos, max(start, 0), max(end, 0), counts, partial)

    def describe(self) -> str:
        """One line for ``inspect``: chunk count, compression, whether chunks are unsorted."""
        if not self._chunks:
            return "no chunks"
        try:
            fields, _, _ = self._record(self._chunks[0].pos)
            compression = fields.get(b"compression", b"?").decode(errors="replace")
        except (_ShortReadError, *_RECORD_ERRORS):
            compression = "?"
        starts = [c.start_ns for c in self._chunks]
        order = ", chunks out of time order" if starts != sorted(starts) else ""
        return f"{len(self._chunks)} chunks, {compression}{order}"

    # -- reading -------------------------------------------------------------------

    def start_ns(self) -> int | None:
        """Log time of the first message."""
        starts = [c.start_ns for c in self._chunks if c.counts]
        return min(starts) if starts else None

    def end_ns(self) -> int | None:
        """Log time of the last message."""
        ends = [c.end_ns for c in self._chunks if c.counts]
        return max(ends) if ends else None

    def entries(self, keys: frozenset[int]) -> Iterator[Entry]:
        """Entries of channel ``keys`` in log-time order, chunk by chunk."""
        key_of = {conn: ch.key for conn, ch in self._conn_channels.items()}
        blocks = [
            Block(
                start_ns=chunk.start_ns,
                order=self._order_base | chunk.pos,
                keys=frozenset(key_of[c] for c in chunk.counts if c in key_of),
                load=functools.partial(self._load, chunk, key_of),
            )
            for chunk in self._chunks
            if chunk.counts
        ]
        return merge_blocks(blocks, keys)

    def _load(self, chunk: _ChunkInfo, key_of: dict[int, int], keys: frozenset[int]) -> list[Entry]:
        pos = chunk.pos
        try:
            fields, data_pos, dlen = self._record(pos)
            if _op(fields) != _OP_CHUNK:
                raise _CorruptError(f"no chunk at byte {pos}")
            size = self._size - data_pos if chunk.partial else dlen
            raw = self._read(data_pos, size)
            data = _decompress(fields.get(b"compression", b""), raw, partial=chunk.partial)
            wanted = {conn: key for conn, key in key_of.items() if key in keys}
            return _chunk_entries(data, self._order_base | pos, wanted, partial=chunk.partial)
        except (_ShortReadError, *_RECORD_ERRORS) as err:
            raise RecordingError(
                f"{self.path} is corrupt: the chunk at byte {pos} is unreadable ({err})"
            ) from err

    def close(self) -> None:
        """Close the file."""
        self._file.close()


def _open_chunk(fields: dict[bytes, bytes], dlen: int, data_pos: int, file_size: int) -> bool:
    """A chunk that ``rosbag record`` had begun but not closed (a ``.bag.active`` killed
    mid-chunk): its header still holds the placeholder sizes 0, and its records follow it
    to the end of the file."""
    size = fields.get(b"size", b"")
    return dlen == 0 and len(size) == 4 and _U32(size, 0)[0] == 0 and data_pos < file_size


def _records(
    data: bytes, *, partial: bool = False
) -> Iterator[tuple[int, dict[bytes, bytes], int, int]]:
    """Records inside a decompressed chunk: (op, header fields, data pos, data length).

    ``partial``: the chunk is cut off; stop quietly at the first incomplete or unreadable
    record (a killed recorder's file may end in a torn record or zero bytes).
    """
    pos, size = 0, len(data)
    while pos + 4 <= size:
        (hlen,) = _U32(data, pos)
        hend = pos + 4 + hlen
        dlen = _U32(data, hend)[0] if hend + 4 <= size else size
        if hend + 4 + dlen > size:
            if partial:
                return
            raise _CorruptError("a record runs past the end of its chunk")
        try:
            fields = _fields(data, pos + 4, hend)
            op = _op(fields)
        except _CorruptError:
            if partial:
                return
            raise
        yield op, fields, hend + 4, dlen
        pos = hend + 4 + dlen


def _chunk_entries(
    data: bytes, order: int, wanted: dict[int, int], *, partial: bool = False
) -> list[Entry]:
    """Sorted entries of the connections in ``wanted`` (conn id -> channel key)."""
    view = memoryview(data)
    out: list[Entry] = []
    for op, fields, data_pos, dlen in _records(data, partial=partial):
        if op != _OP_MSG:
            continue
        key = wanted.get(_U32(fields[b"conn"], 0)[0])
        if key is not None:
            t = _time_ns(fields[b"time"])
            out.append((t, order, data_pos, key, view[data_pos : data_pos + dlen]))
    out.sort(key=_sort_key)
    return out


def _sort_key(entry: Entry) -> tuple[int, int]:
    return entry[0], entry[2]
