"""What the docs promise a new user about the simulated verbs' ``--help`` (docs/validation.md's
option table, docs/demo_policy.md's usage line): every built-in scene is named, defaults are
printed."""

from __future__ import annotations

import pytest

from frtc_data.sim.scenes import SCENES
from frtc_train.cli.main import main
from frtc_train.recipe.validate_section import ValidateConfig


def _help(verb: str, capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as done:
        main([verb, "--help"])
    assert done.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines


@pytest.mark.parametrize("verb", ["validate", "evaluate-policy", "record-rollouts"])
def test_scene_help_names_every_built_in_scene(
    verb: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _help(verb, capsys)
    listed = text.split("--scene SCENE built-in scene: ", 1)[1].split(" (default", 1)[0]
    assert listed.split(", ") == list(SCENES)  # push-slide is the demo's scene


def test_evaluate_policy_help_prints_the_batch_default(
    capsys: pytest.CaptureFixture[str],
) -> None:
    text = _help("evaluate-policy", capsys)
    assert f"their policy calls batched ({ValidateConfig().batch}, as validate)" in text
