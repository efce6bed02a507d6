"""Containers: where serialised messages go (rosbag1 file, rosbag2 folder, MCAP file).

Each container registers one channel per topic and streams messages to disk as they
come (rosbags and mcap both write chunk by chunk; nothing holds the whole recording).
"""

from __future__ import annotations

import errno
import os
import sqlite3
from pathlib import Path
from typing import Any, BinaryIO, Literal, Protocol

from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer

from frtc_data.errors import one_line
from frtc_data.recording.codec import TopicCodec
from frtc_data.recording.rostypes import RosTypes

ROSBAG2_VERSION: Literal[9] = (
    9  # rosbag2 metadata version written (Jazzy and later read it; rosbags reads it)
)


class Container(Protocol):
    """A recording file or folder being written."""

    def add_channel(self, topic: str, msgtype: str, codec: TopicCodec) -> Any:
        """Register ``topic``; the returned handle is passed to :meth:`write`."""
        ...

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialised message."""
        ...

    def close(self) -> None:
        """Write indexes/summary and close the file(s)."""
        ...

    def abort(self) -> None:
        """Close the file(s) without finishing them."""
        ...


class Rosbag1Container:
    """A ROS 1 bag (v2.0) through rosbags' writer; ``compression`` None, lz4 or bz2.

    ``chunk_size`` None keeps rosbags' 1 MiB chunks.
    """

    def __init__(
        self, path: Path, types: RosTypes, compression: str | None, chunk_size: int | None
    ) -> None:
        self.types = types
        self.writer = Bag1Writer(path)
        if chunk_size is not None:
            self.writer.chunk_threshold = chunk_size  # bytes of a chunk before it is written
        if compression is not None:
            self.writer.set_compression(Bag1Writer.CompressionFormat[compression.upper()])
        self.writer.open()

    def add_channel(self, topic: str, msgtype: str, codec: TopicCodec) -> Any:
        del codec  # rosbags derives the definition (and md5/RIHS01 hash) from the typestore
        return self.writer.add_connection(topic, msgtype, typestore=self.types.store)

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        self.writer.write(handle, log_time_ns, data)

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        self.writer.abort()


class Rosbag2Container:
    """A rosbag2 folder (metadata.yaml + one storage file) through rosbags' writer."""

    def __init__(self, path: Path, types: RosTypes, storage: str) -> None:
        self.types = types
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.writer = Bag2Writer(path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self.writer.open()

    def add_channel(self, topic: str, msgtype: str, codec: TopicCodec) -> Any:
        del codec  # rosbags derives the definition (and md5/RIHS01 hash) from the typestore
        return self.writer.add_connection(topic, msgtype, typestore=self.types.store)

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        try:
            self.writer.write(handle, log_time_ns, data)
        except sqlite3.Error as err:
            raise _storage_error(err) from err

    def close(self) -> None:
        try:
            self.writer.close()
        except sqlite3.Error as err:
            raise _storage_error(err) from err

    def abort(self) -> None:
        self.writer.abort()


def _storage_error(err: sqlite3.Error) -> Exception:
    """A full disk (ENOSPC) or a failed write (EIO: a file-size limit is one) as sqlite3
    reports them, as the OSError every other container raises; other sqlite3 errors as
    they are."""
    code = int(getattr(err, "sqlite_errorcode", -1)) & 0xFF  # the primary result code
    if code == sqlite3.SQLITE_FULL:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if code == sqlite3.SQLITE_IOERR:
        return OSError(errno.EIO, f"{os.strerror(errno.EIO)} ({one_line(err)})")
    return err


_MCAP_COMPRESSION = {
    None: CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}


class McapContainer:
    """A standalone MCAP file (chunked, indexed, with summary) through the mcap writer."""

    def __init__(self, path: Path, profile: str, compression: str | None, chunk_size: int) -> None:
        self.stream: BinaryIO = path.open("xb")
        self.writer = McapFileWriter(
            self.stream, chunk_size=chunk_size, compression=_MCAP_COMPRESSION[compression]
        )
        self.writer.start(profile=profile, library="frtc")
        self.schemas: dict[tuple[str, str, bytes], int] = {}

    def add_channel(self, topic: str, msgtype: str, codec: TopicCodec) -> Any:
        del msgtype  # the codec's schema names the type
        key = (codec.schema_name, codec.schema_encoding, codec.schema_data)
        schema_id = self.schemas.get(key)
        if schema_id is None:
            schema_id = self.writer.register_schema(*key)
            self.schemas[key] = schema_id
        return self.writer.register_channel(topic, codec.message_encoding, schema_id)

    def write(self, handle: Any, log_time_ns: int, data: bytes | memoryview) -> None:
        self.writer.add_message(handle, log_time_ns, data, log_time_ns)  # type: ignore[arg-type]

    def close(self) -> None:
        self.writer.finish()
        self.stream.close()

    def abort(self) -> None:
        self.stream.close()
