"""frtc's hand-written container readers give every message the libraries' own readers give.

On every shared conformance recording the libraries can read: each topic's messages (log
time and raw bytes) from ``frtc_data.readers`` equal those of ``rosbags.rosbag1.Reader``
(ROS1 bags), ``mcap``'s ``make_reader`` (MCAP files and rosbag2 mcap storage) and
``rosbags.rosbag2.Reader`` (rosbag2 sqlite3 folders; the database itself where rosbags reads
no message), and frtc's stream is in log-time order. (Why frtc parses ROS1 and MCAP containers
itself: docs/decisions.md, "Hand-written container readers".)
"""

from __future__ import annotations

import sqlite3
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag1 import Reader as Rosbag1Reader
from rosbags.rosbag2 import Reader as Rosbag2Reader

from frtc_data.readers.open import open_recording

Messages = dict[str, list[tuple[int, bytes]]]

ROS1 = [
    "evo/ROS_example.bag",
    "evo/tf_example.bag",
    "jsk/pr1012_sensors.bag",
    "jsk/test-button-light.bag",
    "rosbagjs/example.bag",
    "rosbagjs/example-lz4.bag",
    "rosbagjs/example-bz2.bag",
    "rosbagjs/example-unsorted-chunks.bag",
    "rosbagjs/no-messages.bag",
]
MCAP = ["evo/nav2_turtlebot.mcap", "rosbag2/only_topics.mcap"]
ROSBAG2 = [
    "evo/tf_example",
    "rosbag2/mcap_talker",
    "rosbag2/mcap_cdr_test",
    "rosbag2/mcap_wbag",
    "rosbag2/mcap_reindex_test_bags_multiple_files",
    "rosbag2/sqlite3_talker",
    "rosbag2/sqlite3_cdr_test",
]


def frtc_messages(path: Path) -> Messages:
    out: Messages = defaultdict(list)
    last = -1
    with open_recording(path) as rec:
        for message in rec.messages():
            assert message.log_time_ns >= last, f"{path}: not in log-time order"
            last = message.log_time_ns
            out[message.topic].append((message.log_time_ns, bytes(message.raw)))
    return out


def library_messages(path: Path) -> Messages:
    """ROS1: rosbags; MCAP (a file, or a rosbag2 folder's storage files): mcap; rosbag2
    sqlite3 folders: rosbags, or the database itself where rosbags reads no message."""
    out: Messages = defaultdict(list)
    files = [path] if path.is_file() else sorted(path.glob("*.mcap"))
    if files and all(f.suffix == ".mcap" for f in files):
        for file in files:
            with file.open("rb") as f:
                for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                    out[channel.topic].append((message.log_time, bytes(message.data)))
        return out
    reader_type = Rosbag1Reader if path.suffix == ".bag" else Rosbag2Reader
    with reader_type(path) as reader:
        for connection, timestamp, raw in reader.messages():
            out[connection.topic].append((timestamp, bytes(raw)))
    if not out and path.is_dir():
        for db in sorted(path.glob("*.db3")):
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
                query = "SELECT t.name, m.timestamp, m.data FROM messages m JOIN topics t"
                for topic, timestamp, data in con.execute(f"{query} ON m.topic_id = t.id"):
                    out[topic].append((timestamp, bytes(data)))
    return out


def same_messages(ours: Messages, theirs: Messages) -> None:
    assert sorted(ours) == sorted(theirs)
    for topic, reference in theirs.items():
        assert len(ours[topic]) == len(reference), topic
        # equal log times may come in either order; everything else is compared exactly
        assert sorted(ours[topic]) == sorted(reference), topic


@pytest.mark.integration
@pytest.mark.parametrize("name", ROS1 + MCAP + ROSBAG2)
def test_every_message_equals_the_library_readers(conformance_dir: Path, name: str) -> None:
    path = conformance_dir / name
    theirs = library_messages(path)
    same_messages(frtc_messages(path), theirs)
    if name != "rosbagjs/no-messages.bag":
        assert sum(len(v) for v in theirs.values()) > 0


def test_the_comparison_notices_a_changed_payload() -> None:
    reference: Messages = {"/a": [(1, b"x"), (2, b"y")]}
    same_messages({"/a": [(2, b"y"), (1, b"x")]}, reference)
    with pytest.raises(AssertionError):
        same_messages({"/a": [(1, b"x"), (2, b"z")]}, reference)
    with pytest.raises(AssertionError):
        same_messages({"/a": [(1, b"x")], "/b": [(2, b"y")]}, reference)
