"""``frtc-train evaluate-policy --option KEY=VALUE``: a VLA's builder options, as ``validate``
takes them, recorded in the ``--report`` summary.

Before: evaluate-policy built the policy with no options, so a pi0.5 whose prompt tokenizer
lives elsewhere (``tokenizer=DIR``) stopped with "pass tokenizer=DIR", which no option of it
could do. A tiny random pi0.5 (``frtc_train.testing.tiny_vla``) with its tokenizer moved out,
episodes of a few steps; the ``--env`` run needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from frtc_train.cli.main import main

SHORT = ["--episodes", "2", "--execute", "4", "--max-seconds", "0.05", "--quiet"]


def _moved_pi05(root: Path, cameras: list[str]) -> tuple[Path, Path]:
    """``(checkpoint, tokenizer)``: a pi0.5 whose prompt tokenizer was moved out of it."""
    from frtc_train.testing.tiny_vla import build_tiny_pi05

    layout: dict[str, Any] = {"cameras": cameras, "image_shape": (3, 24, 24)}
    layout |= {"state_dim": 4, "action_dim": 4}
    checkpoint = build_tiny_pi05(root / "pi05", **layout)
    return checkpoint, (checkpoint / "tokenizer").rename(root / "paligemma")


def _summary(report: Path) -> dict[str, Any]:
    summary: dict[str, Any] = json.loads(report.read_text())["summary"]
    return summary


def test_an_option_reaches_the_vla(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    checkpoint, tokenizer = _moved_pi05(tmp_path, ["observation.images.scene"])
    argv = ["evaluate-policy", str(checkpoint), "--backend", "pi05", *SHORT]
    assert main(argv) == 2
    assert "pass tokenizer=DIR" in capsys.readouterr().err
    report = tmp_path / "eval.json"
    option = ["--option", f"tokenizer={tokenizer}", "--option", "dtype=float32"]
    assert main([*argv, *option, "--report", str(report)]) == 0
    summary = _summary(report)
    assert summary["policy_options"] == {"tokenizer": str(tokenizer), "dtype": "float32"}
    assert summary["episodes"] == 2
    assert main([*argv, "--option", "task=push"]) == 2
    assert "pass --task instead" in capsys.readouterr().err


@pytest.mark.integration  # two spawned workers each import torch and LeRobot (~30 s)
def test_every_worker_builds_the_vla_with_the_options(tmp_path: Path) -> None:
    checkpoint, tokenizer = _moved_pi05(tmp_path, ["observation.images.scene"])
    report = tmp_path / "eval.json"
    argv = ["evaluate-policy", str(checkpoint), "--backend", "pi05", *SHORT]
    argv += ["--option", f"tokenizer={tokenizer}", "--workers", "2", "--batch", "1"]
    assert main([*argv, "--report", str(report)]) == 0
    assert _summary(report)["policy_options"] == {"tokenizer": str(tokenizer)}
    assert [e["index"] for e in json.loads(report.read_text())["episodes"]] == [0, 1]


def test_an_option_reaches_the_vla_in_metaworld(tmp_path: Path) -> None:
    pytest.importorskip("metaworld")
    checkpoint, tokenizer = _moved_pi05(tmp_path, ["observation.images.corner2"])
    report = tmp_path / "eval.json"
    argv = ["evaluate-policy", str(checkpoint), "--backend", "pi05", "--env", "metaworld:push-v3"]
    argv += [*SHORT, "--option", f"tokenizer={tokenizer}", "--report", str(report)]
    assert main(argv) == 0
    summary = _summary(report)
    assert summary["env"] == "metaworld:push-v3"
    assert summary["policy_options"] == {"tokenizer": str(tokenizer)}
    assert summary["task"] == "Push the puck to a goal"  # the env's own, as validate sends
