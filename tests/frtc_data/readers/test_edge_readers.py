"""Readers and ``frtc-data inspect`` on recordings real teams bring: an MCAP channel written
without a schema, a folder of ROS1 bags passed as one INPUT, rosbag2 zstd compression in
either storage, rows still in sqlite's write-ahead log, an MCAP summary without channels."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError, RecordingError
from frtc_data.readers.open import open_recording

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
JOINTS = "sensor_msgs/msg/JointState"
JOINT_STATE_MSG = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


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
            data = bytes(store.serialize_cdr(joint_state(store, t, float(i)), JOINTS))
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


# --- layouts other writers produce -----------------------------------------------------


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
@pytest.mark.parametrize("mode", [CompressionMode.FILE, CompressionMode.MESSAGE])
def test_rosbag2_zstd_compression_in_both_storages(
    tmp_path: Path, storage: StoragePlugin, mode: CompressionMode
) -> None:
    """rosbag2 mcap storage with ``compression_mode: message`` used to hand out the zstd
    frames as CDR ("Invalid or unsupported CDR encapsulation")."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bag"
    writer = Ros2Writer(path, version=9, storage_plugin=storage)
    writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        connection = writer.add_connection("/joints", JOINTS, typestore=store)
        for i in range(5):
            t = T0 + i * NS // 10
            writer.write(
                connection, t, store.serialize_cdr(joint_state(store, t, float(i)), JOINTS)
            )
    with open_recording(path) as rec:
        got = [(m.log_time_ns, m.decode().position.tolist()) for m in rec.messages()]
    assert got == [(T0 + i * NS // 10, [float(i)]) for i in range(5)]


def test_rows_in_a_write_ahead_log_are_read(tmp_path: Path) -> None:
    """A recorder in sqlite WAL mode (rosbag2's ``resilient`` preset) that has not
    checkpointed keeps its latest rows in ``.db3-wal``; they used to be skipped without a
    word (the file was opened immutable)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    folder = tmp_path / "wal"
    with Ros2Writer(folder, version=9) as writer:
        connection = writer.add_connection("/joints", JOINTS, typestore=store)
        for i in range(3):
            t = T0 + i * NS // 10
            writer.write(
                connection, t, store.serialize_cdr(joint_state(store, t, float(i)), JOINTS)
            )
    (folder / "metadata.yaml").unlink()  # the recorder never closed the bag
    db = folder / "wal.db3"
    recorder = sqlite3.connect(db)
    try:
        recorder.execute("PRAGMA journal_mode=WAL")
        recorder.execute("PRAGMA wal_autocheckpoint=0")
        for i in range(3, 8):
            t = T0 + i * NS // 10
            data = bytes(store.serialize_cdr(joint_state(store, t, float(i)), JOINTS))
            recorder.execute(
                "INSERT INTO messages (topic_id, timestamp, data) VALUES (1, ?, ?)", (t, data)
            )
            recorder.commit()
        before = sorted(p.name for p in folder.iterdir())
        assert (folder / "wal.db3-wal").stat().st_size > 0
        with open_recording(folder) as rec:
            assert rec.topics()["/joints"].count == 8
            values = [m.decode().position[0] for m in rec.messages()]
        assert values == list(range(8))
        assert sorted(p.name for p in folder.iterdir()) == before
    finally:
        recorder.close()


def test_mcap_summary_without_its_channels_is_scanned(tmp_path: Path) -> None:
    """The C++ writer's ``noRepeatedChannels``/``noRepeatedSchemas`` leave channels and
    schemas out of the summary: the file used to read as one with no topics at all."""
    path = tmp_path / "norepeat.mcap"
    store = get_typestore(Stores.ROS2_HUMBLE)
    with path.open("wb") as stream:
        writer = McapWriter(stream, repeat_channels=False, repeat_schemas=False)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(JOINTS, "ros2msg", JOINT_STATE_MSG.encode())
        channel = writer.register_channel("/joints", "cdr", schema)
        for i in range(5):
            t = T0 + i * NS // 10
            data = bytes(store.serialize_cdr(joint_state(store, t, float(i)), JOINTS))
            writer.add_message(channel, log_time=t, data=data, publish_time=t)
        writer.finish()
    with open_recording(path) as rec:
        assert rec.topics()["/joints"].count == 5
        assert rec.topics()["/joints"].definition_found
        assert [m.decode().position[0] for m in rec.messages(["/joints"])] == list(range(5))


def test_a_sqlite3_bag_whose_recorder_was_killed_before_committing_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A recorder killed before its first commit leaves a .db3 with no topics and a rollback
    journal beside it; inspect printed an empty recording with exit 0."""
    import subprocess
    import sys

    folder = tmp_path / "killed"
    script = (
        "import os, sys\n"
        "from pathlib import Path\n"
        "from rosbags.rosbag2 import StoragePlugin, Writer\n"
        "from rosbags.typesys import Stores, get_typestore\n"
        "ts = get_typestore(Stores.ROS2_HUMBLE)\n"
        "w = Writer(Path(sys.argv[1]), version=8, storage_plugin=StoragePlugin.SQLITE3)\n"
        "w.open()\n"
        "c = w.add_connection('/j', 'std_msgs/msg/String', typestore=ts)\n"
        "m = ts.serialize_cdr(ts.types['std_msgs/msg/String'](data='hi'), 'std_msgs/msg/String')\n"
        "for i in range(5):\n"
        "    w.write(c, 1_700_000_000_000_000_000 + i, m)\n"
        "os._exit(0)  # killed: the writer never closes\n"
    )
    subprocess.run([sys.executable, "-c", script, str(folder)], check=True)
    assert not (folder / "metadata.yaml").exists()
    assert main(["inspect", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "holds no topics, and its rollback journal" in err and "record it again" in err
