"""``frtc-data inspect`` on a rig whose leader commands the arm with a JointTrajectory and
that records a spacemouse (``sensor_msgs/Joy``), an end-effector ``TransformStamped`` and an
``Int32`` episode counter: the mapping to start from takes the command as the action, names
the numeric topics' fields, and converts as it is."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import NS, converted_with, header, joint_state
from tests.frtc_data.convert.test_command_messages import ARM, TRAJECTORY, trajectory
from tests.frtc_data.convert.test_edge_recordings import ROS1, T0, write_ros1

JOY = "sensor_msgs/msg/Joy"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
INT = "std_msgs/msg/Int32"


def _transform(stamp_ns: int, x: float) -> Any:
    t = ROS1.types
    return t[TRANSFORM](
        header=header(ROS1, stamp_ns),
        child_frame_id="ee",
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
            rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )


def _rig(path: Path) -> Path:
    msgs: list[tuple[str, str, int, Any]] = []
    for i in range(20):
        t = T0 + i * NS // 10
        state = joint_state(ROS1, t, [float(i)] * 3, ARM)
        msgs.append(("/joint_states", "sensor_msgs/msg/JointState", t, state))
        command = trajectory(ROS1, ARM, [[i + 0.5] * 3])
        msgs.append(("/arm_controller/command", TRAJECTORY, t + 1000, command))
        joy = ROS1.types[JOY](
            header=header(ROS1, t),
            axes=np.array([0.1 * i, 0.0], np.float32),
            buttons=np.array([i % 2], np.int32),
        )
        msgs.append(("/spacenav/joy", JOY, t, joy))
        msgs.append(("/ee", TRANSFORM, t, _transform(t, float(i))))
        msgs.append(("/episode", INT, t, ROS1.types[INT](data=3)))
    return write_ros1(path, msgs)


def test_a_trajectory_command_is_the_suggested_action_and_converts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It suggested the next state (``shift: 1``) as the action, and listed neither the Joy,
    the TransformStamped nor the Int32 among the numeric topics."""
    bag = _rig(tmp_path / "rig.bag")
    assert main(["inspect", str(bag)]) == 0
    table = capsys.readouterr().out
    command = "{topic: /arm_controller/command, field: points.positions}"
    assert f"    action: [{command}]" in table
    assert "{topic: /spacenav/joy, field: [axes, buttons]}" in table
    assert "  /ee (geometry_msgs/TransformStamped): {topic: /ee, field: transform}" in table
    assert "{topic: /episode, field: data}" in table
    assert main(["inspect", str(bag), "--json"]) == 0
    suggested = json.loads(capsys.readouterr().out)["suggested_mapping"]
    info = converted_with(bag, suggested, tmp_path)
    assert info["features"]["action"]["names"] == ARM
    assert info["total_frames"] == 19
