"""frtc's readers on every format frtc's own writers produce: the same content in each."""

from __future__ import annotations

import sqlite3
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.readers.base import capture_stamp_ns
from frtc_data.readers.open import open_recording
from frtc_data.recording import RECORDING_FORMATS, RecordingWriter
from frtc_data.testing.teleop import (
    TeleopTruth,
    recording_path,
    standard_spec,
    write_teleop_recording,
)

ENCODINGS = {
    "ros1": "ros1",
    "ros2": "cdr",
    "ros2-sqlite3": "cdr",
    "mcap": "cdr",
    "mcap-ros1": "ros1",
    "mcap-protobuf": "protobuf",
    "mcap-json": "json",
}


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, TeleopTruth]:
    """One short teleop recording per format, with duplicates and out-of-order stamps."""
    folder = tmp_path_factory.mktemp("formats")
    spec = standard_spec(duration_s=0.5, duplicates=2, out_of_order=2)
    return {
        fmt: write_teleop_recording(recording_path(folder, fmt), fmt, spec)
        for fmt in RECORDING_FORMATS
    }


def _field(payload: object, name: str) -> object:
    return payload[name] if isinstance(payload, dict) else getattr(payload, name)


@pytest.mark.parametrize("fmt", RECORDING_FORMATS)
def test_every_message_with_its_stamps(recordings: dict[str, TeleopTruth], fmt: str) -> None:
    truth = recordings[fmt]
    with open_recording(truth.path) as rec:
        topics = rec.topics()
        assert {t: i.count for t, i in topics.items()} == {
            t: len(s) for t, s in truth.streams.items()
        }
        assert {i.encoding for i in topics.values()} == {ENCODINGS[fmt]}
        assert all(i.definition_found for i in topics.values())
        got: dict[str, list[tuple[int, int | None]]] = {}
        for message in rec.messages():
            stamp = capture_stamp_ns(message.decode())
            got.setdefault(message.topic, []).append((message.log_time_ns, stamp))
    for topic, stream in truth.streams.items():
        assert [log for log, _ in got[topic]] == stream.log_ns.tolist(), topic
        assert [stamp for _, stamp in got[topic]] == stream.header_ns.tolist(), topic


@pytest.mark.parametrize("fmt", RECORDING_FORMATS)
def test_joint_values_and_image_bytes_agree(recordings: dict[str, TeleopTruth], fmt: str) -> None:
    truth = recordings[fmt]
    arm = truth["/follower/joint_states"]
    with open_recording(truth.path) as rec:
        joints = [m.decode() for m in rec.messages(["/follower/joint_states"])]
        raw = next(iter(rec.messages(["/wrist/image_raw"]))).decode()
    positions = np.array([list(_field(j, "position")) for j in joints])  # type: ignore[call-overload]
    np.testing.assert_array_equal(positions, arm.position)
    assert list(_field(joints[0], "name")) == arm.joint_names  # type: ignore[call-overload]
    pixels = np.frombuffer(bytes(_field(raw, "data")), np.uint8)  # type: ignore[call-overload]
    assert pixels.size == 48 * 64 * 3
    with open_recording(recordings["ros1"].path) as ref:
        expected = next(iter(ref.messages(["/wrist/image_raw"]))).decode().data
    np.testing.assert_array_equal(pixels, expected)


def test_json_image_data_is_bytes_and_protobuf_is_a_message(
    recordings: dict[str, TeleopTruth],
) -> None:
    with open_recording(recordings["mcap-json"].path) as rec:
        image = next(iter(rec.messages(["/front/image_raw/compressed"]))).decode()
    assert isinstance(image, dict) and isinstance(image["data"], bytes)
    assert image["data"][:2] == b"\xff\xd8"  # a JPEG, base64-decoded
    with open_recording(recordings["mcap-protobuf"].path) as rec:
        info = rec.topics()["/front/image_raw/compressed"]
        proto = next(iter(rec.messages(["/front/image_raw/compressed"]))).decode()
    assert info.msgtype == "foxglove.CompressedImage"
    assert proto.DESCRIPTOR.full_name == "foxglove.CompressedImage"
    assert proto.data == image["data"]


def test_iterating_does_not_decode(recordings: dict[str, TeleopTruth]) -> None:
    """A timestamp-only pass leaves every payload undecoded (decoding is lazy)."""
    with open_recording(recordings["ros2"].path) as rec:
        messages = list(rec.messages(["/front/image_raw/compressed", "/wrist/image_raw"]))
    assert messages and all(m._decoded is None for m in messages)


@pytest.mark.parametrize("compression", ["lz4", "bz2", None])
def test_ros1_chunk_compressions_and_small_chunks(tmp_path: Path, compression: str | None) -> None:
    """Many small chunks, interleaved topics, equal log times: stable time order."""
    path = tmp_path / f"small-{compression}.bag"
    with RecordingWriter(path, "ros1", compression=compression, chunk_size=512) as writer:
        for i in range(300):
            writer.write("/b", "std_msgs/msg/String", 1000 + i // 3, {"data": f"b{i}"})
            writer.write("/a", "std_msgs/msg/String", 1000 + i // 3, {"data": f"a{i}"})
    with open_recording(path) as rec:
        got = [(m.log_time_ns, m.decode().data) for m in rec.messages()]
        only_a = [m.decode().data for m in rec.messages(["/a"])]
    expected = [(1000 + i // 3, f"{t}{i}") for i in range(300) for t in "ba"]
    assert got == expected
    assert only_a == [f"a{i}" for i in range(300)]


def _custom_bag_without_definitions(folder: Path) -> Path:
    """A rosbag2 sqlite3 bag of a custom type, its definition then deleted."""
    bag = folder / "custom"
    with RecordingWriter(bag, "ros2-sqlite3") as writer:
        writer.register_type("rig_msgs/msg/Gripper", "float64 opening\nbool closed\n")
        for i in range(4):
            msg = {"opening": 0.25 * i, "closed": i % 2 == 1}
            writer.write("/gripper", "rig_msgs/msg/Gripper", 10 + i, msg)
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as conn:
        conn.execute("DELETE FROM message_definitions")
    return bag


@pytest.mark.parametrize("layout", ["rig_msgs/msg/Gripper.msg", "rig_msgs/Gripper.msg"])
def test_msg_dir_layouts(tmp_path: Path, layout: str) -> None:
    bag = _custom_bag_without_definitions(tmp_path)
    with open_recording(bag) as rec:
        assert not rec.topics()["/gripper"].definition_found
        with pytest.raises(FrtcUserError, match=r"rig_msgs/msg/Gripper.*--msg-dir"):
            next(iter(rec.messages())).decode()
    msg_file = tmp_path / "defs" / layout
    msg_file.parent.mkdir(parents=True)
    msg_file.write_text("float64 opening\nbool closed\n")
    with open_recording(bag, msg_dirs=[tmp_path / "defs"]) as rec:
        assert rec.topics()["/gripper"].definition_found
        values = [(m.decode().opening, m.decode().closed) for m in rec.messages()]
    assert values == [(0.0, False), (0.25, True), (0.5, False), (0.75, True)]


def test_msg_dir_must_exist(tmp_path: Path) -> None:
    bag = _custom_bag_without_definitions(tmp_path)
    with pytest.raises(FrtcUserError, match="--msg-dir"):
        open_recording(bag, msg_dirs=[tmp_path / "missing"])


@pytest.mark.parametrize("with_index", [True, False])
def test_sqlite_rows_out_of_time_order(tmp_path: Path, with_index: bool) -> None:
    """Rows stored out of log-time order still stream sorted (ties in row order)."""
    bag = tmp_path / "shuffled"
    stamps = [50, 10, 30, 10, 40, 20, 30, 60]
    with RecordingWriter(bag, "ros2-sqlite3") as writer:
        for i in range(len(stamps)):
            writer.write("/s", "std_msgs/msg/String", 1 + i, {"data": f"m{i}"})
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as conn:
        for row_id, stamp in enumerate(stamps, start=1):
            conn.execute("UPDATE messages SET timestamp = ? WHERE id = ?", (stamp, row_id))
        if not with_index:
            conn.execute("DROP INDEX IF EXISTS timestamp_idx")
    with open_recording(bag) as rec:
        got = [(m.log_time_ns, m.decode().data) for m in rec.messages()]
        assert (rec.start_ns(), rec.end_ns()) == (10, 60)
    expected = sorted(((t, f"m{i}") for i, t in enumerate(stamps)), key=lambda x: x[0])
    assert got == expected


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3", "mcap"])
def test_memory_stays_bounded(tmp_path: Path, fmt: str) -> None:
    """Streaming 12.8 MB of payloads holds a few chunks, not the recording."""
    path = recording_path(tmp_path, fmt)
    payload = np.random.default_rng(0).integers(0, 256, 64 * 1024, dtype=np.uint8)
    with RecordingWriter(path, fmt, chunk_size=256 * 1024) as writer:
        for i in range(200):
            stamp = {"sec": 1, "nanosec": i}
            msg = {"header": {"stamp": stamp, "frame_id": "c"}, "format": "jpeg", "data": payload}
            writer.write("/cam", "sensor_msgs/msg/CompressedImage", 1000 + i, msg)
    tracemalloc.start()
    try:
        with open_recording(path) as rec:
            count = sum(len(m.raw) for m in rec.messages())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count >= 200 * 64 * 1024
    assert peak < 3 * 1024 * 1024, f"peak {peak / 1e6:.1f} MB while streaming 12.8 MB"
