"""``frtc-train record-rollouts --env NAME --option KEY=VALUE``: a VLA's builder options, as
``validate`` takes them, recorded in the summary.

Before: record-rollouts built the policy with no options, so a pi0.5 whose prompt tokenizer
lives elsewhere (``tokenizer=DIR``) stopped with "pass tokenizer=DIR". A tiny random pi0.5
(``frtc_train.testing.tiny_vla``) with its tokenizer moved out, an episode of a few steps in
MetaWorld (``pip install frtc[metaworld]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_train.cli.main import main

CAMERA = "observation.images.corner2"


def test_an_option_reaches_the_vla(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("metaworld")
    from frtc_train.testing.tiny_vla import build_tiny_pi05

    layout = {"cameras": [CAMERA], "image_shape": (3, 32, 32), "state_dim": 4, "action_dim": 4}
    checkpoint = build_tiny_pi05(tmp_path / "pi05", **layout)
    tokenizer = (checkpoint / "tokenizer").rename(tmp_path / "paligemma")
    argv = ["record-rollouts", str(checkpoint), "--backend", "pi05", "--episodes", "1"]
    argv += ["--env", "metaworld:reach-v3", "--execute", "4", "--delays", "1", "4"]
    argv += ["--max-seconds", "0.05", "--quiet"]
    assert main([*argv, "--output", str(tmp_path / "none")]) == 2
    assert "pass tokenizer=DIR" in capsys.readouterr().err
    out = tmp_path / "rollouts"
    assert main([*argv, "--option", f"tokenizer={tokenizer}", "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"(policy options {json.dumps({'tokenizer': str(tokenizer)})})" in printed
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"][CAMERA]["shape"] == [32, 32, 3]
    assert main([*argv, "--option", "task=x", "--output", str(tmp_path / "t")]) == 2
    assert "pass --task instead" in capsys.readouterr().err


def test_an_option_without_env_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["record-rollouts", str(tmp_path / "policy"), "--episodes", "1", "--output"]
    assert main([*argv, str(tmp_path / "out"), "--option", "dtype=bfloat16"]) == 2
    assert "--option applies with --env" in capsys.readouterr().err
