"""Resuming from an explicitly named earlier checkpoint while later ones exist.

The logs are cut back to the resumed step, so the later checkpoints belong to a branch the new
run leaves: they are moved to ``OUTPUT/superseded/after_step_N-*/`` (with that branch's logs and
recipe) and the run says so. Left in place, pruning kept them over the new run's own
checkpoints and a later ``resume: auto`` continued from a step whose log rows were gone.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.trainer import checkpoint
from tests.fixtures.debug_runs import debug_cache, steps_logged, train_debug


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "cache"
    return debug_cache(root, [12, 10, 9])


def train(cache: Path, out: Path, *extra: str) -> None:
    train_debug(cache, out, "train.eval_every=0", *extra)


def names(folder: Path) -> list[str]:
    return [p.name for p in checkpoint.list_checkpoints(folder)]


def test_resuming_an_earlier_checkpoint_moves_the_later_ones_aside(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out, root = tmp_path / "run", tmp_path / "run" / "checkpoints"
    train(cache, out, "train.steps=8", "train.keep_checkpoints=0")
    assert names(root) == [f"step_{s:08d}" for s in (2, 4, 6, 8)]
    first_branch = (out / "train.jsonl").read_text()
    step_6 = (root / "step_00000006" / "weights.safetensors").read_bytes()
    capsys.readouterr()

    train(cache, out, f"resume={root / 'step_00000002'}", "train.steps=8", "train.stop_at=4",
          "train.keep_checkpoints=2")  # fmt: skip
    said = capsys.readouterr().out
    (aside,) = (out / "superseded").iterdir()
    assert aside.name.startswith("after_step_00000002-")
    assert "the later checkpoints step_00000004, step_00000006, step_00000008 no longer " in said
    assert f"moved, with that branch's logs and recipe, to {aside}" in said
    # this run's step_4 is kept (pruning once kept the old step_6 and step_8 over it)
    assert names(root) == ["step_00000002", "step_00000004"]
    assert (root / "latest").read_text().strip() == "step_00000004"
    assert steps_logged(out) == [1, 2, 3, 4]
    # the old branch is whole in the aside folder: nothing was deleted
    moved = aside / "checkpoints"
    assert names(moved) == [f"step_{s:08d}" for s in (4, 6, 8)]
    assert (moved / "step_00000006" / "weights.safetensors").read_bytes() == step_6
    assert (aside / "train.jsonl").read_text() == first_branch
    assert (aside / "recipe.yaml").is_file()

    # resume: auto continues this branch, not the old step_8
    train(cache, out, "train.steps=8", "train.keep_checkpoints=2")
    assert "resumed from" in capsys.readouterr().out
    assert steps_logged(out) == list(range(1, 9))
    assert names(root) == ["step_00000006", "step_00000008"]
    assert len(list((out / "superseded").iterdir())) == 1  # nothing later to move this time


def test_the_left_branch_can_be_continued_in_its_own_folder(cache: Path, tmp_path: Path) -> None:
    out, root = tmp_path / "run", tmp_path / "run" / "checkpoints"
    train(cache, out, "train.steps=6", "train.keep_checkpoints=0")
    train(cache, out, "resume=checkpoints/step_00000002", "train.steps=6", "train.stop_at=2")
    assert names(root) == ["step_00000002"]  # nothing to train; the later ones were moved
    (aside,) = (out / "superseded").iterdir()
    train(cache, aside, "train.steps=8")  # resume: auto there picks the old branch's newest
    assert steps_logged(aside) == list(range(1, 9))
    assert names(aside / "checkpoints")[-1] == "step_00000008"


def test_resuming_the_newest_checkpoint_moves_nothing(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(cache, out, "train.steps=4")
    train(cache, out, "resume=checkpoints/step_00000004", "train.steps=6")
    assert not (out / "superseded").exists()
    assert steps_logged(out) == list(range(1, 7))
