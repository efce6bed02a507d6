"""``frtc-data convert`` on recordings other teams' rigs and tools produce, written with
rosbags' own writers: a recorder on simulation time whose simulator is reset mid-recording,
a rosbag2 folder from Dashing/Eloquent (metadata version 3), a mapped topic that the
recording lists but never recorded on, and a ``select`` by joint name on a topic whose
first message holds other joints."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import JOINTS, NS, failed_cleanly, joint_state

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

Msg = tuple[str, str, int, Any]  # topic, type, log time (ns), message


def write(path: Path, store: Any, msgs: list[Msg], empty: tuple[Msg, ...] = ()) -> Path:
    """Messages in the order given (the order a recorder wrote them), as ROS1 or rosbag2.

    ``empty``: topics (and types) that get a connection but no message.
    """
    ros1 = store is ROS1
    writer: Any = Ros1Writer(path) if ros1 else Ros2Writer(path, version=9)
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    connections: dict[str, Any] = {}
    with writer:
        for topic, msgtype, _log, _msg in (*empty, *msgs):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for topic, msgtype, log_ns, msg in msgs:
            writer.write(connections[topic], log_ns, serialize(msg, msgtype))
    return path


def arm(store: Any, times_ns: list[int], first_value: int = 0) -> list[Msg]:
    """/joints (value i) and /cmd (100 + i) at ``times_ns``, stamped with their log times."""
    msgs: list[Msg] = []
    for i, t in enumerate(times_ns, start=first_value):
        msgs.append(("/joints", JOINTS, t, joint_state(store, t, [i], ["j0"])))
        msgs.append(("/cmd", JOINTS, t, joint_state(store, t, [100 + i], ["j0"])))
    return msgs


def convert(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], source: Path, mapping: dict[str, Any]
) -> tuple[int, str, Path]:
    path = tmp_path / "mapping.yaml"
    path.write_text(yaml.safe_dump(mapping))
    output = tmp_path / "out"
    args = ["convert", str(source), "--mapping", str(path), "--output", str(output), "--quiet"]
    code = main(args)
    return code, capsys.readouterr().err, output


def state_column(output: Path) -> np.ndarray:
    dataset = LeRobotDataset("local/foreign", root=output, video_backend="pyav")
    return np.array(
        [float(dataset[i]["observation.state"].reshape(-1)[0]) for i in range(len(dataset))]
    )


# --- a recorder on simulation time whose simulator is reset ------------------------------


@pytest.mark.parametrize("store", [ROS1, ROS2], ids=["ros1", "rosbag2"])
@pytest.mark.parametrize("clock", ["header", "log"])
def test_a_recorder_clock_reset_mid_recording_is_refused_on_both_clocks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], store: Any, clock: str
) -> None:
    """Sim time 0.5-3.4 s, then the simulator resets and the recorder (use_sim_time) writes
    0.1-3.0 s again, in its log times and headers alike. Sorted by time the two runs used to
    interleave silently into one episode (values 30, 0, 31, 1, ...)."""
    before = [NS // 2 + i * NS // 10 for i in range(30)]
    after = [NS // 10 + i * NS // 10 for i in range(30)]
    msgs = arm(store, before) + arm(store, after, first_value=30)
    source = write(tmp_path / ("sim.bag" if store is ROS1 else "sim"), store, msgs)
    code, err, output = convert(tmp_path, capsys, source, {**MAPPING, "clock": clock})
    line = failed_cleanly(code, err, output, "go back 3.300 s", "reset", "split the recording")
    assert "log time 0.100000000 s" in line


def test_chunks_written_out_of_time_order_still_convert(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A later stretch written first (a tool that writes blocks out of order) is not a reset:
    the two stretches do not overlap in time, so sorting them is right."""
    early = [T0 + i * NS // 10 for i in range(30)]
    late = [T0 + 3 * NS + i * NS // 10 for i in range(30)]
    msgs = arm(ROS1, late, first_value=30) + arm(ROS1, early)
    code, err, output = convert(tmp_path, capsys, write(tmp_path / "r.bag", ROS1, msgs), MAPPING)
    assert code == 0, err
    np.testing.assert_array_equal(state_column(output), np.arange(60))


# --- rosbag2 metadata from Dashing / Eloquent --------------------------------------------


def test_metadata_version_3_paths_under_the_recorded_folder_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before metadata version 4, ``relative_file_paths`` began with the bag folder's name
    (``my_bag/my_bag_0.db3``); such a folder, renamed or not, failed as "lists ... which is
    missing"."""
    times = [T0 + i * NS // 10 for i in range(30)]
    new = write(tmp_path / "new_bag", ROS2, arm(ROS2, times))
    old = tmp_path / "rosbag2_2020_01_01-00_00_00"
    old.mkdir()
    shutil.copy(new / "new_bag.db3", old / "rosbag2_2020_01_01-00_00_00_0.db3")
    meta = yaml.safe_load((new / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["version"] = 3
    info["relative_file_paths"] = [f"{old.name}/{old.name}_0.db3"]
    for key in ("files", "custom_data", "ros_distro"):
        info.pop(key)
    (old / "metadata.yaml").write_text(yaml.safe_dump(meta))
    renamed = old.rename(tmp_path / "run1")  # the entry's folder name no longer matches
    code, err, output = convert(tmp_path, capsys, renamed, MAPPING)
    assert code == 0, err
    np.testing.assert_array_equal(state_column(output), np.arange(30))


# --- a mapped topic that was never recorded on -------------------------------------------


def test_a_mapped_topic_without_messages_names_the_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    times = [T0 + i * NS // 10 for i in range(30)]
    joints = [m for m in arm(ROS2, times) if m[0] == "/joints"]
    source = write(tmp_path / "rec", ROS2, joints, empty=(("/cmd", JOINTS, 0, None),))
    code, err, output = convert(tmp_path, capsys, source, MAPPING)
    failed_cleanly(
        code, err, output, "'/cmd' has no messages", "remove it from the mapping", "/joints"
    )


def test_a_split_on_topic_without_messages_points_at_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    times = [T0 + i * NS // 10 for i in range(30)]
    source = write(tmp_path / "rec", ROS2, arm(ROS2, times), empty=(("/marker", STRING, 0, None),))
    mapping = {**MAPPING, "episodes": {"split_on": "/marker"}}
    code, err, output = convert(tmp_path, capsys, source, mapping)
    failed_cleanly(code, err, output, "'/marker' has no messages", "drop episodes:")


# --- select by joint name ----------------------------------------------------------------


def test_a_select_name_missing_from_the_first_message_is_read_from_its_own_messages(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A gripper driver and an arm driver on one /joint_states: the first message is the
    gripper's. The arm joints used to be refused ("select name 'shoulder' not found"); they
    are read from the arm driver's messages (tests/frtc_data/convert/test_merged_joint_states.py
    covers the merge)."""
    msgs: list[Msg] = []
    for i in range(30):
        t = T0 + i * NS // 10
        msgs.append(("/joints", JOINTS, t, joint_state(ROS2, t, [0.5], ["grip"])))
        arm_joints = joint_state(ROS2, t + 1000, [i, -i], ["shoulder", "elbow"])
        msgs.append(("/joints", JOINTS, t + 1000, arm_joints))
        msgs.append(("/cmd", JOINTS, t, joint_state(ROS2, t, [i], ["j0"])))
    mapping: dict[str, Any] = {
        "fps": 10,
        "features": {
            "observation.state": [
                {"topic": "/joints", "field": "position", "select": ["shoulder", "elbow"]}
            ],
            "action": [{"topic": "/cmd", "field": "position"}],
        },
    }
    code, err, output = convert(tmp_path, capsys, write(tmp_path / "rec", ROS2, msgs), mapping)
    assert code == 0, err
    np.testing.assert_array_equal(state_column(output), np.arange(29))  # from the arm at +1 us
