"""A robot's own message types with a list of per-motor messages (``MotorState[12]`` in a
Unitree-style ``LowState``), defined only in the recording: ``field: motors.q`` reads that
member of every element."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from frtc_data.cli.main import main
from frtc_data.convert.fields import Extractor
from frtc_data.errors import MappingError
from tests.fixtures.ros_messages import NS, header, nothing_written, one_line_error

T0 = 1_700_000_000 * NS
LOW = "my_robot/msg/LowState"
MOTOR = "float64 q\nfloat64 dq\nbool enabled\n"
LOW_STATE = "std_msgs/Header header\nmy_robot/MotorState[] motors\nfloat32 battery\n"
MOTORS = 3


def _store() -> Any:
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = dict(get_types_from_msg(MOTOR, "my_robot/msg/MotorState"))
    types.update(get_types_from_msg(LOW_STATE, LOW))
    store.register(types)
    return store


def _low_state(store: Any, i: int) -> Any:
    motor = store.types["my_robot/msg/MotorState"]
    t = T0 + i * NS // 10
    motors = [motor(q=10.0 * m + i, dq=-float(i), enabled=m % 2 == 0) for m in range(MOTORS)]
    return store.types[LOW](header=header(store, t), motors=motors, battery=24.0)


def _write(path: Path, storage: StoragePlugin) -> Path:
    """2 s of ``/lowstate`` at 10 Hz; motor ``m`` of message ``i`` has ``q = 10 m + i``."""
    store = _store()
    with Ros2Writer(path, version=9, storage_plugin=storage) as writer:
        connection = writer.add_connection("/lowstate", LOW, typestore=store)
        for i in range(20):
            data = store.serialize_cdr(_low_state(store, i), LOW)
            writer.write(connection, T0 + i * NS // 10, data)
    return path


def _convert(tmp_path: Path, inputs: list[Path], features: dict[str, Any]) -> tuple[int, Path]:
    mapping = tmp_path / "mapping.yaml"
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": features}))
    output = tmp_path / "out"
    args = ["convert", *map(str, inputs), "--mapping", str(mapping), "--output", str(output)]
    return main([*args, "--quiet"]), output


@pytest.mark.integration
@pytest.mark.parametrize(
    "storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP], ids=["db3", "mcap"]
)
def test_a_member_of_every_motor_message_is_one_feature(
    tmp_path: Path, storage: StoragePlugin
) -> None:
    """``motors.q`` is the 12 (here 3) motor positions in order, frame by frame, with the
    definitions taken from the bag alone (no --msg-dir); they used to be refused with a hint
    (``field: [motors[0].q, ...]``) that is itself refused."""
    bag = _write(tmp_path / "bag", storage)
    features = {
        "observation.state": [{"topic": "/lowstate", "field": ["motors.q", "battery"]}],
        "action": [{"topic": "/lowstate", "field": "motors.dq", "select": [0]}],
    }
    code, output = _convert(tmp_path, [bag], features)
    assert code == 0
    dataset = LeRobotDataset("local/lowstate", root=output)
    assert len(dataset) == 20
    for f in range(20):
        row = dataset[f]
        want = [10.0 * m + f for m in range(MOTORS)] + [24.0]
        np.testing.assert_array_equal(row["observation.state"].numpy(), want)
        np.testing.assert_array_equal(row["action"].numpy(), [-float(f)])
    names = json.loads((output / "meta/info.json").read_text())["features"]
    assert names["observation.state"]["names"] == [
        "motors.q[0]",
        "motors.q[1]",
        "motors.q[2]",
        "battery",
    ]


def test_the_hint_for_a_list_of_messages_names_paths_that_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``field: motors`` names ``motors.q`` (a path the mapping accepts), not ``motors[0].q``;
    nothing is written."""
    bag = _write(tmp_path / "bag", StoragePlugin.SQLITE3)
    features = {"observation.state": {"topic": "/lowstate", "field": "motors"}}
    code, output = _convert(tmp_path, [bag], features)
    line = one_line_error(code, capsys.readouterr().err, "field: [motors.q, motors.dq, ...]")
    assert "[0]." not in line.partition("pick")[2]
    nothing_written(output)
    code, _ = _convert(
        tmp_path, [bag], {"observation.state": {"topic": "/lowstate", "field": "motors.qq"}}
    )
    one_line_error(code, capsys.readouterr().err, "motors has no field 'qq'", "did you mean 'q'")


def test_tf_frames_are_checked_on_a_path_through_the_transforms() -> None:
    """``transforms.transform`` of a ``/tf`` fed by two publishers is refused like
    ``transforms``: the feature would switch frames from message to message."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    vec, quat = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Quaternion"]

    def tf(frame: str, x: float) -> Any:
        transform = t["geometry_msgs/msg/Transform"](
            translation=vec(x=x, y=0.0, z=0.0), rotation=quat(x=0.0, y=0.0, z=0.0, w=1.0)
        )
        stamped = t["geometry_msgs/msg/TransformStamped"](
            header=header(store, T0), child_frame_id=frame, transform=transform
        )
        return t["tf2_msgs/msg/TFMessage"](transforms=[stamped])

    extractor = Extractor("/tf", ("transforms.transform",), None)
    np.testing.assert_array_equal(extractor.extract(tf("ee", 1.0)), [1, 0, 0, 0, 0, 0, 1])
    assert extractor.names[0] == "transforms.transform[0].translation.x"
    with pytest.raises(MappingError, match="hold frames wheel but the first message's held ee"):
        extractor.extract(tf("wheel", 2.0))
    with pytest.raises(
        MappingError, match=r"map one frame with frame: CHILD_FRAME \(e.g. frame: ee\)"
    ):
        extractor.extract(tf("wheel", 2.0))


def test_an_indexed_path_into_the_motors_names_the_field_and_select_that_work() -> None:
    """``motors[2].q`` is refused (a field is a path of names) with the fix, which works."""
    message = _low_state(_store(), 7)
    with pytest.raises(MappingError, match=r"use field: motors\.q with select: \[2\]$"):
        Extractor("/lowstate", ("motors[2].q",), None).extract(message)
    np.testing.assert_array_equal(
        Extractor("/lowstate", ("motors.q",), (2,)).extract(message), [27]
    )
