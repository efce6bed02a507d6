"""One undecodable camera frame (a torn JPEG on a USB hiccup, an empty message from a driver
restart, a truncated PNG) used to stop the whole conversion. It is now a dropped frame: the
ticks that would take it take the camera's latest decodable frame before it, under the
usual staleness rules (``on_stale: error`` still refuses a long run), the summary warns and
the report counts it. Recordings are written with rosbags' writers; frames are grey levels
that survive the video codec, so a dataset frame tells which message it came from."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from frtc_data.convert import write as write_module
from tests.fixtures.ros_messages import (
    JOINTS,
    NS,
    header,
    joint_state,
    one_line_error,
    write_messages,
)

T0 = 1_700_000_000 * NS
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
COMPRESSED = "sensor_msgs/msg/CompressedImage"
H, W = 48, 64
PAUSE_NS = 10 * NS


def level(i: int) -> int:
    """Grey level of camera message ``i``."""
    return 10 + 12 * (i % 20)


def encoded(i: int, fmt: str) -> bytes:
    image = np.full((H, W, 3), level(i), np.uint8)
    return cv2.imencode(".png" if fmt == "png" else ".jpg", image)[1].tobytes()


def damaged(data: bytes, how: str) -> bytes:
    if how == "empty":
        return b""
    if how == "truncated":
        return data[: len(data) // 2]
    corrupt = bytearray(data)  # a torn transfer: the middle zeroed, ends intact
    corrupt[20:-10] = bytes(len(corrupt) - 30)
    return bytes(corrupt)


def write(
    path: Path,
    store: Any,
    bad: dict[int, str],
    *,
    frames: int = 20,
    fmt: str = "jpeg",
    cam_hz: float = 10.0,
    pause: int = 0,
) -> Path:
    """``/joints`` at 10 Hz (value ``i``) and ``/cam`` (message ``i``: grey ``level(i)``,
    damaged as ``bad[i]`` says) over ``frames / 10`` s; ``pause``: the messages from
    ``pause / 10`` s on are 10 s later (a paused recording: two episodes)."""

    def at(seconds: float) -> int:
        return T0 + round(seconds * NS) + (PAUSE_NS if pause and seconds >= pause / 10 else 0)

    msgs = [
        (at(i / 10), "/joints", JOINTS, joint_state(store, at(i / 10), [i])) for i in range(frames)
    ]
    for i in range(round(frames * cam_hz / 10)):
        t = at(i / cam_hz)
        data = encoded(i, fmt)
        data = damaged(data, bad[i]) if i in bad else data
        image = store.types[COMPRESSED](
            header=header(store, t), format=fmt, data=np.frombuffer(data, np.uint8)
        )
        msgs.append((t, "/cam", COMPRESSED, image))
    return write_messages(path, store is ROS1, store, msgs)


MAPPING: dict[str, Any] = {
    "fps": 10,
    "features": {
        "observation.images.cam": {"topic": "/cam", "resize": [H, W]},
        "observation.state": [{"topic": "/joints", "field": "position"}],
    },
}


def convert(
    tmp_path: Path, capsys: Any, inputs: list[Path], mapping: dict[str, Any], *extra: str
) -> tuple[int, str, Path, dict[str, Any] | None]:
    path = tmp_path / "mapping.yaml"
    path.write_text(yaml.safe_dump(mapping))
    output, report = tmp_path / "out", tmp_path / "report.json"
    args = ["convert", *map(str, inputs), "--mapping", str(path), "--output", str(output)]
    code = main([*args, "--report", str(report), "--overwrite", *extra])
    out = capsys.readouterr()
    return code, out.err + out.out, output, json.loads(report.read_text()) if code == 0 else None


def camera_messages(output: Path) -> list[list[int]]:
    """Per episode, which camera message each frame shows (by its grey level)."""
    dataset = LeRobotDataset("local/bad", root=output, video_backend="pyav")
    levels = np.array([level(i) for i in range(20)])
    out: dict[int, list[int]] = {}
    for i in range(len(dataset)):
        item = dataset[i]
        grey = float(item["observation.images.cam"].float().mean()) * 255
        out.setdefault(int(item["episode_index"]), []).append(int(np.abs(levels - grey).argmin()))
    return [out[k] for k in sorted(out)]


def check_accounting(report: dict[str, Any]) -> None:
    for inp in report["inputs"]:
        for topic in inp["topics"].values():
            assert topic["messages"] == topic["used"] + sum(topic["unused"].values()), topic


@pytest.mark.integration
@pytest.mark.parametrize(
    ("store", "fmt", "how"),
    [
        (ROS1, "jpeg", "corrupt"),
        (ROS2, "jpeg", "empty"),
        (ROS2, "png", "truncated"),
    ],
    ids=["ros1-corrupt-jpeg", "rosbag2-empty-data", "rosbag2-truncated-png"],
)
def test_a_bad_frame_mid_recording_is_the_previous_frame_warned_and_counted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], store: Any, fmt: str, how: str
) -> None:
    source = write(tmp_path / ("r.bag" if store is ROS1 else "r"), store, {7: how}, fmt=fmt)
    code, out, output, report = convert(tmp_path, capsys, [source], MAPPING)
    assert code == 0, out
    assert report is not None
    assert camera_messages(output) == [[*range(7), 6, *range(8, 20)]]
    cam = report["inputs"][0]["topics"]["/cam"]
    assert cam["unused"]["undecodable"] == 1 and cam["used"] == 19
    assert cam["first_undecodable"]["message"] == 7
    assert cam["first_undecodable"]["log_time_ns"] == T0 + 7 * NS // 10
    check_accounting(report)
    assert report["episodes"][0]["stale_ticks"] == 0  # 0.1 s old: within max_age 3/fps
    warnings = [line for line in out.splitlines() if "warning:" in line and "/cam" in line]
    assert len(warnings) == 1, out
    assert "1 of 20 image messages cannot be decoded" in warnings[0], warnings
    assert "message 7 (log time 1700000000.700000000 s)" in warnings[0], warnings


@pytest.mark.integration
def test_bad_first_frames_start_the_grid_at_the_first_good_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write(tmp_path / "r.bag", ROS1, {0: "empty", 1: "corrupt", 9: "empty"})
    code, out, output, report = convert(tmp_path, capsys, [source], MAPPING, "--quiet")
    assert code == 0, out
    assert report is not None
    assert camera_messages(output) == [[*range(2, 9), 8, *range(10, 20)]]
    assert report["episodes"][0]["start_ns"] == T0 + 2 * NS // 10
    cam = report["inputs"][0]["topics"]["/cam"]
    assert cam["unused"]["undecodable"] == 3 and cam["first_undecodable"]["message"] == 0
    check_accounting(report)


@pytest.mark.integration
@pytest.mark.parametrize("held", [write_module.MAX_HELD_MESSAGES, 0], ids=["held", "read-again"])
def test_a_faster_camera_takes_the_frame_just_before_the_bad_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: Any, held: int
) -> None:
    """At 20 Hz on a 10 fps grid no tick took the frame before a bad one: it is decoded from
    the messages held back or, when those were let go, the recording is read again."""
    monkeypatch.setattr(write_module, "MAX_HELD_MESSAGES", held)
    source = write(tmp_path / "r", ROS2, {8: "corrupt", 10: "empty"}, cam_hz=20.0)
    code, out, output, report = convert(tmp_path, capsys, [source], MAPPING, "--quiet")
    assert code == 0, out
    assert report is not None
    shown = camera_messages(output)[0]
    assert shown[:8] == [0, 2, 4, 6, 7, 9, 12, 14]  # message i of 20 Hz: level(i % 20)
    check_accounting(report)


@pytest.mark.integration
def test_a_bad_first_frame_of_an_episode_holds_the_frame_before_it_as_a_stale_tick(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """After a pause the episode's first tick has no decodable frame of its own: it takes the
    one before the pause, like a frame the camera missed, and counts as stale."""
    source = write(tmp_path / "r.bag", ROS1, {10: "empty"}, pause=10)
    code, out, output, report = convert(tmp_path, capsys, [source], MAPPING, "--quiet")
    assert code == 0, out
    assert report is not None
    assert camera_messages(output) == [list(range(10)), [9, *range(11, 20)]]
    first, second = report["episodes"]
    assert first["stale_ticks"] == 0 and second["stale_ticks"] == 1
    check_accounting(report)
    code, out, output, _ = convert(
        tmp_path, capsys, [source], {**MAPPING, "on_stale": "error"}, "--quiet"
    )
    one_line_error(code, out, "episode 1: 1 stale ticks in observation.images.cam[0] <- /cam")


@pytest.mark.integration
def test_a_long_run_of_bad_frames_is_still_refused_by_on_stale_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = dict.fromkeys(range(5, 12), "empty")
    source = write(tmp_path / "r.bag", ROS1, bad)
    code, out, output, _ = convert(
        tmp_path, capsys, [source], {**MAPPING, "on_stale": "error"}, "--quiet"
    )
    one_line_error(
        code,
        out,
        "episode 0:",
        "stale ticks in observation.images.cam[0] <- /cam",
        "undecodable frame(s) (the first: message 5, log time 1700000000.500000000 s",
        "on_stale: hold / drop_episode",
    )
    assert not output.exists()


@pytest.mark.integration
def test_a_long_run_of_bad_frames_drops_the_episode_with_drop_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = write(tmp_path / "good.bag", ROS1, {})
    bad = write(tmp_path / "bad.bag", ROS1, dict.fromkeys(range(5, 12), "corrupt"))
    mapping = {**MAPPING, "on_stale": "drop_episode"}
    code, out, output, report = convert(tmp_path, capsys, [bad, good], mapping, "--quiet")
    assert code == 0, out
    assert report is not None
    assert camera_messages(output) == [list(range(20))]
    (dropped,) = report["dropped_episodes"]
    assert dropped["input"] == str(bad) and "undecodable frame(s)" in dropped["reason"]
    check_accounting(report)


def test_a_camera_without_one_decodable_frame_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write(tmp_path / "r.bag", ROS1, dict.fromkeys(range(20), "empty"))
    code, out, output, _ = convert(tmp_path, capsys, [source], MAPPING, "--quiet")
    one_line_error(
        code,
        out,
        "none of the 20 messages of camera topic /cam can be decoded",
        "observation.images.cam has no frame",
        "(0 bytes): the message holds no image data",
    )
    assert not output.exists()


@pytest.mark.integration
def test_workers_give_the_same_dataset_and_report_as_one_process(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    inputs = [
        write(tmp_path / "a.bag", ROS1, {0: "empty", 7: "corrupt"}),
        write(tmp_path / "b.bag", ROS1, {}),
        write(tmp_path / "c.bag", ROS1, {3: "truncated", 4: "empty", 19: "corrupt"}),
    ]
    code, out, output, one = convert(tmp_path, capsys, inputs, MAPPING, "--quiet")
    assert code == 0, out
    single = camera_messages(output)
    code, out, output, many = convert(
        tmp_path, capsys, inputs, MAPPING, "--quiet", "--workers", "3"
    )
    assert code == 0, out
    assert one is not None and many is not None
    assert camera_messages(output) == single
    assert single[0] == [*range(1, 7), 6, *range(8, 20)]
    assert single[2] == [0, 1, 2, 2, 2, *range(5, 19), 18]
    for key in ("episodes", "dropped_episodes", "totals"):
        assert one[key] == many[key], key
    topics = [i["topics"] for i in one["inputs"]]
    assert topics == [i["topics"] for i in many["inputs"]]
    assert [t["/cam"]["unused"]["undecodable"] for t in topics] == [2, 0, 3]


@pytest.mark.integration
def test_a_raw_image_cut_short_is_a_dropped_frame(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A raw ``sensor_msgs/Image`` whose data is shorter than ``step * height``."""
    path = tmp_path / "r"
    writer = Ros2Writer(path, version=9)
    image_type = "sensor_msgs/msg/Image"
    with writer:
        joints = writer.add_connection("/joints", JOINTS, typestore=ROS2)
        cam = writer.add_connection("/cam", image_type, typestore=ROS2)
        for i in range(20):
            t = T0 + i * NS // 10
            data = np.full((H, W, 3), level(i), np.uint8).tobytes()
            image = ROS2.types[image_type](
                header=header(ROS2, t), height=H, width=W, encoding="rgb8", is_bigendian=0,
                step=3 * W, data=np.frombuffer(data[: 100 if i == 11 else None], np.uint8),
            )  # fmt: skip
            writer.write(joints, t, ROS2.serialize_cdr(joint_state(ROS2, t, [i]), JOINTS))
            writer.write(cam, t, ROS2.serialize_cdr(image, image_type))
    code, out, output, report = convert(tmp_path, capsys, [path], MAPPING, "--quiet")
    assert code == 0, out
    assert report is not None
    assert camera_messages(output) == [[*range(11), 10, *range(12, 20)]]
    reason = report["inputs"][0]["topics"]["/cam"]["first_undecodable"]["reason"]
    assert "needs step >= 192 and 9216 bytes, got step 192 and 100 bytes" in reason


@pytest.mark.integration
@pytest.mark.parametrize("clock", ["header", "log"])
def test_a_torn_message_that_does_not_deserialise_is_a_dropped_frame(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], clock: str
) -> None:
    """A camera message cut short mid-recording (not only its JPEG: the whole message)."""
    path = tmp_path / "r"
    with Ros2Writer(path, version=9) as writer:
        joints = writer.add_connection("/joints", JOINTS, typestore=ROS2)
        cam = writer.add_connection("/cam", COMPRESSED, typestore=ROS2)
        for i in range(20):
            t = T0 + i * NS // 10
            data = np.frombuffer(encoded(i, "jpeg"), np.uint8)
            image = ROS2.types[COMPRESSED](header=header(ROS2, t), format="jpeg", data=data)
            raw = ROS2.serialize_cdr(image, COMPRESSED)
            writer.write(joints, t, ROS2.serialize_cdr(joint_state(ROS2, t, [i]), JOINTS))
            writer.write(cam, t, raw[:40] if i == 7 else raw)
    code, out, output, report = convert(
        tmp_path, capsys, [path], {**MAPPING, "clock": clock}, "--quiet"
    )
    assert code == 0, out
    assert report is not None
    assert camera_messages(output) == [[*range(7), 6, *range(8, 20)]]
    reason = report["inputs"][0]["topics"]["/cam"]["first_undecodable"]["reason"]
    assert "does not decode as sensor_msgs/msg/CompressedImage" in reason
