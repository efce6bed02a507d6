"""frtc-data replay on datasets made by users: joints stored in another order are read by name,
a robot_type that names no built-in scene and a foreign initial state are refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim import (
    JOINT_NAMES,
)
from frtc_data.sim.replay import replay_dataset
from tests.fixtures.sim_teleop import teleop_frames

Frames = dict[str, np.ndarray]
REVERSED = list(reversed(JOINT_NAMES))  # wrist, lift, elbow, shoulder


@pytest.fixture(scope="module")
def frames() -> Frames:
    """One push teleop episode as dataset columns (state, absolute action, success, initial)."""
    return teleop_frames(0, 0)


def _write(
    root: Path,
    frames: Frames,
    *,
    names: list[str] | None = None,
    robot_type: str | None = "frtc_sim_push",
) -> Path:
    """One episode through LeRobot's own writer; ``names`` (default the arm's order) label the
    state and action columns, which hold the joints in that order."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = names if names is not None else list(JOINT_NAMES)
    order = [list(JOINT_NAMES).index(n) if n in JOINT_NAMES else i for i, n in enumerate(names)]
    columns = {**frames}
    for key in ("observation.state", "action"):
        columns[key] = frames[key][:, order]
    features = {
        key: {"dtype": "float32", "shape": (values.shape[1],), "names": None}
        for key, values in columns.items()
    }
    for key in ("observation.state", "action"):
        features[key]["names"] = names
    dataset = LeRobotDataset.create(
        "frtc/user-replay", fps=30, features=features, root=root, robot_type=robot_type
    )
    for f in range(len(columns["action"])):
        dataset.add_frame({**{k: v[f] for k, v in columns.items()}, "task": "push"})
    dataset.save_episode()
    dataset.finalize()
    return root


def test_joints_stored_in_another_order_are_replayed_by_name(
    tmp_path: Path, frames: Frames
) -> None:
    """A dataset whose state and action hold the joints as [wrist, lift, elbow, shoulder]
    (``select`` in a mapping, or LeRobot's writer) replays exactly: its names say the order."""
    root = _write(tmp_path / "reversed", frames, names=REVERSED)
    (result,) = replay_dataset(root)
    assert result.max_error.max() == 0.0
    assert result.recorded_success and result.success_reproduced


def test_names_that_mix_the_arms_joints_with_others_are_refused(
    tmp_path: Path, frames: Frames, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _write(tmp_path / "mixed", frames, names=["shoulder", "elbow", "lift", "gripper"])
    capsys.readouterr()  # LeRobot's writer prints progress
    assert frtc_data(["replay", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "names the joints ['shoulder', 'elbow', 'lift', 'gripper']" in err
    assert "select" in err


@pytest.mark.parametrize("robot_type", ["my_sim", None])
def test_a_robot_type_of_no_built_in_scene_is_refused_not_replayed_as_absolute(
    tmp_path: Path, frames: Frames, capsys: pytest.CaptureFixture[str], robot_type: str | None
) -> None:
    """Relative actions replayed in a guessed (absolute) scene miss by radians and look like a
    bad conversion; replay says which robot_type it cannot place instead."""
    relative = {**frames, "action": frames["action"] - frames["observation.state"]}
    root = _write(tmp_path / "foreign", relative, robot_type=robot_type)
    capsys.readouterr()  # LeRobot's writer prints progress
    assert frtc_data(["replay", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"robot_type {robot_type!r}" in err and "frtc_sim_push_relative" in err
    assert "Traceback" not in err


def test_an_initial_state_of_another_width_is_named(
    tmp_path: Path, frames: Frames, capsys: pytest.CaptureFixture[str]
) -> None:
    short = {**frames, "sim.initial_state": frames["sim.initial_state"][:, :9]}
    root = _write(tmp_path / "short", short)
    capsys.readouterr()  # LeRobot's writer prints progress
    assert frtc_data(["replay", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert "episode 0: 'sim.initial_state' is 9 wide" in err


@pytest.mark.integration
def test_a_recording_converted_with_a_select_in_another_order_replays_exactly(
    tmp_path: Path,
) -> None:
    """record-sim -> convert with the preset and a mapping whose select reverses the joints ->
    replay reproduces every state (it used to compare shoulder with wrist: errors of radians)."""
    rec, data = tmp_path / "rec", tmp_path / "data"
    assert frtc_data(["record-sim", "--episodes", "1", "--output", str(rec), "--quiet"]) == 0
    select = f"select: [{', '.join(REVERSED)}]"
    mapping = tmp_path / "reversed.yaml"
    mapping.write_text(
        "features:\n"
        f"  observation.state: [{{topic: /follower/joint_states, field: position, {select}}}]\n"
        f"  action: [{{topic: /leader/joint_states, field: position, {select}}}]\n"
        "  sim.success: [{topic: /sim/success, field: data}]\n"
        "  sim.initial_state: [{topic: /sim/initial_state, field: data, latched: true}]\n"
    )  # the overlay's features replace the preset's: no cameras (replay reads none)
    inputs = [str(p) for p in sorted(rec.glob("episode_*"))]
    argv = ["convert", *inputs, "--preset", "frtc-sim", "--mapping", str(mapping)]
    assert frtc_data([*argv, "--output", str(data), "--quiet"]) == 0
    info = json.loads((data / "meta" / "info.json").read_text())
    assert info["features"]["observation.state"]["names"] == REVERSED
    assert frtc_data(["replay", str(data), "--tolerance", "0"]) == 0
