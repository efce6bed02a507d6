"""Readers and ``frtc-data inspect`` on recordings real teams bring: an MCAP channel written
without a schema, and a folder of ROS1 bags passed as one INPUT."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError, RecordingError
from frtc_data.readers.open import open_recording

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
JOINTS = "sensor_msgs/msg/JointState"


def joint_state(store: object, stamp_ns: int, value: float) -> object:
    types = store.types  # type: ignore[attr-defined]
    time = types["builtin_interfaces/msg/Time"](sec=stamp_ns // NS, nanosec=stamp_ns % NS)
    header = types["std_msgs/msg/Header"]
    head = (
        header(seq=0, stamp=time, frame_id="")
        if "seq" in header.__dataclass_fields__
        else header(stamp=time, frame_id="")
    )
    return types[JOINTS](
        header=head,
        name=["j0"],
        position=np.array([value]),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def schemaless_mcap(path: Path) -> Path:
    """A ros2-profile MCAP whose CDR channel has schema id 0 (no schema record)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2", library="test")
        channel = writer.register_channel("/joints", "cdr", 0)
        for i in range(5):
            t = T0 + i * NS // 10
            data = bytes(store.serialize_cdr(joint_state(store, t, i), JOINTS))
            writer.add_message(channel, log_time=t, data=data, publish_time=t)
        writer.finish()
    return path


def test_a_channel_without_schema_says_so_instead_of_an_empty_type(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The error used to read "no definition of  in the recording ...; pass --msg-dir DIR
    holding msg/msg/.msg": an empty type name and a hint that cannot help."""
    path = schemaless_mcap(tmp_path / "noschema.mcap")
    with open_recording(path) as rec:
        assert rec.topics()["/joints"].definition_found is False
        message = next(iter(rec.messages(["/joints"])))
        with pytest.raises(FrtcUserError) as err:
            message.decode()
    text = str(err.value)
    assert text.startswith("cannot decode topic /joints: its channel has no schema"), text
    assert "--msg-dir cannot help" in text and "msg/msg" not in text

    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/joints: no schema, message type unknown (--msg-dir cannot help)" in out


def test_a_folder_of_bags_points_at_its_bags(tmp_path: Path) -> None:
    """A folder of ROS1 bags is not a rosbag2 folder: the error says to pass the bags."""
    store = get_typestore(Stores.ROS1_NOETIC)
    folder = tmp_path / "runs"
    folder.mkdir()
    with Ros1Writer(folder / "run1.bag") as writer:
        connection = writer.add_connection("/joints", JOINTS, typestore=store)
        writer.write(connection, T0, store.serialize_ros1(joint_state(store, T0, 1.0), JOINTS))
    with pytest.raises(RecordingError) as err:
        open_recording(folder)
    assert "it holds ROS1 bags: pass them as INPUTs" in str(err.value)
    assert f"{folder}/*.bag" in str(err.value)
