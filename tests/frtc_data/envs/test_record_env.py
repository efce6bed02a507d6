"""``frtc-data record-env``: scripted MetaWorld experts as a LeRobot v3 dataset that replays.

Needs ``pip install frtc[metaworld]``; builds MetaWorld envs, so ``integration``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frtc_data.cli.main import main

pytestmark = pytest.mark.integration
ENV = "metaworld:push-v3"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("metaworld")
    out = tmp_path_factory.mktemp("record-env") / "mw"
    argv = ["record-env", "--env", ENV, "--episodes", "2", "--output", str(out)]
    assert main([*argv, "--size", "32", "32", "--seed", "3", "--noise", "0.05", "--quiet"]) == 0
    return out


def test_dataset_layout(dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("frtc/mw", root=dataset)
    assert ds.fps == 80 and ds.meta.robot_type == "sawyer_metaworld_relative_eef"
    assert ds.meta.features["observation.images.corner2"]["shape"] == (32, 32, 3)
    assert ds.meta.features["action"]["names"] == ["dx", "dy", "dz", "gripper"]
    assert ds.num_episodes == 2
    frame = ds[0]
    assert frame["observation.images.corner2"].shape == (3, 32, 32)
    assert frame["task"] == "Push the puck to a goal"
    summary = json.loads(dataset.with_name("mw.record_env.json").read_text())
    assert summary["episodes_kept"] == 2 and summary["frames"] == ds.num_frames
    assert summary["render_ms_per_frame"] > 0 and summary["physics_ms_per_step"] > 0


def test_stored_actions_replay_to_success(dataset: Path) -> None:
    """Episode 1 reset with seed 3 + 1 and the stored float32 actions: the same states, and
    success on the last one."""
    import pandas as pd

    from frtc_data.envs import make_env

    rows = pd.concat(pd.read_parquet(p) for p in sorted((dataset / "data").rglob("*.parquet")))
    episode = rows[rows["episode_index"] == 1]
    actions = np.stack(episode["action"].to_numpy())
    states = np.stack(episode["observation.state"].to_numpy())
    assert np.abs(actions).max() <= 1.0
    with make_env(ENV, image_size=(32, 32), render=False) as env:
        obs = env.reset(seed=4)
        for t, action in enumerate(actions):
            np.testing.assert_array_equal(obs.state.astype(np.float32), states[t])
            assert not obs.success
            obs = env.step(action)
        assert obs.success


def test_bad_requests_fail_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = ["--output", str(tmp_path / "x")]
    assert main(["record-env", "--env", "libero:libero_10", "--episodes", "1", *out]) == 2
    assert main(["record-env", "--env", ENV, "--episodes", "0", *out]) == 2
    assert main(["record-env", "--env", ENV, "--episodes", "1", "--size", "24", "24", *out]) == 2
    err = capsys.readouterr().err
    assert "--episodes must be at least 1" in err and "crashes on smaller frames" in err
    assert "needs LeRobot's LIBERO extra (hf-libero" in err and "Traceback" not in err


def test_bad_seeds_and_cameras_fail_before_any_worker(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """With --workers 2 these used to crash a pool worker (a traceback, or BrokenProcessPool);
    a camera named twice used to store every frame twice, out of step with the states."""
    argv = ["record-env", "--env", ENV, "--episodes", "2", "--workers", "2", "--size", "32", "32"]
    argv += ["--output", str(tmp_path / "x")]
    with pytest.raises(SystemExit) as stop:  # argparse refuses it (tests/frtc_data/test_cli_seeds)
        main([*argv, "--seed", "-1"])
    assert stop.value.code == 2
    assert main([*argv, "--cameras", "nope"]) == 2
    assert main([*argv, "--cameras", "corner2", "corner2"]) == 2
    err = capsys.readouterr().err
    assert "--seed: must be a non-negative integer, got '-1'" in err
    assert "unknown MetaWorld camera 'nope'" in err and "name a camera twice" in err
    assert "Traceback" not in err and not (tmp_path / "x").exists()


def test_an_expert_that_never_succeeds_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """soccer-v3's expert misses with seed 0 (400 steps): the one line names the expert and
    the seeds (it used to blame a mapping's topics), and no dataset is left behind."""
    out = tmp_path / "soccer"
    argv = ["record-env", "--env", "metaworld:soccer-v3", "--episodes", "1", "--seed", "0"]
    assert main([*argv, "--size", "32", "32", "--output", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "the scripted expert solved none of the 1 episode(s) of metaworld:soccer-v3" in err
    assert "seeds 0..0, 400 steps each" in err and "mapping" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_quiet_prints_nothing(tmp_path: Path) -> None:
    # FFmpeg printed "[mp4 @ 0x...] Starting second pass: moving the moov atom ..." for every
    # episode appended to a video file (the second on)
    import subprocess
    import sys

    pytest.importorskip("metaworld")
    argv = ["record-env", "--env", ENV, "--episodes", "2", "--size", "32", "32", "--quiet"]
    done = subprocess.run(
        [sys.executable, "-m", "frtc_data.cli.main", *argv, "--output", str(tmp_path / "mw")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-800:]
    assert done.stdout == "" and done.stderr == ""
