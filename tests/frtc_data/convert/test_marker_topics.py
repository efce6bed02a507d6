"""A ``split_on`` topic published all along (a 20 Hz ``sensor_msgs/Joy``, a 10 Hz
``std_msgs/Bool`` "recording" flag) used to give one episode per message, each a frame or
three, and exit 0. It is now refused in one line naming the topic, its rate and what to map
instead; sparse markers (one per take, a double press among them) convert as before.
Recordings are written with rosbags' writers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import (
    JOINTS,
    NS,
    failed_cleanly,
    header,
    joint_state,
    write_messages,
)

T0 = 1_700_000_000 * NS
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
JOY, BOOL, STRING = "sensor_msgs/msg/Joy", "std_msgs/msg/Bool", "std_msgs/msg/String"
ARM: dict[str, Any] = {
    "observation.state": [{"topic": "/joints", "field": "position"}],
    "action": [{"topic": "/cmd", "field": "position"}],
}


def record(path: Path, store: Any, seconds: float, markers: dict[str, list[int]]) -> Path:
    """30 Hz ``/joints`` and ``/cmd`` for ``seconds``, plus marker messages per topic at the
    given times (``/joy``: Joy, ``/recording``: Bool, else String ``take i``)."""
    msgs = []
    for i in range(round(seconds * 30)):
        t = T0 + i * NS // 30
        msgs += [
            (t, topic, JOINTS, joint_state(store, t, [float(i)])) for topic in ("/joints", "/cmd")
        ]
    for topic, stamps in markers.items():
        for i, t in enumerate(stamps):
            if topic == "/joy":
                msg = store.types[JOY](
                    header=header(store, t),
                    axes=np.zeros(2, np.float32),
                    buttons=np.array([int(i % 40 < 20), 0], np.int32),
                )
                msgs.append((t, topic, JOY, msg))
            elif topic == "/recording":
                msgs.append((t, topic, BOOL, store.types[BOOL](data=i % 40 < 20)))
            else:
                msgs.append((t, topic, STRING, store.types[STRING](data=f"take {i}")))
    return write_messages(path, store is ROS1, store, msgs)


def every(hz: float, seconds: float, offset_s: float = 0.007) -> list[int]:
    return [T0 + round((offset_s + i / hz) * NS) for i in range(round(seconds * hz))]


def convert(
    tmp_path: Path, capsys: Any, source: Path, mapping: dict[str, Any]
) -> tuple[int, str, Path, dict[str, Any] | None]:
    path = tmp_path / "mapping.yaml"
    path.write_text(yaml.safe_dump(mapping))
    output, report = tmp_path / "out", tmp_path / "report.json"
    args = ["convert", str(source), "--mapping", str(path), "--output", str(output)]
    code = main([*args, "--report", str(report), "--quiet"])
    out = capsys.readouterr()
    return code, out.err + out.out, output, json.loads(report.read_text()) if code == 0 else None


def test_a_20_hz_joy_as_split_on_is_refused_naming_its_rate_and_the_feature_to_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = record(tmp_path / "r.bag", ROS1, 10, {"/joy": every(20, 10)})
    mapping = {"fps": 10, "features": ARM, "episodes": {"split_on": "/joy"}}
    code, out, output, _ = convert(tmp_path, capsys, source, mapping)
    line = failed_cleanly(
        code,
        out,
        output,
        "episodes.split_on /joy",
        "200 messages at 20.0 Hz",
        "200 of its 200 episodes would be shorter than 1 s",
        "1 frame(s) at fps 10",
        "`teleop.buttons: {topic: /joy, field: buttons}`",
        "drop episodes:",
    )
    assert str(source) in line, line
    # the suggested mapping converts the recording as one episode holding the buttons
    mapping = {
        "fps": 10,
        "features": {**ARM, "teleop.buttons": {"topic": "/joy", "field": "buttons"}},
    }
    code, out, _, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, out
    assert report is not None and [e["frames"] for e in report["episodes"]] == [100]


def test_a_10_hz_recording_flag_as_split_on_is_refused_at_30_fps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = record(tmp_path / "r", ROS2, 10, {"/recording": every(10, 10)})
    mapping = {"fps": 30, "features": ARM, "episodes": {"split_on": "/recording"}}
    code, out, output, _ = convert(tmp_path, capsys, source, mapping)
    failed_cleanly(
        code,
        out,
        output,
        "episodes.split_on /recording (std_msgs/msg/Bool) has 100 messages at 10.0 Hz",
        "3 frame(s) at fps 30",
        "`next.success: {topic: /recording, field: data}`",
    )


@pytest.mark.parametrize("store", [ROS1, ROS2], ids=["ros1", "rosbag2"])
def test_sparse_markers_with_a_double_press_convert_as_before(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], store: Any
) -> None:
    """Six takes of 1.5 s, the fourth started by a double press 0.2 s apart: seven
    markers, one short episode, every episode written with its task."""
    starts = [T0 + round(s * NS) for s in (0.0, 1.5, 3.0, 4.5, 4.7, 6.0, 7.5)]
    source = record(tmp_path / ("r.bag" if store is ROS1 else "r"), store, 9, {"/marker": starts})
    mapping = {
        "fps": 10,
        "features": ARM,
        "episodes": {"split_on": "/marker", "task_field": "data"},
    }
    code, out, _, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, out
    assert report is not None
    assert [e["frames"] for e in report["episodes"]] == [15, 15, 15, 2, 13, 15, 15]
    assert [e["task"] for e in report["episodes"]] == [f"take {i}" for i in range(7)]


def test_a_few_markers_close_together_are_not_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fewer than MIN_MARKERS markers, all within 0.3 s of each other: not a stream, so the
    episodes are cut as before (three short ones and the take after the last)."""
    starts = [T0 + round(s * NS) for s in (0.5, 0.6, 0.7, 0.8)]
    source = record(tmp_path / "r.bag", ROS1, 3, {"/marker": starts})
    mapping = {"fps": 10, "features": ARM, "episodes": {"split_on": "/marker"}}
    code, out, _, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, out
    assert report is not None and [e["frames"] for e in report["episodes"]] == [1, 1, 1, 22]
