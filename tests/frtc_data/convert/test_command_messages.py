"""Commands as teleop rigs publish them (bags written by rosbags' own writers): a leader's
``trajectory_msgs/JointTrajectory`` of one point per message, whose ``joint_names`` come in
another order from message to message, a ``JointTrajectoryControllerState`` (a custom type
registered in the recording) with its ``desired`` and ``actual`` points, a planner's
trajectory of many points, and whole messages mapped without a ``field``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from frtc_data.convert.fields import Extractor
from frtc_data.convert.mapping import parse_mapping
from frtc_data.errors import MappingError
from tests.fixtures.ros_messages import NS, header, joint_state, nothing_written, one_line_error
from tests.frtc_data.convert.test_edge_recordings import ROS1, T0, column, convert, write_ros1

JOINTS = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
POINT = "trajectory_msgs/msg/JointTrajectoryPoint"
STATE = "control_msgs/msg/JointTrajectoryControllerState"
ARM = ["shoulder", "elbow", "wrist"]
STATE_MSG = """std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint desired
trajectory_msgs/JointTrajectoryPoint actual
trajectory_msgs/JointTrajectoryPoint error
"""


def point(store: Any, positions: list[float]) -> Any:
    return store.types[POINT](
        positions=np.asarray(positions, np.float64),
        velocities=np.zeros(0),
        accelerations=np.zeros(0),
        effort=np.zeros(0),
        time_from_start=store.types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
    )


def trajectory(store: Any, names: list[str], points: list[list[float]]) -> Any:
    """A JointTrajectory stamped 0 (\"start now\"), as leaders and servo nodes send them."""
    return store.types[TRAJECTORY](
        header=header(store, 0), joint_names=names, points=[point(store, p) for p in points]
    )


def leader_rig(frames: int = 20, points: int = 1) -> list[tuple[str, str, int, Any]]:
    """10 Hz follower joint states (joint j of frame i is ``10 j + i``) and the leader's
    command 0.5 ahead on every joint, its ``joint_names`` reversed on every other message."""
    msgs = []
    for i in range(frames):
        t = T0 + i * NS // 10
        follower = [10.0 * j + i for j in range(3)]
        msgs.append(("/follower/joint_states", JOINTS, t, joint_state(ROS1, t, follower, ARM)))
        names = ARM if i % 2 == 0 else ARM[::-1]
        target = {n: 10.0 * ARM.index(n) + i + 0.5 for n in names}
        command = trajectory(ROS1, names, [[target[n] for n in names]] * points)
        msgs.append(("/arm_controller/command", TRAJECTORY, t + 1000, command))
    return msgs


def test_a_trajectory_command_is_read_by_joint_name_whatever_its_order(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every other message lists the joints reversed: they were written in message order
    (the wrist's target under 'shoulder'), and named points.positions[0..2], so no select or
    relative_to by joint name could reach them."""
    bag = write_ros1(tmp_path / "leader.bag", leader_rig())
    command = {"topic": "/arm_controller/command", "field": "points.positions"}
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": {"topic": "/follower/joint_states", "field": "position"},
            "action": command,
            "observation.command_delta": {**command, "relative_to": "observation.state"},
            "observation.wrist_target": {**command, "select": ["wrist"]},
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    assert code == 0, err
    data = LeRobotDataset("local/cmd", root=out, video_backend="pyav")
    assert len(data) == 19  # the command starts 1 us after the state (log clock: stamp 0)
    assert data.meta.features["action"]["names"] == ARM
    expected = np.stack([10 * j + np.arange(19) + 0.5 for j in range(3)], axis=1)
    np.testing.assert_array_equal(column(data, "action"), expected)
    delta = column(data, "observation.command_delta")
    np.testing.assert_array_equal(delta, np.full((19, 3), 0.5, np.float32))
    np.testing.assert_array_equal(column(data, "observation.wrist_target")[:, 0], expected[:, 2])


def test_a_trajectory_of_many_points_is_refused_naming_what_to_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A planner's 3-point trajectory was flattened into 9 values (all points of a plan as one
    action), and a message with another point count failed as 'changed size'."""
    bag = write_ros1(tmp_path / "planner.bag", leader_rig(5, points=3))
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": {"topic": "/follower/joint_states", "field": "position"},
            "action": {"topic": "/arm_controller/command", "field": "points.positions"},
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    one_line_error(
        code,
        err,
        "/arm_controller/command",
        "'points' holds 3 trajectory points",
        "messages of one point",
        "action: {from: observation.state, shift: 1}",
    )
    nothing_written(out)


def controller_state(
    store: Any, names: list[str], desired: list[float], actual: list[float]
) -> Any:
    return store.types[STATE](
        header=header(store, T0),
        joint_names=names,
        desired=point(store, desired),
        actual=point(store, actual),
        error=point(store, [d - a for d, a in zip(desired, actual, strict=True)]),
    )


def test_a_controller_states_desired_and_actual_points_are_named_by_joint() -> None:
    """``desired.positions`` and ``actual.positions`` were both named by index (no select by
    joint name) and a message listing the joints in another order was read as it came."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(STATE_MSG, STATE))
    first = controller_state(store, ["a", "b"], [1.0, 2.0], [3.0, 4.0])
    later = controller_state(store, ["b", "a"], [20.0, 10.0], [40.0, 30.0])
    both = Extractor("/state", ("desired.positions", "actual.positions"), None)
    np.testing.assert_array_equal(both.extract(first), [1, 2, 3, 4])
    np.testing.assert_array_equal(both.extract(later), [10, 20, 30, 40])
    assert both.names == [
        "a.desired.positions",
        "b.desired.positions",
        "a.actual.positions",
        "b.actual.positions",
    ]
    desired = Extractor("/state", ("desired.positions",), ("b",))
    np.testing.assert_array_equal(desired.extract(first), [2])
    np.testing.assert_array_equal(desired.extract(later), [20])
    assert desired.names == ["b"]


@pytest.mark.parametrize(
    ("msgtype", "fields", "fix"),
    [
        (
            "std_msgs/msg/Float64MultiArray",
            {"data": np.arange(3.0)},
            "field: [layout.data_offset, data]",
        ),
        ("std_msgs/msg/Bool", {"data": True}, "field: [data]"),
        (TRAJECTORY, None, "field: [points.positions]"),
    ],
)
def test_a_whole_message_names_the_numeric_fields_to_map(
    msgtype: str, fields: dict[str, Any] | None, fix: str
) -> None:
    """It offered the message's first two fields, numeric or not (``[layout, data, ...]``,
    ``[header, joint_names, ...]``): following the hint failed again."""
    if fields is None:
        msg = trajectory(ROS1, ARM, [[1.0, 2.0, 3.0]])
    elif msgtype.endswith("MultiArray"):
        layout = ROS1.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        msg = ROS1.types[msgtype](layout=layout, **fields)
    else:
        msg = ROS1.types[msgtype](**fields)
    with pytest.raises(MappingError, match="is a message with fields") as err:
        Extractor("/t", (), None).extract(msg)
    assert fix in str(err.value)


def test_a_velocity_only_joint_state_mapped_by_position_names_the_field_that_has_values(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A velocity-controlled arm's command publishes ``velocity`` with ``position`` empty:
    the error said to drop 'position' from the field list, its only field; it names
    ``field: velocity``, and that mapping converts to the recorded velocities."""
    msgs = []
    for i in range(10):
        t = T0 + i * NS // 10
        msg = joint_state(ROS1, t, [], ARM)
        msg.velocity = np.asarray([0.1 * i, -0.1 * i, 1.0])
        msgs.append(("/velocity_cmd", JOINTS, t, msg))
        msgs.append(("/joint_states", JOINTS, t, joint_state(ROS1, t, [float(i)] * 3, ARM)))
    bag = write_ros1(tmp_path / "vel.bag", msgs)
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": {"topic": "/joint_states", "field": "position"},
            "action": {"topic": "/velocity_cmd", "field": "position"},
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    one_line_error(code, err, "/velocity_cmd", "'position' has no values", "map field: velocity")
    nothing_written(out)
    mapping["features"]["action"]["field"] = "velocity"  # type: ignore[index]
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    assert code == 0, err
    data = LeRobotDataset("local/vel", root=out, video_backend="pyav")
    assert data.meta.features["action"]["names"] == ARM
    np.testing.assert_allclose(column(data, "action")[:, 0], 0.1 * np.arange(10), atol=1e-6)


def test_the_docs_mappings_for_common_rigs_load() -> None:
    """docs/convert.md's "Mappings for common rigs" block is a mapping convert accepts."""
    docs = (Path(__file__).parents[3] / "docs/convert.md").read_text()
    block = docs.split("### Mappings for common rigs", 1)[1].split("```yaml", 1)[1]
    spec = parse_mapping({"fps": 10, **yaml.safe_load(block.split("```", 1)[0])})
    assert spec.feature("action").sources[0].fields == ("points.positions",)
    assert len(spec.features) == 11
