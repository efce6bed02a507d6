"""``frtc-data convert`` on recordings written by rosbags' own writers, with the quirks real
rigs bring: frozen header stamps, a topic published once, tiny depth cameras, an
``--output`` that names a recording, a joint added mid-recording and header stamps that
jump back."""

from __future__ import annotations

import json
import shutil
from array import array
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from frtc_data.convert.scan import TopicScan
from tests.fixtures.ros_messages import (
    JOINTS,
    NS,
    header,
    joint_state,
    nothing_written,
    one_line_error,
)

T0 = 1_700_000_000 * NS
IMAGE = "sensor_msgs/msg/Image"
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
MAPPING = {
    "fps": 10,
    "features": {
        "observation.state": [{"topic": "/joints", "field": "position"}],
        "action": [{"topic": "/cmd", "field": "position"}],
    },
}

Msg = tuple[str, str, int, Any]  # topic, type, log time (ns), message


def depth_image(store: Any, stamp_ns: int, mm: int) -> Any:
    height, width = 48, 64
    data = np.full((height, width), mm, "<u2").view(np.uint8).reshape(-1)
    return store.types[IMAGE](
        header=header(store, stamp_ns),
        height=height,
        width=width,
        encoding="16UC1",
        is_bigendian=0,
        step=2 * width,
        data=data,
    )


def write_ros1(path: Path, msgs: list[Msg]) -> Path:
    connections: dict[str, Any] = {}
    with Ros1Writer(path) as writer:
        for topic, msgtype, log_ns, msg in sorted(msgs, key=lambda m: m[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=ROS1)
            writer.write(connections[topic], log_ns, ROS1.serialize_ros1(msg, msgtype))
    return path


def write_ros2(path: Path, msgs: list[Msg]) -> Path:
    connections: dict[str, Any] = {}
    with Ros2Writer(path, version=9) as writer:
        for topic, msgtype, log_ns, msg in sorted(msgs, key=lambda m: m[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=ROS2)
            writer.write(connections[topic], log_ns, ROS2.serialize_cdr(msg, msgtype))
    return path


def arm_messages(
    store: Any, joints_stamp: Any = None, cmd_count: int = 30, cmd_start_s: float = 0.0
) -> list[Msg]:
    """3 s of /joints (value i at 10 Hz) and /cmd (100 + i); stamps = log times unless
    ``joints_stamp(i, log_ns)`` says otherwise."""
    msgs: list[Msg] = []
    for i in range(30):
        log = T0 + i * NS // 10
        stamp = log if joints_stamp is None else joints_stamp(i, log)
        msgs.append(("/joints", JOINTS, log, joint_state(store, stamp, [i, -i])))
    for i in range(cmd_count):
        log = T0 + int(cmd_start_s * NS) + i * NS // 10
        msgs.append(("/cmd", JOINTS, log, joint_state(store, log, [100 + i])))
    return msgs


def convert(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    inputs: list[Path],
    output: Path,
    mapping: dict[str, Any] = MAPPING,
    *extra: str,
) -> tuple[int, str]:
    path = tmp_path / "mapping.yaml"
    path.write_text(yaml.safe_dump(mapping))
    args = ["convert", *map(str, inputs), "--mapping", str(path), "--output", str(output)]
    code = main([*args, "--quiet", *extra])
    return code, capsys.readouterr().err


def column(dataset: LeRobotDataset, key: str) -> np.ndarray:
    """``[frames, values]`` (LeRobot returns one-value features as scalars)."""
    return np.stack([dataset[i][key].numpy() for i in range(len(dataset))]).reshape(
        len(dataset), -1
    )


# --- --output names a file --------------------------------------------------------------


@pytest.mark.parametrize("workers", [1, 2])
def test_overwrite_never_replaces_a_file_given_as_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], workers: int
) -> None:
    """``--output run2.bag --overwrite`` (a recording named by mistake) used to delete the
    file and put a dataset in its place (one worker), or crash after converting (workers)."""
    bag = write_ros1(tmp_path / "run1.bag", arm_messages(ROS1))
    again = shutil.copy(bag, tmp_path / "run1b.bag")  # two inputs, so two workers start
    victim = shutil.copy(bag, tmp_path / "run2.bag")
    before = Path(victim).read_bytes()
    flags = ("--overwrite", "--workers", str(workers))
    code, err = convert(tmp_path, capsys, [bag, Path(again)], Path(victim), MAPPING, *flags)
    one_line_error(code, err, "refusing to overwrite", "run2.bag", "is a file")
    assert Path(victim).is_file() and Path(victim).read_bytes() == before
    assert not list(tmp_path.glob(".run2.bag.*")), "a temporary folder was left"


# --- header stamps that never change --------------------------------------------------


def test_frozen_header_stamps_fall_back_to_log_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A driver that never updates ``header.stamp`` used to collapse the grid to one frame
    (exit 0, 3 s of data lost); the stream now uses its log time and the report says why."""
    msgs = arm_messages(ROS2, joints_stamp=lambda i, log: T0 + NS)
    bag = write_ros2(tmp_path / "frozen", msgs)
    output, report = tmp_path / "data", tmp_path / "report.json"
    code, err = convert(tmp_path, capsys, [bag], output, MAPPING, "--report", str(report))
    assert code == 0, err
    dataset = LeRobotDataset("local/frozen", root=output, video_backend="pyav")
    state, action = column(dataset, "observation.state"), column(dataset, "action")
    assert len(dataset) == 30
    np.testing.assert_array_equal(state, np.stack([np.arange(30), -np.arange(30)], axis=1))
    np.testing.assert_array_equal(action[:, 0], 100 + np.arange(30))
    streams = {s["topic"]: s for s in json.loads(report.read_text())["episodes"][0]["streams"]}
    assert streams["/joints"]["clock"] == "log"
    assert "same capture stamp" in streams["/joints"]["clock_note"]
    assert streams["/cmd"]["clock"] == "header" and streams["/cmd"]["clock_note"] == ""


# --- a topic published once -------------------------------------------------------------


def test_a_topic_with_one_message_is_refused_unless_latched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One /cmd message in a 3 s recording used to give a one-frame dataset without a word."""
    bag = write_ros1(tmp_path / "once.bag", arm_messages(ROS1, cmd_count=1, cmd_start_s=1.0))
    output = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], output)
    one_line_error(code, err, "/cmd has 1 message(s)", "one frame", "latched: true")
    nothing_written(output)

    latched = json.loads(json.dumps(MAPPING))
    latched["features"]["action"][0]["latched"] = True
    code, err = convert(tmp_path, capsys, [bag], output, latched)
    assert code == 0, err
    dataset = LeRobotDataset("local/once", root=output, video_backend="pyav")
    assert len(dataset) == 30
    np.testing.assert_array_equal(column(dataset, "action")[:, 0], np.full(30, 100.0))


# --- cameras too small for the video encoders -----------------------------------------


@pytest.mark.parametrize(
    ("resize", "needle"),
    [([8, 40], "needs at least 16x16: set resize: [16, 40]"), ([48, 12], "[48, 16]")],
)
def test_too_small_depth_camera_is_a_clear_error_not_a_crash(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], resize: list[int], needle: str
) -> None:
    """x265 refuses depth frames under 16 px: the run used to stop with a RuntimeError
    traceback from the encoder thread."""
    msgs = arm_messages(ROS1)
    for i in range(30):
        log = T0 + i * NS // 10 + 2000
        msgs.append(("/depth", IMAGE, log, depth_image(ROS1, log, 500 + i)))
    bag = write_ros1(tmp_path / "depth.bag", msgs)
    mapping = json.loads(json.dumps(MAPPING))
    mapping["features"]["observation.images.depth"] = {"topic": "/depth", "resize": resize}
    output = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], output, mapping)
    one_line_error(code, err, "depth camera observation.images.depth", needle)
    nothing_written(output)


def test_too_low_colour_camera_is_a_clear_error_not_a_crash(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SVT-AV1 refuses frames under 4 px high (the width limit was already checked)."""
    msgs = arm_messages(ROS1)
    for i in range(30):
        log = T0 + i * NS // 10 + 2000
        pixels = np.full(48 * 64 * 3, 10 * (i % 20), np.uint8)
        msg = ROS1.types[IMAGE](
            header=header(ROS1, log),
            height=48,
            width=64,
            encoding="bgr8",
            is_bigendian=0,
            step=64 * 3,
            data=pixels,
        )
        msgs.append(("/cam", IMAGE, log, msg))
    bag = write_ros1(tmp_path / "cam.bag", msgs)
    mapping = json.loads(json.dumps(MAPPING))
    mapping["features"]["observation.images.cam"] = {"topic": "/cam", "resize": [2, 64]}
    output = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], output, mapping)
    one_line_error(code, err, "camera observation.images.cam is 2 px high", "resize: [4, 64]")
    nothing_written(output)


# --- a joint added mid-recording --------------------------------------------------------


def test_a_joint_added_mid_recording_is_named_and_select_keeps_the_first_joints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A gripper joint appearing at message 10 used to stop the run with "field position
    changed size from 2 to 3 values between messages", even with a select by joint name."""
    msgs = arm_messages(ROS1)
    for i in range(10, 30):  # /joints gains a joint "grip", listed first, from message 10
        topic, msgtype, log, _ = msgs[i]
        msgs[i] = (topic, msgtype, log, joint_state(ROS1, log, [0.5, i, -i], ["grip", "j0", "j1"]))
    bag = write_ros1(tmp_path / "grip.bag", msgs)
    output = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], output)
    one_line_error(
        code,
        err,
        "topic /joints message 10 (log time 1700000001.000000000 s)",
        "(missing: none; new: grip); to keep the first message's joints add select: [j0, j1]",
    )
    nothing_written(output)

    chosen = json.loads(json.dumps(MAPPING))
    chosen["features"]["observation.state"][0]["select"] = ["j0", "j1"]
    code, err = convert(tmp_path, capsys, [bag], output, chosen)
    assert code == 0, err
    dataset = LeRobotDataset("local/grip", root=output, video_backend="pyav")
    assert dataset.meta.features["observation.state"]["names"] == ["j0", "j1"]
    state = column(dataset, "observation.state")
    np.testing.assert_array_equal(state, np.stack([np.arange(30), -np.arange(30)], axis=1))


# --- header stamps that jump back -------------------------------------------------------


def test_header_stamps_jumping_back_are_refused_and_log_time_converts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A simulator reset sent /joints' header stamps 2.5 s back at message 20: on the header
    clock its two halves interleaved and the run wrote frames mixing both, exit 0."""
    msgs = arm_messages(ROS2, joints_stamp=lambda i, log: log - (25 * NS // 10 if i >= 20 else 0))
    bag = write_ros2(tmp_path / "reset", msgs)
    output = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], output)
    one_line_error(
        code,
        err,
        "the header stamps of /joints jump back 2.400 s at its message 20",
        "(log time 1700000002.000000000 s)",
        "convert with clock: log",
    )
    nothing_written(output)

    code, err = convert(tmp_path, capsys, [bag], output, {**MAPPING, "clock": "log"})
    assert code == 0, err
    dataset = LeRobotDataset("local/reset", root=output, video_backend="pyav")
    assert len(dataset) == 30
    np.testing.assert_array_equal(column(dataset, "observation.state")[:, 0], np.arange(30))


def test_a_lone_stamp_far_ahead_is_not_a_jump_back() -> None:
    """One glitched stamp (sorted to its place, never on the grid) is no clock reset; a step
    back that the following messages keep is, and unstamped messages are skipped."""

    def jump(seconds: list[float]) -> tuple[int, int, int] | None:
        stamps = array("q", [int(s * NS) for s in seconds])
        scan = TopicScan("/a", "/a", JOINTS, False, array("q", range(len(seconds))), stamps)
        return scan.backward_jump()

    assert jump([1, 2, 3, 4]) is None
    assert jump([1, 2, 3.5, 3, 4]) is None  # out of order by less than 1 s: sorted
    assert jump([1, 2, 100, 3, 4]) is None  # a glitch
    assert jump([10, 11, 12, 1, 2]) == (3, 3, 11 * NS)
    assert jump([10, 11, 0, 1, 2]) == (3, 3, 10 * NS)
