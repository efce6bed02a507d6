"""frtc's readers on the shared real recordings, checked against the libraries' own readers."""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from frtc_data.errors import FrtcUserError, RecordingError
from frtc_data.readers.base import capture_stamp_ns
from frtc_data.readers.open import detect_container, open_recording

ROSBAGS_READABLE = [
    "evo/ROS_example.bag",
    "evo/tf_example.bag",
    "evo/tf_example",
    "rosbagjs/example.bag",
    "rosbagjs/example-lz4.bag",
    "rosbagjs/example-bz2.bag",
    "rosbagjs/example-unsorted-chunks.bag",
    "rosbag2/mcap_wbag",
    "jsk/pr1012_sensors.bag",
    "jsk/test-button-light.bag",
]

CONTAINERS = {
    "evo/ROS_example.bag": "ros1",
    "evo/tf_example": "rosbag2-sqlite3",
    "evo/nav2_turtlebot.mcap": "mcap",
    "rosbagjs/example-bz2.bag": "ros1",
    "rosbag2/mcap_talker": "rosbag2-mcap",
    "rosbag2/mcap_reindex_test_bags_multiple_files": "rosbag2-mcap",
    "rosbag2/sqlite3_reindex_test_bags_multiple_files": "rosbag2-sqlite3",
    "rosbag2/topics_and_services.db3": "rosbag2-sqlite3",
    "rosbag2/only_topics.mcap": "mcap",
    "rosbag2/mcap_talker/metadata.yaml": "rosbag2-mcap",
}


def _per_topic_times(messages) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for topic, stamp in messages:
        out.setdefault(topic, []).append(stamp)
    return out


@pytest.mark.parametrize("name", sorted(CONTAINERS))
def test_detect_container(conformance_dir: Path, name: str) -> None:
    assert detect_container(conformance_dir / name) == CONTAINERS[name]


@pytest.mark.parametrize("name", ROSBAGS_READABLE)
def test_same_messages_as_rosbags(conformance_dir: Path, name: str) -> None:
    """Counts, per-topic log times and order agree with rosbags' AnyReader."""
    path = conformance_dir / name
    store = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([path], default_typestore=store) as ref:
        expected = _per_topic_times((c.topic, t) for c, t, _ in ref.messages())
    with open_recording(path) as rec:
        stamps = [(m.topic, m.log_time_ns) for m in rec.messages()]
        counts = {name: info.count for name, info in rec.topics().items() if info.count}
        assert rec.start_ns() == min(t for _, t in stamps)
        assert rec.end_ns() == max(t for _, t in stamps)
    assert [t for _, t in stamps] == sorted(t for _, t in stamps)
    assert _per_topic_times(stamps) == expected
    assert counts == {topic: len(times) for topic, times in expected.items()}


@pytest.mark.parametrize("name", ["evo/nav2_turtlebot.mcap", "rosbag2/only_topics.mcap"])
def test_same_messages_as_mcap_reader(conformance_dir: Path, name: str) -> None:
    path = conformance_dir / name
    with path.open("rb") as f:
        reader = make_reader(f)
        expected = _per_topic_times(
            (ch.topic, m.log_time) for _, ch, m in reader.iter_messages(log_time_order=True)
        )
    with open_recording(path) as rec:
        got = _per_topic_times((m.topic, m.log_time_ns) for m in rec.messages())
    assert got == expected


def test_unsorted_chunks_come_out_in_time_order(conformance_dir: Path) -> None:
    with open_recording(conformance_dir / "rosbagjs/example-unsorted-chunks.bag") as rec:
        times = [m.log_time_ns for m in rec.messages()]
        assert rec.detail.endswith("chunks out of time order")
    assert len(times) == 3
    assert times == sorted(times)


def test_chunk_compressions_read_the_same(conformance_dir: Path) -> None:
    """Plain, LZ4 and BZ2 chunks of the turtlesim bag give identical streams."""
    streams = []
    for name in ("example.bag", "example-lz4.bag", "example-bz2.bag"):
        with open_recording(conformance_dir / "rosbagjs" / name) as rec:
            streams.append([(m.topic, m.log_time_ns, bytes(m.raw)) for m in rec.messages()])
    assert len(streams[0]) == 8647
    assert streams[0] == streams[1] == streams[2]


def test_turtlesim_pose_values_match_rosbags(conformance_dir: Path) -> None:
    """The custom turtlesim/Pose decodes from the bag's own definition, field for field."""
    path = conformance_dir / "rosbagjs/example.bag"
    with AnyReader([path]) as ref:
        conns = [c for c in ref.connections if c.topic == "/turtle1/pose"]
        expected = [ref.deserialize(raw, c.msgtype) for c, _, raw in ref.messages(conns)][:50]
    with open_recording(path) as rec:
        info = rec.topics()["/turtle1/pose"]
        assert (info.msgtype, info.encoding, info.definition_found) == (
            "turtlesim/Pose",
            "ros1",
            True,
        )
        got = [m.decode() for _, m in zip(range(50), rec.messages(["/turtle1/pose"]), strict=False)]
    fields = ("x", "y", "theta", "linear_velocity", "angular_velocity")
    assert [[getattr(p, f) for f in fields] for p in got] == [
        [getattr(p, f) for f in fields] for p in expected
    ]
    assert 0.0 < got[0].x < 11.1 and 0.0 < got[0].y < 11.1  # turtlesim's window


def test_nav2_header_stamps_are_sim_time(conformance_dir: Path) -> None:
    """/odom header stamps sit ~1.78e9 s before the log time (sim clock vs wall clock)."""
    with open_recording(conformance_dir / "evo/nav2_turtlebot.mcap") as rec:
        assert rec.topics()["/odom"].count == 2639
        skews = []
        for message in rec.messages(["/odom"]):
            stamp = capture_stamp_ns(message.decode())
            assert stamp is not None
            skews.append((message.log_time_ns - stamp) / 1e9)
    assert len(skews) == 2639
    assert statistics.median(skews) == pytest.approx(1.778e9, rel=1e-3)
    assert max(skews) - min(skews) < 10.0


def test_pr2_joint_states(conformance_dir: Path) -> None:
    with open_recording(conformance_dir / "jsk/pr1012_sensors.bag") as rec:
        assert rec.topics()["/joint_states"].count == 1325
        first = next(iter(rec.messages(["/joint_states"]))).decode()
    assert len(first.name) == 45
    assert first.position.shape == (45,) and first.velocity.shape == (45,)
    assert np.isfinite(first.position).all()


def test_bayer_image_decodes_without_touching_other_topics(conformance_dir: Path) -> None:
    with open_recording(conformance_dir / "jsk/test-button-light.bag") as rec:
        messages = list(rec.messages(["/wide_stereo/left/image_raw"]))
        assert {m.topic for m in messages} == {"/wide_stereo/left/image_raw"}
        image = messages[0].decode()
    assert len(messages) == 19
    assert (image.height, image.width, image.encoding) == (480, 640, "bayer_bggr8")
    assert image.data.size == 480 * 640


def test_split_files_without_metadata_merge_in_order(conformance_dir: Path) -> None:
    results = []
    for name in ("mcap", "sqlite3"):
        folder = conformance_dir / f"rosbag2/{name}_reindex_test_bags_multiple_files"
        with open_recording(folder) as rec:
            assert rec.topics()["/chatter"].count == 3177
            results.append([(m.log_time_ns, m.decode().data) for m in rec.messages()])
    times = [t for t, _ in results[0]]
    assert times == sorted(times)
    assert results[0] == results[1]


def test_duplicate_timestamps_keep_file_order(conformance_dir: Path) -> None:
    """mcap_wbag has equal log times; ties come out in file order (split file, then offset)."""
    with open_recording(conformance_dir / "rosbag2/mcap_wbag") as rec:
        times = [m.log_time_ns for m in rec.messages()]
    assert len(times) == 6074
    assert len(set(times)) < len(times)
    assert times == sorted(times)


def test_cdr_custom_types_from_embedded_definitions(conformance_dir: Path) -> None:
    values = []
    for storage in ("mcap", "sqlite3"):
        with open_recording(conformance_dir / f"rosbag2/{storage}_cdr_test") as rec:
            assert all(info.definition_found for info in rec.topics().values())
            basic = [m.decode() for m in rec.messages(["/test_topic"])]
            values.append([(b.int32_value, b.float64_value, b.bool_value) for b in basic])
    assert values[0] and values[0] == values[1]


def test_placeholder_definitions_fall_back_to_stock(conformance_dir: Path) -> None:
    """sqlite3_talker stores dummy definitions ("uint8 level" for Log); stock ones decode."""
    with open_recording(conformance_dir / "rosbag2/sqlite3_talker") as rec:
        logs = [m.decode() for m in rec.messages(["/rosout"])]
        strings = [m.decode().data for m in rec.messages(["/topic"])]
    assert len(logs) == 10 and all(log.msg.startswith("Publishing") for log in logs)
    assert strings[0] == "Hello, world! 0"


def test_talker_storages_agree_with_their_metadata(conformance_dir: Path) -> None:
    """sqlite3 and mcap talker bags: metadata.yaml counts, same stamps and strings."""
    streams = []
    for storage in ("sqlite3", "mcap"):
        with open_recording(conformance_dir / f"rosbag2/{storage}_talker") as rec:
            counts = {name: info.count for name, info in rec.topics().items()}
            assert counts == {"/topic": 10, "/rosout": 10, "/parameter_events": 0}
            streams.append([(m.log_time_ns, m.decode().data) for m in rec.messages(["/topic"])])
    assert streams[0] == streams[1]
    assert [data for _, data in streams[0]] == [f"Hello, world! {i}" for i in range(10)]


def test_missing_definitions_are_listed_not_fatal(conformance_dir: Path) -> None:
    with open_recording(conformance_dir / "rosbag2/topics_and_services.db3") as rec:
        topics = rec.topics()
        missing = {name for name, info in topics.items() if not info.definition_found}
        assert missing == {"/add_two_ints/_service_event", "/add_two_ints2/_service_event"}
        event = next(iter(rec.messages(["/add_two_ints/_service_event"])))
        with pytest.raises(FrtcUserError) as err:
            event.decode()
        params = [m.decode() for m in rec.messages(["/parameter_events"])]
    text = str(err.value)
    assert "example_interfaces/srv/AddTwoInts_Event" in text
    assert "/add_two_ints/_service_event" in text and "--msg-dir" in text
    assert len(params) == topics["/parameter_events"].count == 7


def test_msg_dir_supplies_missing_service_event_types(
    conformance_dir: Path, tmp_path: Path
) -> None:
    srv = tmp_path / "defs" / "example_interfaces" / "srv"
    srv.mkdir(parents=True)
    (srv / "AddTwoInts_Event.msg").write_text(
        "service_msgs/ServiceEventInfo info\n"
        "AddTwoInts_Request[<=1] request\nAddTwoInts_Response[<=1] response\n"
    )
    (srv / "AddTwoInts_Request.msg").write_text("int64 a\nint64 b\n")
    (srv / "AddTwoInts_Response.msg").write_text("int64 sum\n")
    path = conformance_dir / "rosbag2/topics_and_services.db3"
    with open_recording(path, msg_dirs=[tmp_path / "defs"]) as rec:
        assert all(info.definition_found for info in rec.topics().values())
        events = [m.decode() for m in rec.messages(["/add_two_ints/_service_event"])]
    assert len(events) == 6
    answered = [e.response[0].sum for e in events if len(e.response)]
    asked = [e.request[0].a + e.request[0].b for e in events if len(e.request)]
    assert answered and set(answered) <= set(asked)


def test_unknown_topic_names_the_closest(conformance_dir: Path) -> None:
    path = conformance_dir / "evo/nav2_turtlebot.mcap"
    with open_recording(path) as rec, pytest.raises(FrtcUserError, match="did you mean '/odom'"):
        rec.messages(["/odm"])  # raises on the call, before iterating


def test_no_messages_bag_is_empty_not_an_error(conformance_dir: Path) -> None:
    with open_recording(conformance_dir / "rosbagjs/no-messages.bag") as rec:
        assert list(rec.messages()) == []
        assert rec.start_ns() is None and rec.end_ns() is None


def test_empty_file_is_a_recording_error(conformance_dir: Path) -> None:
    with pytest.raises(RecordingError, match="empty"):
        open_recording(conformance_dir / "rosbagjs/empty-file.bag")
