"""``frame:`` maps one frame of a ``/tf`` fed by several publishers: the transform to that
child frame, from the messages that hold it, on its own stamps.

Before, such a ``/tf`` was refused (the values would switch frames from message to message), so
an end effector's or a base's pose recorded only as tf could not be mapped. The real
recordings are the conformance set's: a TurtleBot's nav2 MCAP (odometry, wheels and amcl on one
``/tf``) and a PR2 bag (``/tf`` with 12 frame sets, the gripper tool frames among them).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import NS, failed_cleanly, header, one_line_error, write_messages

T0 = 1_700_000_000 * NS
TF = "tf2_msgs/msg/TFMessage"


def _convert(tmp_path: Path, recording: Path, features: dict[str, Any], fps: int = 10) -> Path:
    """Convert into ``tmp_path/out`` (its report: ``tmp_path/report.json``)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    mapping = tmp_path / "tf.yaml"
    mapping.write_text(yaml.safe_dump({"fps": fps, "features": features}))
    out = tmp_path / "out"
    argv = ["convert", str(recording), "--mapping", str(mapping), "--output", str(out), "--quiet"]
    assert main([*argv, "--report", str(tmp_path / "report.json")]) == 0
    return out


def _state(out: Path) -> np.ndarray:
    rows = pd.concat(pd.read_parquet(p) for p in sorted((out / "data").rglob("*.parquet")))
    return np.stack(rows["observation.state"].to_numpy())


def _transforms(recording: Path, child: str) -> list[tuple[int, np.ndarray]]:
    """``(header stamp ns, [x y z qx qy qz qw])`` of every transform to ``child`` in ``/tf``."""
    out = []
    with AnyReader([recording]) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf"]
        for conn, _, raw in reader.messages(connections=conns):
            for t in reader.deserialize(raw, conn.msgtype).transforms:
                if t.child_frame_id.strip("/") == child:
                    p, q = t.transform.translation, t.transform.rotation
                    stamp = t.header.stamp.sec * NS + t.header.stamp.nanosec
                    out.append((stamp, np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w])))
    return out


@pytest.mark.integration
def test_one_frame_of_a_shared_tf_is_its_own_stream(conformance_dir: Path, tmp_path: Path) -> None:
    recording = conformance_dir / "evo" / "nav2_turtlebot.mcap"
    features = {
        "observation.state": [{"topic": "/tf", "frame": "base_link"}],
        "action": {"from": "observation.state", "shift": 1},
    }
    out = _convert(tmp_path, recording, features)
    info = json.loads((out / "meta" / "info.json").read_text())
    names = info["features"]["observation.state"]["names"]
    assert names[:3] == [f"transform.translation.{a}" for a in "xyz"] and len(names) == 7
    state = _state(out)
    truth = _transforms(recording, "base_link")
    poses = np.stack([p for _, p in truth])
    # every frame is one of base_link's own transforms (none of the wheels' or amcl's values)
    nearest = np.abs(state[:, None, :] - poses[None].astype(np.float32)).max(axis=2).min(axis=1)
    assert nearest.max() < 1e-6
    assert np.ptp(state[:, 0]) > 0.1  # the robot drives: the pose moves
    report = json.loads((out.parent / "report.json").read_text())
    stream = report["episodes"][0]["streams"][0]
    assert stream["topic"] == "/tf [base_link]" and stream["clock"] == "header"
    # its messages are base_link's (the odometry's), not every /tf message
    assert report["inputs"][0]["topics"]["/tf [base_link]"]["messages"] == len(truth)


@pytest.mark.integration
def test_ros1_frames_with_a_leading_slash_and_a_misspelt_frame(
    conformance_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = conformance_dir / "jsk" / "pr1012_sensors.bag"  # ROS1 tf: "/l_gripper_tool_frame"
    features = {
        "observation.state": [
            {"topic": "/tf", "frame": "l_gripper_tool_frame", "field": "transform.translation"},
            {"topic": "/joint_states", "field": "position", "select": [0, 1]},
        ],
        "action": {"from": "observation.state", "shift": 1},
    }
    state = _state(_convert(tmp_path / "ok", recording, features))
    truth = np.stack([p[:3] for _, p in _transforms(recording, "l_gripper_tool_frame")])
    nearest = np.abs(state[:, None, :3] - truth[None].astype(np.float32)).max(axis=2).min(axis=1)
    assert nearest.max() < 1e-6 and state.shape[1] == 5

    features["observation.state"][0]["frame"] = "l_griper_tool_frame"
    (tmp_path / "bad").mkdir()
    mapping = tmp_path / "bad" / "tf.yaml"
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": features}))
    out = tmp_path / "bad" / "out"
    code = main(["convert", str(recording), "--mapping", str(mapping), "--output", str(out)])
    failed_cleanly(
        code, capsys.readouterr().err, out,
        "topic /tf: no message in", "holds frame 'l_griper_tool_frame'",
        "did you mean '/l_gripper_tool_frame'", "its messages hold the frames /base_bellow_link",
    )  # fmt: skip


def _tf(store: Any, stamp: int, *frames: tuple[str, str, float]) -> Any:
    """A TFMessage of ``(parent, child, x)`` transforms stamped ``stamp``."""
    types = store.types
    out = []
    for parent, child, x in frames:
        transform = types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
            rotation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        out.append(
            types["geometry_msgs/msg/TransformStamped"](
                header=header(store, stamp, parent), child_frame_id=child, transform=transform
            )
        )
    return types[TF](transforms=out)


@pytest.mark.parametrize("ros1", [True, False])
def test_each_frame_takes_its_own_stamps_and_a_reparented_frame_is_refused(
    ros1: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # Noetic's store lacks tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    rows = []
    for i in range(40):  # the arm's publisher at 20 Hz, the base's at 10 Hz, on one /tf
        t = T0 + i * NS // 20
        rows.append((t + NS // 100, "/tf", TF, _tf(store, t, ("base", "ee", 0.01 * i))))
        if i % 2 == 0:
            rows.append((t + NS // 50, "/tf", TF, _tf(store, t, ("odom", "base", 5.0 + i))))
    path = tmp_path / ("tf.bag" if ros1 else "tf2")
    write_messages(path, ros1, store, rows)
    features = {
        "observation.state": [{"topic": "/tf", "frame": "ee"}, {"topic": "/tf", "frame": "base"}],
        "action": {"from": "observation.state", "shift": 1},
    }
    state = _state(_convert(tmp_path / "ok", path, features, fps=10))
    # at tick k (0.1 s apart, from the later first sample) the ee's newest x is 0.01 * 2k and
    # the base's 5 + 2k: each frame from its own messages, on its header stamps
    k = np.arange(len(state))
    np.testing.assert_allclose(state[:, 0], 0.02 * k, atol=1e-6)
    np.testing.assert_allclose(state[:, 7], 5.0 + 2 * k, atol=1e-6)

    rows.append((T0 + 3 * NS, "/tf", TF, _tf(store, T0 + 3 * NS - NS // 10, ("map", "ee", 9.0))))
    moved = write_messages(tmp_path / ("moved.bag" if ros1 else "moved"), ros1, store, rows)
    mapping = tmp_path / "ok" / "tf.yaml"
    out = tmp_path / "moved_out"
    code = main(["convert", str(moved), "--mapping", str(mapping), "--output", str(out)])
    failed_cleanly(
        code, capsys.readouterr().err, out,
        "topic /tf: frame 'ee' is the child of 'base' and, at log time", "of 'map'",
    )  # fmt: skip


def test_frame_on_a_topic_that_is_not_tf_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.fixtures.ros_messages import joint_state

    store = get_typestore(Stores.ROS2_HUMBLE)
    rows = [(T0 + i * NS // 10, "/joints", "sensor_msgs/msg/JointState",
             joint_state(store, T0 + i * NS // 10, [0.1 * i])) for i in range(20)]  # fmt: skip
    path = write_messages(tmp_path / "joints", False, store, rows)
    mapping = tmp_path / "m.yaml"
    features = {"observation.state": {"topic": "/joints", "frame": "ee"}}
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": features}))
    code = main(["convert", str(path), "--mapping", str(mapping), "--output", str(tmp_path / "o")])
    one_line_error(code, capsys.readouterr().err, "topic /joints: frame: picks a transform")
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": {
        "observation.state": {"topic": "/tf", "frame": "/ "}}}))  # fmt: skip
    code = main(["convert", str(path), "--mapping", str(mapping), "--output", str(tmp_path / "o")])
    one_line_error(code, capsys.readouterr().err, "frame must name a child frame")


@pytest.mark.integration
def test_inspect_lists_the_transforms_a_mapping_can_pick(
    conformance_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a frame name was nowhere to be seen before a mapping named it
    recording = str(conformance_dir / "evo" / "nav2_turtlebot.mcap")
    assert main(["inspect", recording, "--json"]) == 0
    topics = {t["name"]: t for t in json.loads(capsys.readouterr().out)["topics"]}
    assert topics["/tf"]["frames"] == [
        "odom -> base_link", "map -> odom", "base_link -> left_wheel", "base_link -> right_wheel"
    ]  # every publisher's (amcl's map -> odom among them)  # fmt: skip
    assert topics["/odom"]["frames"] == []
    assert main(["inspect", recording]) == 0
    text = capsys.readouterr().out
    assert "transforms on /tf (4; a mapping reads one with {topic: /tf, frame: CHILD}):" in text
    assert "  odom -> base_link, map -> odom, base_link -> left_wheel" in text
