"""Mapping semantics on rigs as teams record them (bags written by rosbags' own writers):
``relative_to`` between a leader and a follower that list their joints in other orders, a
``/tf`` topic fed by several publishers, indexed field paths, ``relative_to`` an image and a
shift longer than the episode."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.typesys import Stores, get_typestore

from frtc_data.convert.fields import Extractor
from frtc_data.errors import MappingError
from tests.fixtures.ros_messages import NS, header, joint_state, nothing_written, one_line_error
from tests.frtc_data.convert.test_edge_recordings import (
    ROS1,
    ROS2,
    T0,
    column,
    convert,
    write_ros1,
    write_ros2,
)

JOINTS = "sensor_msgs/msg/JointState"
FLOAT = "std_msgs/msg/Float64"
TF = "tf2_msgs/msg/TFMessage"
FOLLOWER = ["shoulder", "elbow", "wrist"]
LEADER = ["wrist", "shoulder", "elbow"]  # the leader's driver lists the same joints otherwise


def so100_messages(frames: int = 20) -> list[tuple[str, str, int, Any]]:
    """A leader-follower pair at 10 Hz: follower joint j of frame i is ``10 j + i``, the
    leader leads by 0.5 on every joint; grippers on their own Float64 topics (100 + i and
    200 + i)."""
    msgs = []
    for i in range(frames):
        t = T0 + i * NS // 10
        follower = {name: 10 * j + i for j, name in enumerate(FOLLOWER)}
        positions = [follower[n] + 0.5 for n in LEADER]
        msgs += [
            ("/follower/joints", JOINTS, t, joint_state(ROS1, t, [follower[n] for n in FOLLOWER])),
            ("/leader/joints", JOINTS, t + 1000, joint_state(ROS1, t + 1000, positions)),
            ("/follower/gripper", FLOAT, t + 2000, ROS1.types[FLOAT](data=100.0 + i)),
            ("/leader/gripper", FLOAT, t + 3000, ROS1.types[FLOAT](data=200.0 + i)),
        ]
    for topic, _, _, msg in msgs:
        if topic.endswith("joints"):
            msg.name = list(LEADER if topic.startswith("/leader") else FOLLOWER)
    return msgs


def dataset(path: Path) -> LeRobotDataset:
    return LeRobotDataset("local/s27", root=path, video_backend="pyav")


def test_relative_to_subtracts_the_same_joint_when_leader_and_follower_orders_differ(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The leader lists [wrist, shoulder, elbow], the follower [shoulder, elbow, wrist]: the
    relative action was leader[k] - follower[k] position by position (wrist - shoulder =
    20.5 on the first value), not the 0.5 the leader leads by on every joint."""
    bag = write_ros1(tmp_path / "so100.bag", so100_messages())
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [{"topic": "/follower/joints", "field": "position"}],
            "action": [
                {
                    "topic": "/leader/joints",
                    "field": "position",
                    "relative_to": "observation.state",
                }
            ],
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    assert code == 0, err
    data = dataset(out)
    assert len(data) == 19  # the leader starts 1 us late: ticks from T0 + 1 us to T0 + 1.9 s
    assert data.meta.features["action"]["names"] == LEADER
    np.testing.assert_array_equal(column(data, "action"), np.full((19, 3), 0.5, np.float32))
    state = column(data, "observation.state")
    expected = np.stack([np.arange(19) + 10 * j for j in range(3)], axis=1)
    np.testing.assert_array_equal(state, expected)


def test_relative_arm_beside_an_absolute_gripper_on_its_own_topic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """State = follower joints + follower gripper (4 values); action = leader joints relative
    to the state's same joints + the leader's gripper as recorded. It was refused ("has 4
    values but ... has 3") with no mapping that could express it."""
    bag = write_ros1(tmp_path / "so100.bag", so100_messages())
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [
                {"topic": "/follower/joints", "field": "position"},
                {"topic": "/follower/gripper", "field": "data"},
            ],
            "action": [
                {
                    "topic": "/leader/joints",
                    "field": "position",
                    "relative_to": "observation.state",
                },
                {"topic": "/leader/gripper", "field": "data"},
            ],
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    assert code == 0, err
    data = dataset(out)
    frames = len(data)
    assert frames == 19  # the leader's gripper starts 3 us late (log clock)
    action = column(data, "action")
    np.testing.assert_array_equal(action[:, :3], np.full((frames, 3), 0.5, np.float32))
    # tick f sits at T0 + 3 us + f / 10 s: the leader gripper's sample f is at or before it
    np.testing.assert_array_equal(action[:, 3], 200.0 + np.arange(frames))
    np.testing.assert_array_equal(column(data, "observation.state")[:, 3], 100 + np.arange(19))


def test_relative_to_joints_that_do_not_match_by_name_or_width_names_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_ros1(tmp_path / "so100.bag", so100_messages(5))
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [
                {"topic": "/follower/joints", "field": "position", "select": [0, 1]}
            ],
            "action": [
                {"topic": "/leader/joints", "field": "position", "relative_to": "observation.state"}
            ],
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    one_line_error(code, err, "relative_to 'observation.state' has 2 values", "has 3", "select")
    nothing_written(out)


def test_relative_to_an_image_feature_is_one_line_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It ended in ``KeyError: SourceRef(...)`` with a traceback."""
    msgs = so100_messages(5)
    for i in range(5):
        t = T0 + i * NS // 10
        pixels = np.full(32 * 48 * 3, 10 * i, np.uint8)
        image = ROS1.types["sensor_msgs/msg/Image"](
            header=header(ROS1, t),
            height=32,
            width=48,
            encoding="rgb8",
            is_bigendian=0,
            step=48 * 3,
            data=pixels,
        )
        msgs.append(("/cam", "sensor_msgs/msg/Image", t, image))
    bag = write_ros1(tmp_path / "cam.bag", msgs)
    mapping = {
        "fps": 10,
        "features": {
            "observation.images.cam": {"topic": "/cam"},
            "action": [
                {
                    "topic": "/leader/joints",
                    "field": "position",
                    "relative_to": "observation.images.cam",
                }
            ],
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    one_line_error(code, err, "relative_to 'observation.images.cam' is an image feature")
    nothing_written(out)


def _transform(child: str, stamp_ns: int, x: float) -> Any:
    types = ROS2.types
    vector = types["geometry_msgs/msg/Vector3"](x=x, y=2.0, z=3.0)
    rotation = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.6, w=0.8)
    transform = types["geometry_msgs/msg/Transform"](translation=vector, rotation=rotation)
    return types["geometry_msgs/msg/TransformStamped"](
        header=header(ROS2, stamp_ns), child_frame_id=child, transform=transform
    )


def tf_messages(together: bool) -> list[tuple[str, str, int, Any]]:
    """/tf at 10 Hz for frames link1 (x = i) and ee (x = 1000 + i): in one message each, or
    from two publishers (link1 at t, ee 50 ms later); /joints at t + 70 ms."""
    msgs = []
    for i in range(20):
        t = T0 + i * NS // 10
        link, ee = _transform("link1", t, float(i)), _transform("ee", t, 1000.0 + i)
        if together:
            msgs.append(("/tf", TF, t, ROS2.types[TF](transforms=[link, ee])))
        else:
            ee.header = header(ROS2, t + NS // 20)
            msgs.append(("/tf", TF, t, ROS2.types[TF](transforms=[link])))
            msgs.append(("/tf", TF, t + NS // 20, ROS2.types[TF](transforms=[ee])))
        late = t + 70_000_000
        msgs.append(("/joints", JOINTS, late, joint_state(ROS2, late, [float(i)])))
    return msgs


TF_MAPPING = {
    "fps": 10,
    "features": {
        "observation.state": [{"topic": "/joints", "field": "position"}],
        "observation.tf": [{"topic": "/tf", "field": "transforms"}],
    },
}


def test_tf_from_several_publishers_is_refused_not_mixed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each tick took whichever frame was published last (here ee, x = 1000 + i, on every
    tick; at other offsets link1, or both in turn) under the name transforms[0]."""
    bag = write_ros2(tmp_path / "tf", tf_messages(together=False))
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, TF_MAPPING)
    one_line_error(
        code,
        err,
        "/tf message 1",
        "frames ee",
        "held link1",
        "map one frame with frame: CHILD_FRAME",
    )
    nothing_written(out)


def test_tf_with_the_same_frames_in_every_message_converts_exactly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_ros2(tmp_path / "tf", tf_messages(together=True))
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, TF_MAPPING)
    assert code == 0, err
    data = dataset(out)
    tf = column(data, "observation.tf")
    assert tf.shape == (19, 14)  # ticks T0 + 70 ms + f / 10 s, up to /tf's last at T0 + 1.9 s
    np.testing.assert_array_equal(tf[:, 0], np.arange(19))
    np.testing.assert_array_equal(tf[:, 7], 1000 + np.arange(19))
    names = data.meta.features["observation.tf"]["names"]
    assert names[7] == "transforms[1].transform.translation.x"
    np.testing.assert_allclose(tf[0, 1:7], [2.0, 3.0, 0.0, 0.0, 0.6, 0.8], rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    ("path", "fix"),
    [
        ("position[0:3]", "use field: position with select: [0, 1, 2]"),
        ("position[-1]", "use field: position with select: [-1]"),
        ("position[1:]", "use field: position with select: [1, 2, 3]"),
        ("position[::2]", "use field: position with select: [0, 2]"),
    ],
)
def test_an_indexed_field_path_names_the_select_to_use(path: str, fix: str) -> None:
    """``position[0:3]`` (how feature names print) only got "did you mean 'position'?"."""
    msg = get_typestore(Stores.ROS2_HUMBLE).types[JOINTS](
        header=header(ROS2, T0),
        name=["a", "b", "c", "d"],
        position=np.arange(4.0),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )
    with pytest.raises(MappingError, match=r"indexes 'position'") as err:
        Extractor("/joints", (path,), None).extract(msg)
    assert fix in str(err.value)


def test_a_shift_longer_than_the_episode_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It said the episode was "shorter than one frame" (it had 5 ticks)."""
    bag = write_ros1(tmp_path / "so100.bag", so100_messages(5))
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [{"topic": "/follower/joints", "field": "position"}],
            "action": {"from": "observation.state", "shift": 8},
        },
    }
    out = tmp_path / "data"
    code, err = convert(tmp_path, capsys, [bag], out, mapping)
    one_line_error(code, err, "its 5 ticks leave no frame", "0 before, 8 after")
    nothing_written(out)
