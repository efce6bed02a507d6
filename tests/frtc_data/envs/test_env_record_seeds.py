"""``record-env`` keeps only the expert's successful episodes, so its summary says which seed
each dataset episode reset with: after a dropped episode, dataset episode ``j`` is not seed
``seed + j``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frtc_data.cli.main import main
from frtc_data.cli.record_env import summary_path
from frtc_data.envs import make_env

pytestmark = pytest.mark.integration


def test_the_summary_names_the_seed_of_each_kept_episode(tmp_path: Path) -> None:
    """soccer-v3's expert misses seed 0 and solves seed 1: the one dataset episode is seed 1's
    (replaying its actions from reset(seed=1) reproduces its states and succeeds)."""
    pytest.importorskip("metaworld")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "soccer"
    argv = ["record-env", "--env", "metaworld:soccer-v3", "--episodes", "2", "--seed", "0"]
    assert main([*argv, "--size", "32", "32", "--output", str(out), "--quiet"]) == 0
    summary = json.loads(summary_path(out).read_text())
    assert summary["episodes_kept"] == 1 and summary["seeds"] == [1]
    frames = LeRobotDataset("local/soccer", root=out).hf_dataset
    states = np.stack([np.asarray(s) for s in frames["observation.state"]])
    actions = np.stack([np.asarray(a) for a in frames["action"]])
    with make_env("metaworld:soccer-v3", render=False) as env:
        obs = env.reset(seed=summary["seeds"][0])
        for state, action in zip(states, actions, strict=True):
            np.testing.assert_allclose(obs.state, state, atol=1e-6)
            obs = env.step(action)
        assert obs.success
