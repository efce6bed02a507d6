"""Publishers on two computers whose clocks disagree: their header stamps put streams that
happened together seconds apart on the grid. The conversion goes ahead (the stamps may be
right), but the summary says so."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import JOINTS, NS, joint_state

T0 = 1_700_000_000 * NS
STORE = get_typestore(Stores.ROS2_HUMBLE)
MAPPING = {
    "fps": 10,
    "features": {
        "observation.state": [{"topic": "/joints", "field": "position"}],
        "action": [{"topic": "/cmd", "field": "position"}],
    },
}


def _bag(path: Path, cmd_behind_ns: int) -> Path:
    """5 s of /joints and /cmd at 10 Hz, logged together; /cmd stamped ``cmd_behind_ns``
    before its log time (its computer's clock is behind)."""
    with Ros2Writer(path, version=9) as writer:
        joints = writer.add_connection("/joints", JOINTS, typestore=STORE)
        cmd = writer.add_connection("/cmd", JOINTS, typestore=STORE)
        for i in range(50):
            t = T0 + i * NS // 10
            state = joint_state(STORE, t + 2_000_000, [i])
            command = joint_state(STORE, t - cmd_behind_ns, [100 + i])
            writer.write(joints, t, STORE.serialize_cdr(state, JOINTS))
            writer.write(cmd, t + 1, STORE.serialize_cdr(command, JOINTS))
    return path


def _summary(tmp_path: Path, capsys: pytest.CaptureFixture[str], bag: Path) -> str:
    mapping = tmp_path / "mapping.yaml"
    mapping.write_text(yaml.safe_dump(MAPPING))
    output = tmp_path / f"out_{bag.name}"
    assert main(["convert", str(bag), "--mapping", str(mapping), "--output", str(output)]) == 0
    return capsys.readouterr().out


@pytest.mark.integration
def test_streams_whose_stamps_disagree_by_seconds_are_warned_of(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _summary(tmp_path, capsys, _bag(tmp_path / "skewed", 2 * NS))
    warnings = [line for line in out.splitlines() if "warning:" in line]
    assert len(warnings) == 1, out
    line = warnings[0]
    assert "the header stamps of /joints run 2.002 s ahead of /cmd's" in line
    assert "median skew +2.0 ms vs -2000.0 ms" in line and "clock: log" in line


@pytest.mark.integration
def test_ordinary_latency_is_not_warned_of(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _summary(tmp_path, capsys, _bag(tmp_path / "synced", 40_000_000))
    assert "warning:" not in out, out
