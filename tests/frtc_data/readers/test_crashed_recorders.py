"""Recordings whose recorder was killed before closing them: a ROS1 ``.bag.active`` with its
last chunk still open, and compressed rosbag2 folders that never got their ``metadata.yaml``.

The files are written with rosbags' own writers, then put in the state the ROS recorders
leave behind (``rosbag record``'s placeholder chunk sizes; a bag folder without metadata).
"""

from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from frtc_data.errors import RecordingError, TruncatedRecordingError
from frtc_data.readers.open import open_recording
from tests.fixtures.ros_messages import JOINTS, NS, joint_state

T0 = 1_700_000_000 * NS
COUNT = 100
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)


def _fields(buf: bytes) -> dict[bytes, bytes]:
    out, pos = {}, 0
    while pos < len(buf):
        (size,) = struct.unpack_from("<I", buf, pos)
        name, _, value = buf[pos + 4 : pos + 4 + size].partition(b"=")
        out[name] = value
        pos += 4 + size
    return out


def _header(fields: dict[bytes, bytes]) -> bytes:
    items = [k + b"=" + v for k, v in fields.items()]
    packed = b"".join(struct.pack("<I", len(item)) + item for item in items)
    return struct.pack("<I", len(packed)) + packed


def _top_records(buf: bytes) -> list[tuple[int, dict[bytes, bytes], int, int]]:
    """Top-level records of a bag: (position, header fields, data position, data length)."""
    out, pos = [], 13  # after "#ROSBAG V2.0\n"
    while pos < len(buf):
        (hlen,) = struct.unpack_from("<I", buf, pos)
        (dlen,) = struct.unpack_from("<I", buf, pos + 4 + hlen)
        out.append((pos, _fields(buf[pos + 4 : pos + 4 + hlen]), pos + 8 + hlen, dlen))
        pos += 8 + hlen + dlen
    return out


def bag_active(bag: Path, target: Path) -> Path:
    """``bag`` as ``rosbag record`` leaves it when killed in its last chunk: the bag header's
    ``index_pos`` still 0, no index, and the open chunk's header with the placeholder sizes 0
    that ``stopWritingChunk`` would have overwritten, its records following to the end."""
    buf = bag.read_bytes()
    records = _top_records(buf)
    pos, head, _, _ = records[0]
    index_pos = struct.unpack("<Q", head[b"index_pos"])[0]
    head = {**head, b"index_pos": bytes(8), b"conn_count": bytes(4), b"chunk_count": bytes(4)}
    chunks = [r for r in records if r[1][b"op"] == b"\x05" and r[0] < index_pos]
    last, fields, data_pos, dlen = chunks[-1]
    open_chunk = _header({**fields, b"size": bytes(4)}) + bytes(4) + buf[data_pos : data_pos + dlen]
    padding = buf[pos + len(_header(head)) : last]  # the header's padding and closed chunks
    target.write_bytes(buf[:pos] + _header(head) + padding + open_chunk)
    return target


def joint_values(path: Path, *, salvage: bool = False) -> list[tuple[int, float]]:
    with open_recording(path, salvage=salvage) as rec:
        return [(m.log_time_ns, float(m.decode().position[0])) for m in rec.messages()]


EXPECTED = [(T0 + i * NS // 10, float(i)) for i in range(COUNT)]


@pytest.mark.parametrize("compression", [None, "BZ2", "LZ4"])
def test_a_killed_rosbag_record_keeps_the_messages_of_its_open_chunk(
    tmp_path: Path, compression: str | None
) -> None:
    """``--salvage`` on a ``.bag.active`` used to drop every message of the chunk the
    recorder was writing (up to 768 KiB by default: seconds of joints, or the last frames),
    and said ``scanned to the end`` as if nothing were missing."""
    writer = Ros1Writer(tmp_path / "run.bag")
    if compression is not None:
        writer.set_compression(Ros1Writer.CompressionFormat[compression])
    writer.chunk_threshold = 3000  # several chunks
    with writer:
        conn = writer.add_connection("/joints", JOINTS, typestore=ROS1)
        for t, value in EXPECTED:
            msg = joint_state(ROS1, t, [value])
            writer.write(conn, t, ROS1.serialize_ros1(msg, JOINTS))
    active = bag_active(tmp_path / "run.bag", tmp_path / "run.bag.active")
    with pytest.raises(TruncatedRecordingError, match=r"has no index.*--salvage"):
        joint_values(active)
    assert joint_values(active, salvage=True) == EXPECTED
    with open_recording(active, salvage=True) as rec:
        assert rec.salvage.damaged and rec.salvage.messages_recovered == COUNT
        assert "was still being written" in rec.salvage.detail


@pytest.mark.parametrize(("tail", "kept"), [("torn", COUNT - 1), ("zeros", COUNT)])
def test_an_open_chunk_keeps_its_records_before_a_torn_end(
    tmp_path: Path, tail: str, kept: int
) -> None:
    """The end of a killed recorder's file: a record cut by the last flush, or zero bytes
    the file system left after the last complete record."""
    with Ros1Writer(tmp_path / "run.bag") as writer:
        conn = writer.add_connection("/joints", JOINTS, typestore=ROS1)
        for t, value in EXPECTED:
            writer.write(conn, t, ROS1.serialize_ros1(joint_state(ROS1, t, [value]), JOINTS))
    active = bag_active(tmp_path / "run.bag", tmp_path / "run.bag.active")
    data = active.read_bytes()
    active.write_bytes(data[:-30] if tail == "torn" else data + bytes(64))
    assert joint_values(active, salvage=True) == EXPECTED[:kept]


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
@pytest.mark.parametrize("mode", [CompressionMode.FILE, CompressionMode.MESSAGE])
def test_a_compressed_rosbag2_folder_without_metadata_is_read(
    tmp_path: Path, storage: StoragePlugin, mode: CompressionMode
) -> None:
    """Without ``metadata.yaml`` (the recorder was killed, or only the storage files were
    copied), ``compression_mode: file`` folders (``bag_0.db3.zstd``) used to be refused as
    "no .db3 or .mcap files", and ``message`` ones failed on the first message with "CDR
    with encapsulation 0x28b5 ... record the topic as plain CDR"."""
    folder = tmp_path / "bag"
    writer = Ros2Writer(folder, version=9, storage_plugin=storage)
    writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection("/joints", JOINTS, typestore=ROS2)
        for t, value in EXPECTED:
            writer.write(conn, t, ROS2.serialize_cdr(joint_state(ROS2, t, [value]), JOINTS))
    assert joint_values(folder) == EXPECTED
    (folder / "metadata.yaml").unlink()
    assert joint_values(folder) == EXPECTED


def test_splits_of_a_file_compressed_bag_without_metadata_merge(tmp_path: Path) -> None:
    """A killed recorder in file mode leaves its closed splits compressed and the open one
    plain (``bag_0.db3.zstd``, ``bag_1.db3``): one bag, read in order."""
    parts = []
    for index, chunk in enumerate((EXPECTED[:60], EXPECTED[60:])):
        folder = tmp_path / f"part{index}"
        writer = Ros2Writer(folder, version=9)
        if index == 0:
            writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
        with writer:
            conn = writer.add_connection("/joints", JOINTS, typestore=ROS2)
            for t, value in chunk:
                writer.write(conn, t, ROS2.serialize_cdr(joint_state(ROS2, t, [value]), JOINTS))
        parts.append(next(p for p in folder.iterdir() if p.name != "metadata.yaml"))
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copy(parts[0], bag / "bag_0.db3.zstd")
    shutil.copy(parts[1], bag / "bag_1.db3")
    assert joint_values(bag) == EXPECTED


def test_a_compressed_storage_file_given_alone_points_at_its_folder(tmp_path: Path) -> None:
    """``frtc-data convert bag/bag_0.db3.zstd`` used to say "is not a recording"."""
    folder = tmp_path / "bag"
    writer = Ros2Writer(folder, version=9)
    writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection("/joints", JOINTS, typestore=ROS2)
        t, value = EXPECTED[0]
        writer.write(conn, t, ROS2.serialize_cdr(joint_state(ROS2, t, [value]), JOINTS))
    said = rf"zstd-compressed.*pass its bag folder \({re.escape(str(folder))}\)"
    with pytest.raises(RecordingError, match=said):
        open_recording(folder / "bag.db3.zstd")
