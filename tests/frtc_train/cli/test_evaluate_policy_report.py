"""``frtc-train evaluate-policy --report``: a report path that cannot be written is refused
before any episode runs, and the report is written whole."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.demo import DemoEncoderConfig
from frtc_train.cli.main import main as frtc_train
from frtc_train.policies.demo_policy.model import (
    DemoPolicyConfig,
    DemoPolicyNet,
    save_demo_policy,
)

CAMERAS = ["observation.images.scene", "observation.images.wrist"]


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained demo policy for the sim's shapes (state and action 4, 32x32 frames)."""
    torch.manual_seed(0)
    encoder = DemoEncoderConfig(cameras=CAMERAS, image_size=[16, 16], grid=[4, 4], dim=8,
                                widths=[8, 8])  # fmt: skip
    config = DemoPolicyConfig(state_dim=4, action_dim=4, chunk_size=6, keypoints=4, pooled=4,
                              context=16, hidden=32, depth=2, num_steps=5,
                              frame_size=[32, 32])  # fmt: skip
    stats = {
        "state_mean": torch.zeros(4), "state_std": torch.ones(4),
        "flow_mean": torch.zeros(6, 4), "flow_std": torch.full((6, 4), 0.1),
        "aux_mean": torch.zeros(0), "aux_std": torch.ones(0),
    }  # fmt: skip
    folder = tmp_path_factory.mktemp("policy") / "model"
    save_demo_policy(DemoPolicyNet(encoder, config, stats), folder)
    return folder


def _evaluate(policy: Path, *extra: str) -> int:
    argv = ["evaluate-policy", str(policy), "--episodes", "1", "--max-seconds", "0.2"]
    return frtc_train([*argv, "--execute", "3", "--quiet", *extra])


def test_a_report_that_is_a_folder_is_refused_before_any_episode(
    policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # every episode ran, then the report ended in an IsADirectoryError traceback (exit 1)
    assert _evaluate(policy, "--report", str(tmp_path)) == 2
    captured = capsys.readouterr()
    assert "sync success" not in captured.out  # refused before the episodes
    assert captured.err.strip() == (
        f"frtc-train: error: --report {tmp_path} is a folder: pass a file name, "
        f"e.g. {tmp_path}/eval.json"
    )
    blocker = tmp_path / "notes.txt"
    blocker.write_text("mine\n")
    assert _evaluate(policy, "--report", str(blocker / "eval.json")) == 2
    assert f"{blocker} is a file, not a folder" in capsys.readouterr().err
    assert blocker.read_text() == "mine\n"


def test_the_report_holds_the_printed_numbers_and_nothing_half_written(
    policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    report = tmp_path / "runs" / "eval.json"
    assert _evaluate(policy, "--report", str(report)) == 0
    printed = capsys.readouterr().out
    summary = json.loads(report.read_text())["summary"]
    wins, n = summary["successes"], summary["episodes"]
    assert f"sync success {wins}/{n} = {100 * summary['success_rate']:.1f} %" in printed
    assert sorted(p.name for p in report.parent.iterdir()) == ["eval.json"]  # no temp file
