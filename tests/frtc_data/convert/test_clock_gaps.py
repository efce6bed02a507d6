"""A forward clock jump (a paused recording, a clock stepped ahead by minutes) used to give one
long episode of held frames (a 10-minute gap: 5,997 stale ticks of 6,060) and a silent
success. Every mapped stream silent for longer than ``max_gap`` now splits the episode there,
and the summary says so; a silence shorter than that, or one stream's outage while the others
run on, stays held and counted as before. Recordings are written with rosbags' writers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import JOINTS, NS, joint_state, write_messages

T0 = 1_700_000_000 * NS
STRING = "std_msgs/msg/String"
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
MAPPING: dict[str, Any] = {
    "fps": 10,
    "features": {
        "observation.state": [{"topic": "/joints", "field": "position"}],
        "action": [{"topic": "/cmd", "field": "position"}],
    },
}


def write(path: Path, store: Any, streams: dict[str, list[int]], markers: list[int] = ()) -> Path:
    """Each topic's message ``i`` at ``times[i]`` (log time = header stamp), value ``i``
    (``/cmd``: 100 + i); ``markers``: ``std_msgs/String`` messages on ``/marker``."""
    msgs = [
        (t, topic, JOINTS, joint_state(store, t, [i + (100 if topic == "/cmd" else 0)]))
        for topic, times in streams.items()
        for i, t in enumerate(times)
    ]
    msgs += [
        (t, "/marker", STRING, store.types[STRING](data=f"task {i}")) for i, t in enumerate(markers)
    ]
    return write_messages(path, store is ROS1, store, msgs)


def times(start_s: float, count: int, hz: float = 10.0) -> list[int]:
    return [T0 + round(start_s * NS) + round(i * NS / hz) for i in range(count)]


def convert(tmp_path: Path, capsys: Any, source: Path, mapping: dict[str, Any], quiet=True):
    path = tmp_path / "mapping.yaml"
    path.write_text(yaml.safe_dump(mapping))
    output, report = tmp_path / "out", tmp_path / "report.json"
    args = ["convert", str(source), "--mapping", str(path), "--output", str(output)]
    code = main([*args, "--report", str(report), *(["--quiet"] if quiet else [])])
    out = capsys.readouterr()
    return code, out.err + out.out, output, json.loads(report.read_text()) if code == 0 else None


def episodes(output: Path, key: str = "observation.state") -> list[list[float]]:
    dataset = LeRobotDataset("local/gaps", root=output, video_backend="pyav")
    out: dict[int, list[float]] = {}
    for i in range(len(dataset)):
        item = dataset[i]
        out.setdefault(int(item["episode_index"]), []).append(float(item[key].reshape(-1)[0]))
    return [out[k] for k in sorted(out)]


def check_accounting(report: dict[str, Any]) -> None:
    for topic in report["inputs"][0]["topics"].values():
        assert topic["messages"] == topic["used"] + sum(topic["unused"].values()), topic


@pytest.mark.parametrize("store", [ROS1, ROS2], ids=["ros1", "rosbag2"])
@pytest.mark.parametrize("clock", ["header", "log"])
def test_a_ten_minute_pause_splits_the_episode_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], store: Any, clock: str
) -> None:
    both = times(0, 30) + times(603, 30)  # 0-2.9 s, then nothing until 603 s
    source = write(
        tmp_path / ("r.bag" if store is ROS1 else "r"), store, {"/joints": both, "/cmd": both}
    )
    code, out, output, report = convert(
        tmp_path, capsys, source, {**MAPPING, "clock": clock}, quiet=False
    )
    assert code == 0, out
    assert episodes(output) == [list(range(30)), list(range(30, 60))]
    assert episodes(output, "action") == [list(range(100, 130)), list(range(130, 160))]
    first, second = report["episodes"]
    assert (first["frames"], second["frames"]) == (30, 30)
    assert first["stale_ticks"] == second["stale_ticks"] == 0
    assert first["after_gap_s"] is None and second["after_gap_s"] == pytest.approx(600.1)
    assert second["start_ns"] == T0 + 603 * NS
    assert report["inputs"][0]["gaps"] == [
        {"from_ns": both[29], "to_ns": both[30], "seconds": pytest.approx(600.1)}
    ]
    assert report["max_gap_s"] == 5.0
    check_accounting(report)
    warning = [line for line in out.splitlines() if "warning:" in line]
    assert len(warning) == 1, out
    assert "no mapped stream has a message for 600.100 s" in warning[0], warning
    assert "split there" in warning[0] and "episode 1 starts after it" in warning[0], warning


def test_max_gap_inf_keeps_one_episode_of_held_frames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The previous behaviour, on request: one episode, the silence held and counted."""
    both = times(0, 30) + times(603, 30)
    source = write(tmp_path / "r.bag", ROS1, {"/joints": both, "/cmd": both})
    code, out, _, report = convert(tmp_path, capsys, source, {**MAPPING, "max_gap": ".inf"})
    assert code == 0, out
    (episode,) = report["episodes"]
    assert episode["frames"] == 6060 and episode["stale_ticks"] == 5997
    assert report["inputs"][0]["gaps"] == [] and report["max_gap_s"] is None


def test_shorter_silences_and_one_streams_outage_do_not_split(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 3 s silence of every stream (under max_gap 5 s) and a 60 s outage of /cmd alone
    (while /joints runs on: a driver's fault, not a paused recording) stay one episode, the
    held ticks counted as stale."""
    joints = times(0, 30) + times(5.9, 700)  # 3 s silence after 2.9 s
    cmd = [t for t in joints if not T0 + 10 * NS < t < T0 + 70 * NS]
    source = write(tmp_path / "r.bag", ROS1, {"/joints": joints, "/cmd": cmd})
    code, out, _, report = convert(tmp_path, capsys, source, MAPPING)
    assert code == 0, out
    (episode,) = report["episodes"]
    assert episode["frames"] == 759 and report["inputs"][0]["gaps"] == []  # 0 to 75.8 s
    stale = {s["topic"]: s["stale_ticks"] for s in episode["streams"]}
    # older than max_age (0.3 s): ticks 3.3-5.8 s, and for /cmd also 10.4-69.9 s
    assert stale == {"/joints": 26, "/cmd": 26 + 596}, stale


def test_a_gap_inside_a_marker_episode_splits_that_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Markers at 0 s and 1.5 s; the recording pauses from 2.9 s to 603 s: the second
    marker's episode becomes two, both with its task, and both markers count as used."""
    both = times(0, 30) + times(603, 30)
    source = write(tmp_path / "r", ROS2, {"/joints": both, "/cmd": both}, [T0, T0 + 15 * NS // 10])
    mapping = {**MAPPING, "episodes": {"split_on": "/marker", "task_field": "data"}}
    code, out, output, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, out
    assert episodes(output) == [list(range(15)), list(range(15, 30)), list(range(30, 60))]
    assert [e["task"] for e in report["episodes"]] == ["task 0", "task 1", "task 1"]
    assert [e["position"] for e in report["episodes"]] == [0, 1, 2]
    assert report["inputs"][0]["topics"]["/marker"]["used"] == 2
    check_accounting(report)


def test_max_gap_must_be_positive_seconds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write(tmp_path / "r.bag", ROS1, {"/joints": times(0, 5), "/cmd": times(0, 5)})
    code, out, output, _ = convert(tmp_path, capsys, source, {**MAPPING, "max_gap": 0})
    assert code == 2 and "at 'max_gap': expected seconds > 0, got 0" in out, out
    assert not output.exists()
