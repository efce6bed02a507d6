"""frtc-data replay: a correct dataset replays to float32 precision, a misaligned one does not."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.errors import FrtcUserError
from frtc_data.sim.replay import replay_dataset
from tests.fixtures.sim_teleop import teleop_frames

Frames = dict[str, np.ndarray]


def _teleop_frames(seed: int, index: int) -> Frames:
    """One teleop episode as dataset columns, sampled as the converter samples a recording."""
    return teleop_frames(seed, index)


def _write_dataset(root: Path, episodes: list[Frames], fps: int = 30) -> Path:
    """Write ``episodes`` with LeRobot's own writer (no cameras: replay needs none)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = {"observation.state": ["shoulder", "elbow", "lift", "wrist"]}
    features = {
        key: {"dtype": "float32", "shape": (values.shape[1],), "names": names.get(key)}
        for key, values in episodes[0].items()
    }
    features["action"]["names"] = names["observation.state"]
    dataset = LeRobotDataset.create(
        "frtc/sim-replay", fps=fps, features=features, root=root, robot_type="frtc_sim_push"
    )
    for frames in episodes:
        for f in range(len(frames["action"])):
            dataset.add_frame({**{k: v[f] for k, v in frames.items()}, "task": "push"})
        dataset.save_episode()
    dataset.finalize()
    return root


def _shift_actions(frames: Frames, shift: int) -> Frames:
    """Actions moved ``shift`` frames against everything else (the episode loses |shift| frames)."""
    n = len(frames["action"])
    keep = slice(0, n - shift) if shift > 0 else slice(-shift, n)
    moved = slice(shift, n) if shift > 0 else slice(0, n + shift)
    out = {key: values[keep] for key, values in frames.items()}
    out["action"] = frames["action"][moved]
    return out


@pytest.fixture(scope="module")
def episodes() -> list[Frames]:
    return [_teleop_frames(0, 0), _teleop_frames(0, 1)]


@pytest.fixture(scope="module")
def correct_dataset(tmp_path_factory: pytest.TempPathFactory, episodes: list[Frames]) -> Path:
    return _write_dataset(tmp_path_factory.mktemp("replay") / "ok", episodes)


def test_correct_dataset_replays_exactly(correct_dataset: Path) -> None:
    results = replay_dataset(correct_dataset)
    assert [r.index for r in results] == [0, 1]
    for result in results:
        assert result.max_error.max() < 1e-6
        assert result.recorded_success and result.success_reproduced


@pytest.mark.parametrize("shift", [1, -1])
def test_actions_shifted_by_one_frame_show_a_clearly_larger_error(
    tmp_path: Path, episodes: list[Frames], correct_dataset: Path, shift: int
) -> None:
    shifted = _write_dataset(tmp_path / "shifted", [_shift_actions(e, shift) for e in episodes])
    good = max(r.max_error.max() for r in replay_dataset(correct_dataset))
    bad = replay_dataset(shifted)
    worst = max(r.max_error.max() for r in bad)
    assert worst > 0.01  # radians
    assert worst > 1000 * max(good, 1e-7)
    assert min(float(r.mean_error[:2].mean()) for r in bad) > 1e-3


def test_cli_reports_per_episode_and_summary(
    correct_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    report = tmp_path / "replay.json"
    argv = ["replay", str(correct_dataset), "--episodes", "1", "--report", str(report)]
    assert frtc_data([*argv, "--tolerance", "1e-5"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("episode 1:") and "reproduced" in out[0]
    assert out[-1].startswith("replayed 1 episodes") and "success reproduced in 1/1" in out[-1]
    data = json.loads(report.read_text())
    assert data["episodes"][0]["episode_index"] == 1
    assert set(data["episodes"][0]["max_error"]) == {"shoulder", "elbow", "lift", "wrist"}


def test_cli_tolerance_fails_a_shifted_dataset(tmp_path: Path, episodes: list[Frames]) -> None:
    shifted = _write_dataset(tmp_path / "shifted", [_shift_actions(episodes[0], 1)])
    assert frtc_data(["replay", str(shifted), "--tolerance", "1e-3", "--quiet"]) == 1


def test_unknown_episode_and_foreign_dataset_are_user_errors(
    correct_dataset: Path, tmp_path: Path
) -> None:
    with pytest.raises(FrtcUserError, match="episode 9 is not in"):
        replay_dataset(correct_dataset, [9])
    frames = {k: v for k, v in _teleop_frames(0, 0).items() if k != "sim.initial_state"}
    foreign = _write_dataset(tmp_path / "foreign", [frames])
    with pytest.raises(FrtcUserError, match=r"sim\.initial_state"):
        replay_dataset(foreign)
    with pytest.raises(FrtcUserError, match="not a LeRobot v3 dataset"):
        replay_dataset(tmp_path)


@pytest.mark.integration
def test_demo_records_converts_and_replays_exactly(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frtc_data.cli.sim_demo import main as demo

    assert demo([str(tmp_path), "--episodes", "2", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "success reproduced in 2/2" in out and "replay reproduces the dataset" in out
    replay = json.loads((tmp_path / "replay.json").read_text())
    assert all(max(e["max_error"].values()) < 1e-6 for e in replay["episodes"])
    recorded = json.loads((tmp_path / "recordings" / "record_sim.json").read_text())
    dataset = LeRobotDataset("frtc/sim", root=tmp_path / "dataset", video_backend="pyav")
    assert dataset.num_episodes == 2
    assert dataset.meta.episodes[0]["length"] == recorded["episodes"][0]["frames"]
    item = dataset[0]
    np.testing.assert_allclose(
        item["sim.initial_state"].numpy(), recorded["episodes"][0]["initial_state"], rtol=0, atol=0
    )
    assert tuple(item["observation.images.scene"].shape) == (3, 96, 96)


def test_parallel_replay_equals_serial(correct_dataset: Path) -> None:
    serial = replay_dataset(correct_dataset)
    parallel = replay_dataset(correct_dataset, workers=2)
    assert [r.to_dict() for r in parallel] == [r.to_dict() for r in serial]
