"""One ``/joint_states`` topic fed by several publishers (an arm driver and a gripper driver,
each with its own joints and rate), written with rosbags' own writers: a ``select`` by name
over both is merged per joint (each joint from the latest message that names it), with the
same tick, hold and staleness rules as any stream, on either clock. What cannot be resolved
is refused with one line: a name no message carries, a joint two publishers report with
different values, a publisher without capture stamps on the header clock."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import JOINTS, NS, failed_cleanly, joint_state

T0 = 1_700_000_000 * NS
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ARM = [f"joint{i}" for i in range(1, 7)]
FPS = 30

Msg = tuple[str, int, int, list[str], list[float]]  # topic, log ns, stamp ns, names, positions


def write(path: Path, fmt: str, msgs: list[Msg]) -> Path:
    """``msgs`` in the order given, as a ROS1 bag, a rosbag2 sqlite3 or a rosbag2 MCAP."""
    store = ROS1 if fmt == "ros1" else ROS2
    if fmt == "ros1":
        writer: Any = Ros1Writer(path)
    else:
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Ros2Writer(path, version=9, storage_plugin=plugin)
    serialize = store.serialize_ros1 if fmt == "ros1" else store.serialize_cdr
    connections: dict[str, Any] = {}
    with writer:
        for topic, log_ns, stamp_ns, names, position in msgs:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, JOINTS, typestore=store)
            payload = serialize(joint_state(store, stamp_ns, position, names), JOINTS)
            writer.write(connections[topic], log_ns, payload)
    return path


def arm_value(joint: int, t_ns: int) -> float:
    return round(0.1 * joint + 0.5 * np.sin((t_ns - T0) / NS + joint), 6)


def grip_value(t_ns: int) -> float:
    return round(0.02 + 0.01 * np.sin(3 * (t_ns - T0) / NS), 6)


def rig(
    topic: str = "/joint_states",
    seconds: float = 2.0,
    arm_hz: int = 100,
    grip_hz: int = 15,
    offset: float = 0.0,
    stamp_lag_ns: int = 3_000_000,
) -> list[Msg]:
    """An arm driver (``ARM`` at ``arm_hz``) and a gripper driver (``finger_joint`` at
    ``grip_hz``, started 7 ms later) on one topic, headers ``stamp_lag_ns`` before the log
    time; ``offset`` is added to every value (a leader arm's)."""
    msgs: list[Msg] = []
    for i in range(int(seconds * arm_hz)):
        t = T0 + i * NS // arm_hz
        values = [arm_value(j, t) + offset for j in range(1, 7)]
        msgs.append((topic, t, t - stamp_lag_ns, ARM, values))
    for i in range(int(seconds * grip_hz)):
        t = T0 + 7_000_000 + i * NS // grip_hz
        msgs.append((topic, t, t - stamp_lag_ns, ["finger_joint"], [grip_value(t) + offset]))
    return sorted(msgs, key=lambda m: m[1])


def expected(msgs: list[Msg], topic: str, names: list[str], ticks: np.ndarray, header: bool):
    """Per tick and name, the value of the latest message of ``topic`` at or before the tick
    that names it (stable in log order for equal stamps)."""
    out = np.full((ticks.size, len(names)), np.nan)
    for k, name in enumerate(names):
        samples = [
            (m[2] if header else m[1], m[4][m[3].index(name)])
            for m in msgs
            if m[0] == topic and name in m[3]
        ]
        samples.sort(key=lambda s: s[0])
        stamps = np.array([s[0] for s in samples])
        values = np.array([s[1] for s in samples])
        pos = np.searchsorted(stamps, ticks, side="right") - 1
        assert (pos >= 0).all()
        out[:, k] = values[pos]
    return out


def convert(tmp_path: Path, capsys: Any, source: Path, mapping: dict[str, Any], quiet=True):
    path = tmp_path / "mapping.yaml"
    path.write_text(yaml.safe_dump(mapping))
    output, report = tmp_path / "out", tmp_path / "report.json"
    args = ["convert", str(source), "--mapping", str(path), "--output", str(output)]
    code = main([*args, "--report", str(report), *(["--quiet"] if quiet else [])])
    out = capsys.readouterr()
    rep = json.loads(report.read_text()) if code == 0 else None
    return code, out.err, out.out, output, rep


def column(output: Path, key: str) -> np.ndarray:
    dataset = LeRobotDataset("local/merged", root=output, video_backend="pyav")
    return np.stack([dataset[i][key].numpy() for i in range(len(dataset))])


def ticks_of(report: dict[str, Any], episode: int = 0) -> np.ndarray:
    ep = report["episodes"][episode]
    f = np.arange(ep["frames"], dtype=np.int64)
    return ep["start_ns"] + (2 * f * NS + FPS) // (2 * FPS)


STATE = {"topic": "/joint_states", "field": "position", "select": [*ARM, "finger_joint"]}


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
@pytest.mark.parametrize("clock", ["header", "log"])
def test_an_arm_and_a_gripper_on_one_topic_are_merged_per_joint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str, clock: str
) -> None:
    """Used to be refused: "select name 'finger_joint' not found in the first message ...
    is not merged". Every frame holds each joint's latest sample at or before its tick."""
    msgs = rig()
    source = write(tmp_path / ("r.bag" if fmt == "ros1" else "r"), fmt, msgs)
    mapping = {"fps": FPS, "clock": clock, "features": {"observation.state": STATE}}
    code, err, _, output, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, err
    names = [*ARM, "finger_joint"]
    ticks = ticks_of(report)
    want = expected(msgs, "/joint_states", names, ticks, header=clock == "header")
    got = column(output, "observation.state")
    np.testing.assert_allclose(got, want.astype(np.float32), rtol=0, atol=0)
    # the grid starts once both publishers have been heard from (the gripper, 7 ms later)
    lag = 3_000_000 if clock == "header" else 0
    assert ticks[0] == T0 + 7_000_000 - lag
    stream = report["episodes"][0]["streams"][0]
    sets = stream["joint_sets"]
    assert sets["merged_from"] == 2, sets
    assert "merged from 2 publishers' joint sets" in sets["note"]
    assert [s["joints"] for s in sets["sets"]] == [ARM, ["finger_joint"]]
    assert [s["messages"] for s in sets["sets"]] == [200, 30]
    assert stream["stale_ticks"] == 0, stream
    info = json.loads((output / "meta" / "info.json").read_text())
    assert info["features"]["observation.state"]["names"] == names
    topic = report["inputs"][0]["topics"]["/joint_states"]
    assert topic["messages"] == 230 == topic["used"] + sum(topic["unused"].values())
    assert stream["used"] > ticks.size  # arm and gripper messages both land in frames


def test_the_summary_says_the_topic_was_merged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write(tmp_path / "r.bag", "ros1", rig())
    mapping = {"fps": FPS, "features": {"observation.state": STATE}}
    code, err, out, _, _ = convert(tmp_path, capsys, source, mapping, quiet=False)
    assert code == 0, err
    note = "merged from 2 publishers' joint sets: [joint1, joint2, joint3, joint4, joint5, joint6]"
    assert f"{note} 200 messages; [finger_joint] 30 messages" in out, out


def test_relative_to_and_shift_on_merged_topics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A leader and a follower, each an arm plus a gripper on one topic, the leader's
    joints listed in another order: leader minus follower per joint name, and the next
    state by shift."""
    follower = rig("/follower/joint_states")
    leader = [
        (t, log, stamp, names[::-1], values[::-1])
        for t, log, stamp, names, values in rig("/leader/joint_states", offset=0.25)
    ]
    msgs = sorted(follower + leader, key=lambda m: m[1])
    source = write(tmp_path / "r", "mcap", msgs)
    follow = {**STATE, "topic": "/follower/joint_states"}
    lead = {
        "topic": "/leader/joint_states",
        "field": "position",
        "select": ["finger_joint", *ARM[::-1]],
        "relative_to": "observation.state",
    }
    mapping = {
        "fps": FPS,
        "features": {
            "observation.state": follow,
            "action": lead,
            "observation.next_state": {"from": "observation.state", "shift": 1},
        },
    }
    code, err, _, output, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, err
    ticks = ticks_of(report)
    names = [*ARM, "finger_joint"]
    state = expected(msgs, "/follower/joint_states", names, ticks, True)
    full = np.append(ticks, ticks[-1] + NS // FPS)  # the tick after the last frame
    later = expected(msgs, "/follower/joint_states", names, full, True)[1:]
    lead_names = ["finger_joint", *ARM[::-1]]
    leads = expected(msgs, "/leader/joint_states", lead_names, ticks, True)
    f32 = np.float32  # pass 1 reads float32; the difference is taken in float64
    relative = leads.astype(f32) - state[:, [names.index(n) for n in lead_names]].astype(f32)
    np.testing.assert_allclose(column(output, "observation.state"), state, atol=0)
    np.testing.assert_allclose(column(output, "action"), relative.astype(f32), atol=0)
    np.testing.assert_allclose(column(output, "action"), 0.25, atol=1e-5)  # the leader's offset
    np.testing.assert_allclose(column(output, "observation.next_state"), later, atol=0)


def test_a_name_no_message_carries_lists_the_joints_of_every_publisher(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write(tmp_path / "r.bag", "ros1", rig())
    state = {**STATE, "select": [*ARM, "finger_joitn"]}
    code, err, _, output, _ = convert(
        tmp_path, capsys, source, {"fps": FPS, "features": {"observation.state": state}}
    )
    line = failed_cleanly(code, err, output, "select name 'finger_joitn' is in none of its")
    assert "did you mean 'finger_joint'" in line and "joint1, joint2" in line, line
    assert "[finger_joint] (30 messages)" in line, line


def test_a_publisher_of_zeros_for_a_driven_joint_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A joint_state_publisher left running publishes every joint as 0 at 10 Hz beside the
    drivers: per-joint latest would flip the gripper between its value and 0."""
    msgs = rig()
    names = [*ARM, "finger_joint"]
    for i in range(20):
        t = T0 + 50_000_000 + i * NS // 10
        msgs.append(("/joint_states", t, t, names, [0.0] * 7))
    source = write(tmp_path / "r", "sqlite3", sorted(msgs, key=lambda m: m[1]))
    code, err, _, output, _ = convert(
        tmp_path, capsys, source, {"fps": FPS, "features": {"observation.state": STATE}}
    )
    failed_cleanly(
        code,
        err,
        output,
        "is named by two publishers' joint sets that disagree",
        "record the drivers on separate topics",
    )


def test_a_joint_two_publishers_report_alike_is_merged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A gripper driver that also republishes the gripper joint with the arm's (same value):
    not ambiguous, each tick takes whichever message is latest."""
    msgs = [m for m in rig() if m[3] == ARM]
    for i in range(30):
        t = T0 + 7_000_000 + i * NS // 15
        msgs.append(("/joint_states", t, t - 3_000_000, ["finger_joint"], [grip_value(t)]))
    both = [
        (topic, log, stamp, [*names, "finger_joint"], [*values, grip_value(log)])
        for topic, log, stamp, names, values in msgs[:200]
    ]  # the arm driver reports the gripper too, sampled at its own time
    msgs = sorted(both + msgs[200:], key=lambda m: m[1])
    source = write(tmp_path / "r.bag", "ros1", msgs)
    mapping = {"fps": FPS, "features": {"observation.state": STATE}}
    code, err, _, output, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, err
    ticks = ticks_of(report)
    want = expected(msgs, "/joint_states", [*ARM, "finger_joint"], ticks, True)
    np.testing.assert_allclose(column(output, "observation.state"), want, atol=0)


def test_a_publisher_that_appears_mid_recording_and_one_that_leaves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """First the arm driver alone; after 0.5 s a second driver takes over joint6 and the
    gripper (the arm driver stops naming joint6): read by name until then, merged after."""
    msgs: list[Msg] = []
    for i in range(200):
        t = T0 + i * NS // 100
        names = [*ARM, "finger_joint"] if i < 50 else ARM[:5]
        values = [arm_value(j, t) for j in range(1, 7)] + [grip_value(t)]
        msgs.append(("/joint_states", t, t, names, values[: len(names)]))
        if i >= 50 and i % 4 == 0:
            msgs.append(
                (
                    "/joint_states",
                    t + 1,
                    t + 1,
                    ["joint6", "finger_joint"],
                    [arm_value(6, t + 1), grip_value(t + 1)],
                )
            )
    source = write(tmp_path / "r", "mcap", msgs)
    mapping = {"fps": FPS, "features": {"observation.state": STATE}}
    code, err, _, output, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, err
    ticks = ticks_of(report)
    want = expected(msgs, "/joint_states", [*ARM, "finger_joint"], ticks, True)
    np.testing.assert_allclose(column(output, "observation.state"), want, atol=0)
    sets = report["episodes"][0]["streams"][0]["joint_sets"]
    assert sets["merged_from"] == 3 and [s["messages"] for s in sets["sets"]] == [50, 150, 37]


def test_a_gripper_driver_without_stamps_on_the_header_clock_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Its messages would be left out as unstamped, and the gripper never seen; clock: log
    converts it."""
    msgs = [
        (t, log, 0 if names == ["finger_joint"] else stamp, names, v)
        for t, log, stamp, names, v in rig()
    ]
    source = write(tmp_path / "r.bag", "ros1", msgs)
    mapping: dict[str, Any] = {"fps": FPS, "features": {"observation.state": STATE}}
    code, err, _, output, _ = convert(tmp_path, capsys, source, mapping)
    failed_cleanly(code, err, output, "'finger_joint'", "no capture stamp", "with clock: log")
    code, err, _, output, report = convert(tmp_path, capsys, source, {**mapping, "clock": "log"})
    assert code == 0, err
    want = expected(msgs, "/joint_states", [*ARM, "finger_joint"], ticks_of(report), False)
    np.testing.assert_allclose(column(output, "observation.state"), want, atol=0)


def test_a_gripper_that_goes_quiet_makes_stale_ticks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The gripper driver stops after 1 s while the arm runs on: held and counted as stale
    (the grid ends at the gripper's last sample, as at any stream's end, so it stops there)."""
    msgs = [m for m in rig(seconds=3.0) if m[3] == ARM or m[1] < T0 + NS or m[1] > T0 + 2 * NS]
    source = write(tmp_path / "r.bag", "ros1", msgs)
    mapping = {"fps": FPS, "features": {"observation.state": STATE}}
    code, err, _, output, report = convert(tmp_path, capsys, source, mapping)
    assert code == 0, err
    stream = report["episodes"][0]["streams"][0]
    # ~1 s without a gripper sample, minus max_age (3 ticks)
    assert 25 <= stream["stale_ticks"] <= 30, stream
    want = expected(msgs, "/joint_states", [*ARM, "finger_joint"], ticks_of(report), True)
    np.testing.assert_allclose(column(output, "observation.state"), want, atol=0)
