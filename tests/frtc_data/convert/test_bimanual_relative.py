"""A bimanual rig of two arms of one model (both publish joints ``j1, gripper``): each arm's
leader minus its own follower, ``relative_to: observation.state`` on both arms' sources."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from tests.fixtures.ros_messages import JOINTS, NS, joint_state
from tests.frtc_data.convert.test_edge_recordings import ROS1, T0, column, convert, write_ros1

ARM = ["j1", "gripper"]
LEAD = {"/left/leader": 10.0, "/right/leader": 20.0}  # the leader's lead on each arm
BASE = {"/left/follower": 1.0, "/right/follower": 2.0}


def _relative(source: str) -> dict[str, str]:
    """``source``'s positions minus the state's values of the same arm."""
    return {"topic": source, "field": "position", "relative_to": "observation.state"}


MAPPING = {
    "fps": 10,
    "features": {
        "observation.state": [
            {"topic": "/left/follower", "field": "position"},
            {"topic": "/right/follower", "field": "position"},
        ],
        "action": [_relative("/left/leader"), _relative("/right/leader")],
    },
}


def _recording(path: Path) -> Path:
    """Each arm's follower at ``BASE + i`` and its leader ``LEAD`` ahead (plus ``0.5`` on the
    gripper), 10 Hz for 1 s."""
    msgs = []
    for i in range(11):
        t = T0 + i * NS // 10
        for topic, base in BASE.items():
            msgs.append((topic, JOINTS, t, joint_state(ROS1, t, [base + i, base], ARM)))
        for (topic, lead), base in zip(LEAD.items(), BASE.values(), strict=True):
            values = [base + i + lead, base + lead + 0.5]
            msgs.append((topic, JOINTS, t, joint_state(ROS1, t, values, ARM)))
    return write_ros1(path, msgs)


def test_each_arms_action_is_its_leader_minus_its_own_follower(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code, err = convert(tmp_path, capsys, [_recording(tmp_path / "arms.bag")], out, MAPPING)
    assert code == 0, err
    data = LeRobotDataset("local/arms", root=out, video_backend="pyav")
    action = column(data, "action")
    assert action.shape[1] == 4
    np.testing.assert_allclose(action, np.tile([10.0, 10.5, 20.0, 20.5], (len(action), 1)))
