"""Field extraction from decoded messages: paths, geometry flattening, names, select, errors."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from frtc_data.convert.fields import Extractor
from frtc_data.convert.joints import merge
from frtc_data.errors import MappingError

T = get_typestore(Stores.ROS2_HUMBLE).types


def header(sec: int = 1) -> object:
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0), frame_id="w"
    )


def vec(x: float, y: float, z: float, kind: str = "Vector3") -> object:
    return T[f"geometry_msgs/msg/{kind}"](x=x, y=y, z=z)


def pose() -> object:
    quat = T["geometry_msgs/msg/Quaternion"](x=0.1, y=0.2, z=0.3, w=0.9)
    return T["geometry_msgs/msg/Pose"](position=vec(1, 2, 3, "Point"), orientation=quat)


def twist() -> object:
    return T["geometry_msgs/msg/Twist"](linear=vec(4, 5, 6), angular=vec(7, 8, 9))


def odometry() -> object:
    cov = np.zeros(36)
    return T["nav_msgs/msg/Odometry"](
        header=header(),
        child_frame_id="base",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(), covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist(), covariance=cov),
    )


def extract(
    msg: object, fields: tuple[str, ...] = (), select=None
) -> tuple[list[float], list[str]]:
    ex = Extractor("/t", fields, select)
    values = ex.extract(msg)
    assert values.dtype == np.float32
    return [round(float(v), 4) for v in values], ex.names


def test_pose_point_quaternion_twist_flatten() -> None:
    assert extract(pose())[0] == [1, 2, 3, 0.1, 0.2, 0.3, 0.9]
    assert extract(pose(), ("position",)) == ([1, 2, 3], ["position.x", "position.y", "position.z"])
    assert extract(pose(), ("orientation",))[0] == [0.1, 0.2, 0.3, 0.9]
    assert extract(twist())[0] == [4, 5, 6, 7, 8, 9]


def test_stamped_and_with_covariance_unwrap() -> None:
    stamped = T["geometry_msgs/msg/PoseStamped"](header=header(), pose=pose())
    assert extract(stamped)[0] == [1, 2, 3, 0.1, 0.2, 0.3, 0.9]
    odom = odometry()
    assert extract(odom, ("pose",))[0] == [
        1,
        2,
        3,
        0.1,
        0.2,
        0.3,
        0.9,
    ]  # PoseWithCovariance -> Pose
    assert extract(odom, ("pose.pose",))[0] == extract(odom, ("pose",))[0]
    assert extract(odom, ("twist.twist",))[0] == [4, 5, 6, 7, 8, 9]
    assert len(extract(odom, ("pose.covariance",))[0]) == 36
    with pytest.raises(MappingError, match="pick numeric ones"):
        extract(odom)  # pose and twist: ambiguous


def test_joint_state_names_select_by_index_and_name() -> None:
    js = T["sensor_msgs/msg/JointState"](
        header=header(), name=["a", "b", "c"], position=np.array([1.0, 2.0, 3.0]),
        velocity=np.array([4.0, 5.0, 6.0]), effort=np.zeros(0),
    )  # fmt: skip
    assert extract(js, ("position",)) == ([1, 2, 3], ["a", "b", "c"])
    assert extract(js, ("position",), (2, 0)) == ([3, 1], ["c", "a"])
    assert extract(js, ("position",), ("b",)) == ([2], ["b"])
    assert extract(js, ("position", "velocity"), (-1,)) == ([6], ["c.velocity"])
    with pytest.raises(MappingError, match="out of range"):
        extract(js, ("position",), (3,))
    missing = Extractor("/t", ("position",), ("bb",))
    missing.extract(js)  # another publisher on the topic may name it: checked after pass 1
    assert missing.merged is not None
    one = (np.zeros((1, 1), np.float32), np.zeros(1, np.int64), np.zeros(1, np.intp))
    with pytest.raises(MappingError, match="did you mean 'b'"):
        merge(missing.merged, *one, np.zeros(1, np.int64))


def joints(names: list[str], position: list[float], velocity: list[float] | None = None):
    return T["sensor_msgs/msg/JointState"](
        header=header(), name=names, position=np.array(position),
        velocity=np.array(velocity if velocity is not None else position) * 10,
        effort=np.zeros(0),
    )  # fmt: skip


def test_a_joint_order_that_changes_is_read_by_name_into_the_first_order() -> None:
    ex = Extractor("/joints", ("position", "velocity"), None)
    first = ex.extract(joints(["a", "b", "c"], [1, 2, 3]))
    later = ex.extract(joints(["c", "a", "b"], [3.5, 1.5, 2.5]))
    again = ex.extract(joints(["a", "b", "c"], [1.25, 2.25, 3.25]))
    assert ex.names == ["a.position", "b.position", "c.position", "a.velocity", "b.velocity",
                        "c.velocity"]  # fmt: skip
    np.testing.assert_allclose(first, [1, 2, 3, 10, 20, 30])
    np.testing.assert_allclose(later, [1.5, 2.5, 3.5, 15, 25, 35])
    np.testing.assert_allclose(again, [1.25, 2.25, 3.25, 12.5, 22.5, 32.5])
    chosen = Extractor("/joints", ("position",), ("c", "a"))
    chosen.extract(joints(["a", "b", "c"], [1, 2, 3]))
    np.testing.assert_allclose(chosen.extract(joints(["b", "c", "a"], [2, 3, 1])), [3, 1])


def test_other_joints_empty_fields_and_unnamed_values_are_errors() -> None:
    ex = Extractor("/joints", ("position",), None)
    ex.extract(joints(["a", "b", "c"], [1, 2, 3]))
    with pytest.raises(MappingError, match=r"changed between messages \(missing: c; new: d\)"):
        ex.extract(joints(["a", "b", "d"], [1, 2, 3]))
    empty = T["sensor_msgs/msg/JointState"](
        header=header(), name=["a", "b"], position=np.array([1.0, 2.0]),
        velocity=np.zeros(0), effort=np.zeros(0),
    )  # fmt: skip
    with pytest.raises(MappingError, match="field 'velocity' has no values in the first"):
        extract(empty, ("position", "velocity"))
    short = T["sensor_msgs/msg/JointState"](
        header=header(), name=["a", "b", "c"], position=np.array([1.0, 2.0]),
        velocity=np.zeros(0), effort=np.zeros(0),
    )  # fmt: skip
    assert extract(short, ("position",)) == ([1, 2], ["position[0]", "position[1]"])
    twice = Extractor("/joints", ("position",), None)  # a repeated name cannot be reordered
    twice.extract(joints(["a", "a", "b"], [1, 2, 3]))
    assert twice.names == ["a", "a", "b"]
    with pytest.raises(MappingError, match="changed between messages"):
        twice.extract(joints(["a", "b", "a"], [1, 3, 2]))
    with pytest.raises(MappingError, match="3 joints but 'position' has 2 values"):
        extract(short, ("position",), ("a",))


def test_a_joint_added_later_is_named_and_a_select_leaves_it_out() -> None:
    """A gripper joint that appears mid-recording used to fail with "changed size from 2 to 3
    values", naming neither the joint nor a way out, even with a select by name."""
    ex = Extractor("/joints", ("position",), None)
    ex.extract(joints(["a", "b"], [1, 2]))
    with pytest.raises(MappingError, match=r"\(missing: none; new: grip\); to keep the first "
                       r"message's joints add select: \[a, b\]"):  # fmt: skip
        ex.extract(joints(["b", "grip", "a"], [2, 9, 1]))
    with pytest.raises(MappingError, match=r"\(missing: b; new: none\); map one joint set"):
        ex.extract(joints(["a"], [1]))
    chosen = Extractor("/joints", ("position", "velocity"), ("b.position", "a.velocity"))
    chosen.extract(joints(["a", "b"], [1, 2]))
    later = chosen.extract(joints(["grip", "b", "a"], [9, 2.5, 1.5]))
    np.testing.assert_allclose(later, [2.5, 15])
    empty = T["sensor_msgs/msg/JointState"](
        header=header(), name=["a", "b"], position=np.array([1.0, 2.0]),
        velocity=np.zeros(0), effort=np.zeros(0),
    )  # fmt: skip
    with pytest.raises(MappingError, match="lists 2 joints but 'velocity' has 0 values"):
        chosen.extract(empty)


def test_dicts_bools_ints_and_lists_of_paths() -> None:
    msg = {
        "x": 1,
        "flag": True,
        "n": np.uint8(7),
        "arr": [1.5, 2.5],
        "inner": {"linear": {"x": 1, "y": 2, "z": 3}, "angular": {"x": 0, "y": 0, "z": 1}},
    }
    assert extract(msg, ("x", "flag", "n", "arr")) == (
        [1, 1, 7, 1.5, 2.5],
        ["x", "flag", "n", "arr[0]", "arr[1]"],
    )
    assert extract(msg, ("inner",))[0] == [1, 2, 3, 0, 0, 1]
    assert extract(msg, ("inner.linear.z",)) == ([3], ["inner.linear.z"])


def test_errors_name_the_field_and_suggest() -> None:
    with pytest.raises(MappingError, match=r"has no field 'positon' \(did you mean 'position'"):
        extract(pose(), ("positon",))
    with pytest.raises(MappingError, match="text"):
        extract({"s": "hello"}, ("s",))
    ex = Extractor("/t", ("arr",), None)
    ex.extract({"arr": [1, 2]})
    with pytest.raises(MappingError, match="changed size from 2 to 3"):
        ex.extract({"arr": [1, 2, 3]})


def test_list_of_messages_flattens_in_order() -> None:
    msg = {"points": [{"x": 1, "y": 2, "z": 3}, {"x": 4, "y": 5, "z": 6}]}
    values, names = extract(msg, ("points",))
    assert values == [1, 2, 3, 4, 5, 6] and names[3] == "points[1].x"
