"""``frtc-train record-rollouts``: the policy's asynchronous rollouts, recorded like teleop."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from validation_factory import write_models

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim.replay import load_episodes
from frtc_train.cli.main import main as frtc_train


@pytest.mark.integration
def test_rollouts_convert_and_replay_exactly(tmp_path: Path, capsys) -> None:
    policy, _ = write_models(tmp_path / "models")
    out = tmp_path / "rollouts"
    argv = ["record-rollouts", str(policy), "--episodes", "2", "--output", str(out), "--size",
            "32", "32", "--execute", "4", "--delays", "1", "4", "--quiet"]  # fmt: skip
    assert frtc_train(argv) == 0
    assert "recorded 2 policy rollouts" in capsys.readouterr().out
    summary = json.loads((out / "record_sim.json").read_text())
    assert [Path(e["path"]).name for e in summary["episodes"]] == [
        "episode_000000.mcap", "episode_000001.mcap",
    ]  # fmt: skip
    dataset = tmp_path / "dataset"
    inputs = sorted(str(p) for p in out.glob("episode_*"))
    assert frtc_data(["convert", *inputs, "--preset", "frtc-sim", "--output", str(dataset),
                      "--quiet"]) == 0  # fmt: skip
    # the leader stream holds the executed actions: replaying them reproduces every state
    assert frtc_data(["replay", str(dataset)]) == 0
    assert "max state error 0 rad" in capsys.readouterr().out
    episode = load_episodes(dataset, [0])[0]
    assert len(episode.actions) == summary["episodes"][0]["frames"]
    assert np.isfinite(episode.actions).all()


def test_delays_beyond_the_chunk_are_refused(tmp_path: Path, capsys) -> None:
    policy, _ = write_models(tmp_path / "models")
    argv = ["record-rollouts", str(policy), "--episodes", "1", "--output", str(tmp_path / "o"),
            "--execute", "4", "--delays", "1", "6"]  # fmt: skip
    assert frtc_train(argv) == 2
    assert "d_max <= K = 4" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
