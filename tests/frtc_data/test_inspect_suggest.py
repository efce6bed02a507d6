"""``frtc-data inspect`` ends with a mapping to start from, which ``convert`` accepts as it is."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import JOINTS, NS, converted_with, header, joint_state

T0 = 1_700_000_000 * NS
STORE = get_typestore(Stores.ROS1_NOETIC)
IMAGE = "sensor_msgs/msg/Image"
POSE = "geometry_msgs/msg/PoseStamped"


def _image(stamp_ns: int, value: int) -> Any:
    data = np.full((32, 32, 3), value, np.uint8).reshape(-1)
    return STORE.types[IMAGE](
        header=header(STORE, stamp_ns),
        height=32,
        width=32,
        encoding="rgb8",
        is_bigendian=0,
        step=96,
        data=data,
    )


def _pose(stamp_ns: int) -> Any:
    t = STORE.types
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return t[POSE](header=header(STORE, stamp_ns), pose=pose)


def _rig(path: Path) -> Path:
    """2 s of a 15 Hz wrist camera, 50 Hz leader and follower arms and an end-effector pose."""
    msgs: list[tuple[str, str, int, Any]] = []
    for i in range(30):
        t = T0 + i * NS // 15
        msgs.append(("/wrist_cam/color/image_raw", IMAGE, t, _image(t, i)))
    for i in range(100):
        t = T0 + i * NS // 50
        msgs.append(("/follower/joint_states", JOINTS, t, joint_state(STORE, t, [i, -i])))
        msgs.append(("/leader/joint_states", JOINTS, t, joint_state(STORE, t, [i + 1, -i])))
        msgs.append(("/ee_pose", POSE, t, _pose(t)))
    connections: dict[str, Any] = {}
    with Ros1Writer(path) as writer:
        for topic, msgtype, log_ns, msg in sorted(msgs, key=lambda m: m[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
            writer.write(connections[topic], log_ns, STORE.serialize_ros1(msg, msgtype))
    return path


@pytest.mark.integration
def test_the_suggested_mapping_names_cameras_state_and_action_and_converts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = _rig(tmp_path / "rig.bag")
    assert main(["inspect", str(bag)]) == 0
    table = capsys.readouterr().out
    assert "mapping to start from" in table
    assert "    observation.images.wrist_cam: {topic: /wrist_cam/color/image_raw}" in table
    assert "    observation.state: [{topic: /follower/joint_states, field: position}]" in table
    assert "    action: [{topic: /leader/joint_states, field: position}]" in table
    assert "  /ee_pose (geometry_msgs/PoseStamped): {topic: /ee_pose, field: pose}" in table
    assert main(["inspect", str(bag), "--json"]) == 0
    suggested = json.loads(capsys.readouterr().out)["suggested_mapping"]
    assert suggested["fps"] == 15
    # the printed YAML is the JSON's mapping, and convert takes it unchanged
    lines = table.split("mapping to start from", 1)[1].split("\n\n", 1)[0].splitlines()[1:]
    assert yaml.safe_load("\n".join(line[2:] for line in lines)) == suggested
    info = converted_with(bag, suggested, tmp_path)
    assert info["total_frames"] == 30
    assert set(info["features"]) >= {"observation.images.wrist_cam", "observation.state"}


def test_no_camera_or_joints_suggests_no_mapping(
    conformance_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = conformance_dir / "evo/nav2_turtlebot.mcap"
    assert main(["inspect", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["suggested_mapping"] is None
    assert main(["inspect", str(path)]) == 0
    table = capsys.readouterr().out
    assert "mapping to start from" not in table
    assert "  /odom (nav_msgs/msg/Odometry): {topic: /odom, field: pose}" in table
