"""``frtc-train validate`` with VLA checkpoints as users bring them (docs/vla_backends.md).

A checkpoint named by one of its files (``--policy CKPT/config.json``), with ``--reuse`` and
the default output folder. Before: the reuse key signed the files under the path given, and a
file has none, so every checkpoint given by a file had the same signature: ``--reuse`` took
over the episodes of another checkpoint's run as this one's; the default output went into the
checkpoint folder.

A pi0.5 whose prompt tokenizer is elsewhere (``tokenizer=DIR``, the recipe's
``policy.options``). Before: validate ignored the run's ``policy.options`` and had no way to
pass one, so it stopped with "pass tokenizer=DIR", which no option of it could do.

Tiny random checkpoints on the built-in scene's camera and joints, episodes of a few steps.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from frtc_train.cli.main import main

pytestmark = pytest.mark.integration  # builds two SmolVLAs (LeRobot and transformers load)
SHORT = ["--delays", "2", "--episodes", "1", "--execute", "4", "--max-seconds", "0.3", "--quiet"]
SMOLVLA = ["--modes", "stale", "oracle", "--backend", "smolvla", *SHORT]
LAYOUT: dict[str, Any] = {"cameras": ["observation.images.scene"], "image_shape": (3, 24, 24)}
LAYOUT |= {"state_dim": 4, "action_dim": 4}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two SmolVLAs of the same layout and other weights (seeds 0 and 1)."""
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    root = tmp_path_factory.mktemp("vla-files")
    return {
        name: build_tiny_smolvla(root / name / "pretrained_model", seed=seed, **LAYOUT)
        for name, seed in (("a", 0), ("b", 1))
    }


def _validate(policy: Path, *extra: str) -> dict[str, Any]:
    assert main(["validate", "--policy", str(policy), *SMOLVLA, *extra]) == 0
    out = Path(extra[extra.index("--output") + 1]) if "--output" in extra else None
    folder = out or policy.parent.parent / "validation"
    results: dict[str, Any] = json.loads((folder / "results.json").read_text())
    return results


def test_reuse_tells_checkpoints_given_by_a_file_apart(
    checkpoints: dict[str, Path], tmp_path: Path
) -> None:
    earlier = tmp_path / "a"
    _validate(checkpoints["a"] / "config.json", "--output", str(earlier))
    other = _validate(
        checkpoints["b"] / "config.json", "--reuse", str(earlier), "--output", str(tmp_path / "b")
    )
    assert other["reused"]["episodes"] == 0
    assert other["reused"]["refused"] == "its policy_files differs from this run's"
    same = _validate(
        checkpoints["a"] / "model.safetensors", "--reuse", str(earlier),
        "--output", str(tmp_path / "again"),
    )  # fmt: skip
    assert same["reused"]["episodes"] == 2  # the same folder by another of its files


def test_the_default_output_goes_next_to_the_checkpoint_folder(
    checkpoints: dict[str, Path],
) -> None:
    results = _validate(checkpoints["b"] / "config.json")
    assert results["settings"]["policy_dir"] == str(checkpoints["b"] / "config.json")
    assert not (checkpoints["b"] / "validation").exists()  # not inside the checkpoint


@pytest.fixture(scope="module")
def moved_pi05(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``(checkpoint, tokenizer)``: a pi0.5 whose prompt tokenizer was moved out of it."""
    from frtc_train.testing.tiny_vla import build_tiny_pi05

    root = tmp_path_factory.mktemp("pi05-moved")
    checkpoint = build_tiny_pi05(root / "pi05", **LAYOUT)
    tokenizer = (checkpoint / "tokenizer").rename(root / "paligemma")
    return checkpoint, tokenizer


def test_a_policy_option_reaches_the_vla(
    moved_pi05: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint, tokenizer = moved_pi05
    argv = ["validate", "--policy", str(checkpoint), "--backend", "pi05", "--modes", "sync"]
    assert main([*argv, *SHORT, "--output", str(tmp_path / "none")]) == 2
    assert "pass tokenizer=DIR" in capsys.readouterr().err
    out = tmp_path / "out"
    assert main([*argv, *SHORT, "--option", f"tokenizer={tokenizer}", "--output", str(out)]) == 0
    settings = json.loads((out / "results.json").read_text())["settings"]
    assert settings["policy_options"] == {"tokenizer": str(tokenizer)}
    assert main([*argv, *SHORT, "--option", "task=push", "--output", str(tmp_path / "t")]) == 2
    assert "pass --task instead" in capsys.readouterr().err


def test_the_runs_policy_options_are_used(moved_pi05: tuple[Path, Path], tmp_path: Path) -> None:
    """What the adapter's run trained with (recipe.yaml's policy.options) loads the policy."""
    from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter

    checkpoint, tokenizer = moved_pi05
    config = AdapterConfig(
        cameras=[CameraLayout(key=LAYOUT["cameras"][0], grid=[4, 4], dim=32)], state_dim=4,
        action_dim=4, d_max=4, rollforward={"mode": "absolute"}, hidden=16, motion_dim=16,
        motion_layers=1, motion_heads=2, synth_dim=8, fuse_blocks=1, scm_hidden=16, scm_layers=2,
    )  # fmt: skip
    run = tmp_path / "run"
    FutureRTCAdapter(config).save_pretrained(run / "model")
    policy: dict[str, Any] = {"backend": "pi05", "checkpoint": str(checkpoint)}
    policy["options"] = {"tokenizer": str(tokenizer), "device": "cuda:7"}  # training's device
    (run / "recipe.yaml").write_text(yaml.safe_dump({"policy": policy}))
    assert main(["validate", str(run), "--modes", "sync", "futurertc", *SHORT]) == 0
    results = json.loads((run / "validation" / "results.json").read_text())
    assert results["settings"]["policy_options"] == {"tokenizer": str(tokenizer)}
    assert [r["mode"] for r in results["rows"]] == ["sync", "futurertc"]
