"""``frtc-data inspect`` on every shared real recording (see ../shared/conformance/README.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_data.cli.main import main
from frtc_data.inspect import InspectReport, Skew, TopicReport, format_report, inspect_recording

# every README entry that inspect must read, with its message count and topic count
ENTRIES = {
    "evo/ROS_example.bag": (26566, 3),
    "evo/tf_example.bag": (518, 2),
    "evo/tf_example": (518, 2),
    "evo/nav2_turtlebot.mcap": (8197, 4),
    "rosbagjs/example.bag": (8647, 9),
    "rosbagjs/example-lz4.bag": (8647, 9),
    "rosbagjs/example-bz2.bag": (8647, 9),
    "rosbagjs/example-unsorted-chunks.bag": (3, 1),
    "rosbagjs/no-messages.bag": (0, 0),
    "rosbag2/mcap_talker": (20, 3),
    "rosbag2/sqlite3_talker": (20, 3),
    "rosbag2/mcap_cdr_test": (7, 2),
    "rosbag2/sqlite3_cdr_test": (7, 2),
    "rosbag2/mcap_wbag": (6074, 8),
    "rosbag2/mcap_reindex_test_bags_multiple_files": (3177, 1),
    "rosbag2/sqlite3_reindex_test_bags_multiple_files": (3177, 1),
    "rosbag2/topics_and_services.db3": (13, 5),
    "rosbag2/only_topics.mcap": (7, 3),
    "jsk/test-button-light.bag": (312, 3),
    "jsk/pr1012_sensors.bag": (6933, 5),
}


def _inspect_json(path: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    assert main(["inspect", str(path), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name", sorted(ENTRIES))
def test_inspect_every_entry(
    conformance_dir: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    report = _inspect_json(conformance_dir / name, capsys, "--sample", "20")
    messages, topics = ENTRIES[name]
    assert report["message_count"] == messages
    assert len(report["topics"]) == topics
    assert sum(t["count"] for t in report["topics"]) == messages
    for topic in report["topics"]:
        assert topic["msgtype"] and topic["encoding"] in ("cdr", "ros1")
    # rates, skews and times against known values: test_inspect_reports_what_was_written


# what frtc's synthetic recorder writes, per serialisation: (camera JPEG, raw camera, arm) types
TYPES = {
    "ros1": ("sensor_msgs/CompressedImage", "sensor_msgs/Image", "sensor_msgs/JointState"),
    "cdr": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image",
            "sensor_msgs/msg/JointState"),
    "protobuf": ("foxglove.CompressedImage", "foxglove.RawImage", "sensor_msgs.JointState"),
    "json": ("foxglove.CompressedImage", "foxglove.RawImage", "sensor_msgs.JointState"),
}  # fmt: skip
FORMATS = {  # format -> (container inspect names, encoding)
    "ros1": ("ros1", "ros1"),
    "ros2": ("rosbag2-mcap", "cdr"),
    "ros2-sqlite3": ("rosbag2-sqlite3", "cdr"),
    "mcap": ("mcap", "cdr"),
    "mcap-ros1": ("mcap", "ros1"),
    "mcap-protobuf": ("mcap", "protobuf"),
    "mcap-json": ("mcap", "json"),
}


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_inspect_reports_what_was_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    """Counts, rates, types, skews and times of a recording whose content is known."""
    from frtc_data.testing.teleop import recording_path, standard_spec, write_teleop_recording

    # 2 s of a 30 Hz JPEG and a 30 Hz raw camera and two 100 Hz arms; log = capture + 4 ms
    # (+ 11 ms more for cameras), no jitter
    spec = standard_spec(log_jitter_s=0.0, header_log_skew_s=0.004, camera_extra_skew_s=0.011)
    truth = write_teleop_recording(recording_path(tmp_path, fmt), fmt, spec)
    report = _inspect_json(truth.path, capsys, "--sample", "20")
    container, encoding = FORMATS[fmt]
    jpeg_type, raw_type, joint_type = TYPES[encoding]
    frames, samples = 60, 200  # 2 s at 30 Hz, at 100 Hz
    expected = {  # topic -> (type, count, rate Hz, capture minus log time s)
        "/front/image_raw/compressed": (jpeg_type, frames, 30.0, -0.015),
        "/wrist/image_raw": (raw_type, frames, 30.0, -0.015),
        "/follower/joint_states": (joint_type, samples, 100.0, -0.004),
        "/leader/joint_states": (joint_type, samples, 100.0, -0.004),
    }
    assert report["container"] == container
    assert report["message_count"] == 2 * frames + 2 * samples
    assert {t["name"] for t in report["topics"]} == set(expected)
    for topic in report["topics"]:
        msgtype, count, rate, skew = expected[topic["name"]]
        assert (topic["msgtype"], topic["encoding"], topic["count"]) == (msgtype, encoding, count)
        assert topic["definition_found"] and topic["note"] == ""
        assert topic["rate_hz"] == pytest.approx(rate, rel=1e-6)
        assert topic["skew"]["sampled"] == 20  # --sample 20, spread over the topic
        assert topic["skew"]["without_stamp"] == 0
        for key in ("median_s", "min_s", "max_s"):
            assert topic["skew"][key] == pytest.approx(skew, abs=1e-9)
        written = truth[topic["name"]].log_ns
        assert (topic["first_ns"], topic["last_ns"]) == (written[0], written[-1])
    first = min(int(s.log_ns[0]) for s in truth.streams.values())
    last = max(int(s.log_ns[-1]) for s in truth.streams.values())
    assert (report["start_ns"], report["end_ns"]) == (first, last)
    assert report["duration_s"] == pytest.approx((last - first) / 1e9)


def test_empty_file_is_one_line_exit_2(
    conformance_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["inspect", str(conformance_dir / "rosbagjs/empty-file.bag")]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "empty (0 bytes)" in lines[0]
    assert "Traceback" not in captured.err and captured.out == ""


def test_nav2_skew_is_reported(conformance_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = _inspect_json(conformance_dir / "evo/nav2_turtlebot.mcap", capsys)
    odom = next(t for t in report["topics"] if t["name"] == "/odom")
    assert odom["msgtype"] == "nav_msgs/msg/Odometry" and odom["count"] == 2639
    assert odom["skew"]["median_s"] == pytest.approx(-1.778e9, rel=1e-3)
    assert odom["skew"]["min_s"] <= odom["skew"]["median_s"] <= odom["skew"]["max_s"]
    assert 0 < odom["skew"]["sampled"] <= 200
    assert odom["rate_hz"] == pytest.approx(27.1, abs=0.5)


def test_camera_skew_and_zero_stamp(conformance_dir: Path) -> None:
    """PR2 camera stamps precede their log times by tens of ms; a zero stamp is no stamp."""
    report = inspect_recording(conformance_dir / "jsk/test-button-light.bag")
    by_name = {t.name: t for t in report.topics}
    image = by_name["/wide_stereo/left/image_raw"]
    assert image.count == 19 and image.skew is not None
    assert -0.1 < image.skew.median_s < 0.0
    target = by_name["/view_target"]
    assert target.skew is None and target.definition_found


def test_missing_definitions_listed(
    conformance_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = conformance_dir / "rosbag2/topics_and_services.db3"
    report = _inspect_json(path, capsys)
    assert {m["topic"] for m in report["missing_definitions"]} == {
        "/add_two_ints/_service_event",
        "/add_two_ints2/_service_event",
    }
    assert main(["inspect", str(path)]) == 0
    table = capsys.readouterr().out
    assert "missing definitions (2)" in table and "AddTwoInts_Event" in table
    assert "container:  rosbag2-sqlite3" in table


def test_reindex_folder_header(conformance_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = conformance_dir / "rosbag2/sqlite3_reindex_test_bags_multiple_files"
    assert main(["inspect", str(path)]) == 0
    table = capsys.readouterr().out
    assert "no metadata.yaml" in table
    assert "/chatter" in table and "3177" in table


def test_truncated_suggests_salvage_then_salvage_inspects(
    conformance_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = (conformance_dir / "jsk/pr1012_sensors.bag").read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["inspect", str(cut)]) == 2
    assert "--salvage" in capsys.readouterr().err
    report = _inspect_json(cut, capsys, "--salvage")
    assert 0 < report["message_count"] < 6933
    assert report["salvage"]["damaged"] is True
    assert report["salvage"]["messages_recovered"] == report["message_count"]


def test_bad_sample_value(conformance_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = conformance_dir / "rosbagjs/example.bag"
    assert main(["inspect", str(path), "--sample", "0"]) == 2
    assert "--sample" in capsys.readouterr().err


def test_table_counts_sampled_messages_without_stamp() -> None:
    """A topic with a skew and a few zero stamps (e.g. sent before /clock) says how many."""
    skew = Skew(median_s=-1000.0, min_s=-1000.0, max_s=-1000.0, sampled=149, without_stamp=1)
    joints = TopicReport(
        "/joints", "sensor_msgs/msg/JointState", "cdr", 150, 50.0, 1, 2, True, skew
    )
    clean = TopicReport("/cmd", "geometry_msgs/msg/TwistStamped", "cdr", 60, 20.0, 1, 2, True)
    table = format_report(InspectReport("r.db3", "rosbag2-sqlite3", "", 1, 2, 210, [joints, clean]))
    row = next(line for line in table.splitlines() if line.startswith("/joints"))
    assert row.endswith("[-1000.000000, -1000.000000], 1 of 150 sampled without stamp")
    assert "sampled without stamp" not in table.replace(row, "")
