"""``frtc-data inspect`` on recordings a user brings, written with rosbags' and mcap's own writers:
several bags at once (a folder's error says to pass DIR/*.bag), several types on one topic name,
messages that do not decode, channels in encodings ``--msg-dir`` cannot help with."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from frtc_data.cli.main import main

T0 = 1_700_000_000 * 10**9  # log time of the first message
POINT = "geometry_msgs/msg/PointStamped"
STRING = "std_msgs/msg/String"


def _point(store: Typestore, stamp_ns: int, *, ros1: bool = False) -> object:
    types = store.types
    sec, nsec = divmod(stamp_ns, 10**9)
    stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    header = types["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id="m")
    return types[POINT](header=header, point=types["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0))


def _ros1_bag(path: Path, messages: int) -> Path:
    """``messages`` PointStamped at 10 Hz on /pose, stamped 3 ms before their log time."""
    store = get_typestore(Stores.ROS1_NOETIC)
    with Bag1Writer(path) as writer:
        conn = writer.add_connection("/pose", POINT, typestore=store)
        for i in range(messages):
            t = T0 + i * 10**8
            writer.write(
                conn, t, store.serialize_ros1(_point(store, t - 3_000_000, ros1=True), POINT)
            )
    return path


def _inspect(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(["inspect", *argv]) == 0
    return capsys.readouterr().out


def test_several_bags_are_inspected_in_turn_as_a_folder_of_bags_is_told_to(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    first, second = _ros1_bag(folder / "a.bag", 5), _ros1_bag(folder / "b.bag", 8)
    assert main(["inspect", str(folder)]) == 2
    assert "pass them as INPUTs" in capsys.readouterr().err  # what a folder of bags says
    reports = json.loads(_inspect([str(first), str(second), "--json"], capsys))
    assert [(r["path"], r["message_count"]) for r in reports] == [
        (str(first), 5),
        (str(second), 8),
    ]
    assert [r["topics"][0]["rate_hz"] for r in reports] == [pytest.approx(10.0)] * 2
    assert json.loads(_inspect([str(first), "--json"], capsys))["message_count"] == 5  # one: {}
    table = _inspect([str(first), str(second)], capsys)
    assert f"path:       {first}" in table and f"path:       {second}" in table
    pattern = folder / "*.mcap"  # a shell glob that matched nothing is passed on as it is
    assert main(["inspect", str(first), str(pattern)]) == 2
    err = capsys.readouterr()
    assert err.out == "" and "no file matches this pattern" in err.err
    assert len(err.err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP], ids=["sqlite3", "mcap"]
)
def test_a_topic_name_with_two_types_lists_each_type_with_its_own_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], storage: StoragePlugin
) -> None:
    """A rosbag2 topic recorded with two types (two connections): each type's count, rate and
    skew, not the first type's name over both streams at twice the rate."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bag"
    with Bag2Writer(path, version=9, storage_plugin=storage) as writer:
        points = writer.add_connection("/mixed", POINT, typestore=store)
        strings = writer.add_connection("/mixed", STRING, typestore=store)
        for i in range(10):
            t = T0 + i * 10**8
            writer.write(points, t, store.serialize_cdr(_point(store, t - 5_000_000), POINT))
            writer.write(strings, t + 1, store.serialize_cdr(store.types[STRING](data="x"), STRING))
    report = json.loads(_inspect([str(path), "--json"], capsys))
    rows = {t["msgtype"]: t for t in report["topics"]}
    assert [t["name"] for t in report["topics"]] == ["/mixed", "/mixed"]
    assert rows[POINT]["count"] == rows[STRING]["count"] == 10
    assert rows[POINT]["rate_hz"] == pytest.approx(10.0)
    assert rows[POINT]["skew"]["median_s"] == pytest.approx(-0.005, abs=1e-9)
    assert rows[POINT]["skew"]["without_stamp"] == 0  # the strings are not counted against it
    assert rows[STRING]["skew"] is None and report["message_count"] == 20
    table = _inspect([str(path)], capsys)
    assert "messages:   20 on 1 topics" in table
    assert f"/mixed: {POINT}, {STRING}" in table


def test_messages_that_do_not_decode_are_said_in_the_table_not_shown_as_unstamped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.mcap"
    with path.open("wb") as f:
        writer = McapWriter(f)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(
            "rig_msgs/msg/Thing", "ros2msg", b"std_msgs/Header header\nfloat64[] values"
        )
        channel = writer.register_channel("/thing", "cdr", schema)
        for i in range(5):  # 5 bytes: too short for the header the schema names
            writer.add_message(channel, T0 + i * 10**8, b"\x00\x01\x00\x00\x01", T0 + i * 10**8)
        writer.finish()
    table = _inspect([str(path)], capsys)
    row = next(line for line in table.splitlines() if line.startswith("/thing"))
    assert "undecodable" in row and "no stamp" not in row
    assert "messages that do not decode (1 topics):" in table
    assert "/thing: a message on /thing does not decode as rig_msgs/msg/Thing" in table


def test_missing_definitions_in_other_encodings_do_not_suggest_msg_dir(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "other.mcap"
    with path.open("wb") as f:
        writer = McapWriter(f)
        writer.start(profile="", library="test")
        flat = writer.register_channel("/flat", "flatbuffer", writer.register_schema("T", "", b""))
        proto = writer.register_channel(
            "/proto", "protobuf", writer.register_schema("rig.Pose", "protobuf", b"not a set")
        )
        for i in range(3):
            writer.add_message(flat, T0 + i, b"\x01", T0 + i)
            writer.add_message(proto, T0 + i, b"\x08\x01", T0 + i)
        writer.finish()
    table = _inspect([str(path)], capsys)
    assert "missing definitions (2)\n" in table and "--msg-dir DIR" not in table
    assert "/flat: T (message encoding 'flatbuffer' is not supported" in table
    assert "/proto: rig.Pose (its protobuf schema is missing or unreadable" in table
