"""A resume with a changed recipe: what it may change takes effect (and is noted), what the
checkpoint cannot take is refused (tests/frtc_train/trainer/test_trainer_run_folder.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.fixtures.debug_runs import debug_cache, train_debug


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return debug_cache(tmp_path_factory.mktemp("cache") / "cache", [12, 10, 9])


def param_groups(out: Path, step: int) -> list[dict[str, object]]:
    state = out / "checkpoints" / f"step_{step:08d}" / "trainer_state.json"
    groups: list[dict[str, object]] = json.loads(state.read_text())["optimizer"]["param_groups"]
    return groups


def test_changed_optimiser_settings_apply_after_a_resume(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The optimiser's moments come from the checkpoint, its settings from the recipe: loading
    the saved param groups put the old betas and weight decay back while the note said they
    had changed."""
    out = tmp_path / "run"
    train_debug(cache, out, "train.stop_at=2")
    assert param_groups(out, 2)[0]["betas"] == [0.9, 0.999]
    changed = ["optim.name=adamw", "optim.betas=[0.8, 0.99]", "optim.weight_decay=0.01",
               "optim.eps=1e-6"]  # fmt: skip
    train_debug(cache, out, *changed)
    note = capsys.readouterr().out
    assert "the recipe changed since step_00000002: optim.betas, optim.eps" in note
    group = param_groups(out, 4)[0]
    assert group["betas"] == [0.8, 0.99] and group["eps"] == 1e-6
    assert group["weight_decay"] == 0.01 and group["decoupled_weight_decay"] is True  # AdamW
