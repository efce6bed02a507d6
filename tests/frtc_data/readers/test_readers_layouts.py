"""Less common layouts: unchunked or summary-less MCAP, unindexed bags, zstd rosbag2."""

from __future__ import annotations

import base64
import contextlib
import json
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import pytest
import yaml
import zstandard
from mcap.writer import CompressionType, IndexType, Writer
from rosbags.typesys import Stores, get_types_from_idl, get_typestore

from frtc_data.errors import FrtcUserError, TruncatedRecordingError
from frtc_data.inspect import format_report, inspect_recording
from frtc_data.readers.open import open_recording

# log times written out of order, with a tie: (log time, channel, value)
EVENTS = [(30, "a", 0), (10, "b", 1), (20, "a", 2), (10, "a", 3), (50, "b", 4), (40, "a", 5)]
POINT_SCHEMA = {"type": "object", "properties": {"v": {"type": "integer"}}}


def _write_mcap(path: Path, **writer_options: Any) -> None:
    with path.open("wb") as f:
        writer = Writer(f, **writer_options)
        writer.start(profile="", library="frtc-test")
        schema = writer.register_schema("Point", "jsonschema", json.dumps(POINT_SCHEMA).encode())
        channels = {t: writer.register_channel(f"/{t}", "json", schema) for t in "ab"}
        for log_time, topic, value in EVENTS:
            data = json.dumps({"v": value}).encode()
            writer.add_message(channels[topic], log_time, data, log_time)
        writer.finish()


LAYOUTS: dict[str, dict[str, Any]] = {
    "unchunked": {"use_chunking": False},
    "no-summary": {
        "index_types": IndexType.NONE,
        "repeat_channels": False,
        "repeat_schemas": False,
        "use_statistics": False,
        "use_summary_offsets": False,
        "compression": CompressionType.LZ4,
    },
    "tiny-chunks": {"chunk_size": 1, "compression": CompressionType.NONE},
}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_mcap_layouts_stream_in_log_time_order(tmp_path: Path, layout: str) -> None:
    path = tmp_path / f"{layout}.mcap"
    _write_mcap(path, **LAYOUTS[layout])
    with open_recording(path) as rec:
        assert {n: i.count for n, i in rec.topics().items()} == {"/a": 4, "/b": 2}
        got = [(m.log_time_ns, m.topic, m.decode()["v"]) for m in rec.messages()]
        only_b = [m.decode()["v"] for m in rec.messages(["/b"])]
        assert not rec.salvage.damaged
    assert [t for t, _, _ in got] == [10, 10, 20, 30, 40, 50]
    assert sorted(got) == sorted((t, f"/{c}", v) for t, c, v in EVENTS)
    assert only_b == [1, 4]


def test_tie_order_follows_the_file(tmp_path: Path) -> None:
    """Two messages at log time 10: the one written first comes first."""
    path = tmp_path / "ties.mcap"
    _write_mcap(path, use_chunking=False)
    with open_recording(path) as rec:
        tied = [m.decode()["v"] for m in rec.messages() if m.log_time_ns == 10]
    assert tied == [1, 3]


def test_unindexed_bag_needs_salvage(conformance_dir: Path, tmp_path: Path) -> None:
    """A bag whose recorder died before writing the index (index_pos = 0)."""
    data = bytearray((conformance_dir / "rosbagjs/example-bz2.bag").read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)
    path = tmp_path / "unindexed.bag"
    path.write_bytes(bytes(data))
    with pytest.raises(TruncatedRecordingError, match=r"no index.*--salvage"):
        open_recording(path)
    with open_recording(path, salvage=True) as rec:
        times = [m.log_time_ns for m in rec.messages()]
        assert rec.salvage.damaged and rec.salvage.messages_recovered == 8647
    assert len(times) == 8647 and times == sorted(times)


def _compressed_talker(src: Path, dst: Path, mode: str) -> Path:
    shutil.copytree(src, dst)
    for file in dst.iterdir():
        file.chmod(0o644)
    meta_path = dst / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    info["compression_format"] = "zstd"
    info["compression_mode"] = mode
    db = dst / "talker.db3"
    if mode == "MESSAGE":
        # committed and closed before the reader opens the file (it opens it immutable)
        with contextlib.closing(sqlite3.connect(db)) as conn, conn:
            rows = conn.execute("SELECT id, data FROM messages").fetchall()
            for row_id, blob in rows:
                packed = zstandard.ZstdCompressor().compress(blob)
                conn.execute("UPDATE messages SET data = ? WHERE id = ?", (packed, row_id))
    else:
        (dst / "talker.db3.zstd").write_bytes(zstandard.ZstdCompressor().compress(db.read_bytes()))
        db.unlink()
        info["relative_file_paths"] = ["talker.db3.zstd"]
    meta_path.write_text(yaml.safe_dump(meta))
    return dst


@pytest.mark.parametrize("mode", ["FILE", "MESSAGE"])
def test_zstd_compressed_rosbag2(conformance_dir: Path, tmp_path: Path, mode: str) -> None:
    src = conformance_dir / "rosbag2/sqlite3_talker"
    bag = _compressed_talker(src, tmp_path / mode, mode)
    with open_recording(src) as rec:
        expected = [(m.log_time_ns, m.decode().data) for m in rec.messages(["/topic"])]
    with open_recording(bag) as rec:
        got = [(m.log_time_ns, m.decode().data) for m in rec.messages(["/topic"])]
    assert got == expected and len(got) == 10


GRIPPER_IDL = """module rig_msgs {
  module msg {
    struct Gripper {
      double opening;
      boolean closed;
    };
  };
};
"""


@pytest.mark.parametrize("sectioned", [False, True])
def test_mcap_ros2idl_schema(tmp_path: Path, sectioned: bool) -> None:
    """CDR channels whose schema is ROS2 IDL (plain, or rosbag2's ``IDL:`` sections)."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_idl(GRIPPER_IDL))
    gripper = store.types["rig_msgs/msg/Gripper"]
    text = GRIPPER_IDL
    if sectioned:
        text = "=" * 80 + "\nIDL: rig_msgs/msg/Gripper\n" + GRIPPER_IDL
    path = tmp_path / "idl.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="frtc-test")
        schema = writer.register_schema("rig_msgs/msg/Gripper", "ros2idl", text.encode())
        channel = writer.register_channel("/gripper", "cdr", schema)
        for i in range(3):
            raw = store.serialize_cdr(
                gripper(opening=0.5 * i, closed=i == 2), "rig_msgs/msg/Gripper"
            )
            writer.add_message(channel, 100 + i, bytes(raw), 100 + i)
        writer.finish()
    with open_recording(path) as rec:
        assert rec.topics()["/gripper"].definition_found
        values = [(m.decode().opening, m.decode().closed) for m in rec.messages()]
    assert values == [(0.0, False), (0.5, False), (1.0, True)]


IDL_HEAD = (
    "// generated from rosidl_adapter/resource/msg.idl.em\n"
    "// with input from rig_msgs/msg/Hand.msg\n"
    "// generated code does not contain a copyright notice\n\n"
    '#include "rig_msgs/msg/Finger.idl"\n#pragma once\n\n'
)
HAND_IDL = """module rig_msgs {
  module msg {
    struct Hand {
      rig_msgs::msg::Finger thumb;
      double grip;
    };
  };
};
"""
FINGER_IDL = """module rig_msgs {
  module msg {
    struct Finger {
      float bend;
    };
  };
};
"""


def _idl_section(name: str, text: str) -> str:
    return "=" * 80 + f"\nIDL: rig_msgs/msg/{name}\n" + text


def _write_hand_mcap(path: Path, schema_text: str) -> None:
    """Two ``rig_msgs/msg/Hand`` messages (grip 0.25, 0.75) on /hand, schema ``ros2idl``."""
    store = get_typestore(Stores.EMPTY)
    store.register({**get_types_from_idl(FINGER_IDL), **get_types_from_idl(HAND_IDL)})
    hand, finger = store.types["rig_msgs/msg/Hand"], store.types["rig_msgs/msg/Finger"]
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="frtc-test")
        schema = writer.register_schema("rig_msgs/msg/Hand", "ros2idl", schema_text.encode())
        channel = writer.register_channel("/hand", "cdr", schema)
        for i, grip in enumerate([0.25, 0.75]):
            raw = store.serialize_cdr(hand(thumb=finger(bend=0.5), grip=grip), "rig_msgs/msg/Hand")
            writer.add_message(channel, 100 + i, bytes(raw), 100 + i)
        writer.finish()


@pytest.mark.parametrize("root_delimited", [True, False])
def test_mcap_ros2idl_in_rosbag2_layout(tmp_path: Path, root_delimited: bool) -> None:
    """rosbag2's sections with comments and ``#include`` lines; the root may lack a delimiter."""
    root = IDL_HEAD + HAND_IDL
    text = (_idl_section("Hand", root) if root_delimited else root) + _idl_section(
        "Finger", FINGER_IDL
    )
    path = tmp_path / "hand.mcap"
    _write_hand_mcap(path, text)
    with open_recording(path) as rec:
        info = rec.topics()["/hand"]
        values = [(m.decode().thumb.bend, m.decode().grip) for m in rec.messages()]
    assert info.definition_found and info.definition_error == ""
    assert values == [(0.5, 0.25), (0.5, 0.75)]


def test_unparsable_ros2idl_says_so_and_why(tmp_path: Path) -> None:
    broken = HAND_IDL.replace("double grip;", "double grip")  # missing ';'
    path = tmp_path / "hand.mcap"
    _write_hand_mcap(path, _idl_section("Hand", broken) + _idl_section("Finger", FINGER_IDL))
    said = (
        r"definition of rig_msgs/msg/Hand could not be parsed \(ros2idl: "
        r"IDL: rig_msgs/msg/Hand: could not parse line 3 'struct Hand {', expected.*--msg-dir"
    )
    with open_recording(path) as rec:
        info = rec.topics()["/hand"]
        with pytest.raises(FrtcUserError, match=said):
            next(iter(rec.messages())).decode()
    assert not info.definition_found and "expected" in info.definition_error
    table = format_report(inspect_recording(path))
    assert "unparsed definition" in table
    assert "/hand: rig_msgs/msg/Hand (the recording's definition could not be parsed" in table


def test_json_schema_base64_fields_become_bytes(tmp_path: Path) -> None:
    schema_doc = {
        "type": "object",
        "properties": {
            "blob": {"type": "string", "contentEncoding": "base64"},
            "inner": {
                "type": "object",
                "properties": {"raw": {"type": "string", "contentEncoding": "base64"}},
            },
            "label": {"type": "string"},
        },
    }
    path = tmp_path / "b64.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="frtc-test")
        schema = writer.register_schema("Blob", "jsonschema", json.dumps(schema_doc).encode())
        channel = writer.register_channel("/blob", "json", schema)
        doc = {
            "blob": base64.b64encode(b"\x00\x01\xff").decode(),
            "inner": {"raw": base64.b64encode(b"xyz").decode()},
            "label": "aGk=",
        }
        writer.add_message(channel, 5, json.dumps(doc).encode(), 5)
        writer.finish()
    with open_recording(path) as rec:
        value = next(iter(rec.messages())).decode()
    assert value == {"blob": b"\x00\x01\xff", "inner": {"raw": b"xyz"}, "label": "aGk="}
