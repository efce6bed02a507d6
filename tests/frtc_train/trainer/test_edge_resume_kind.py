"""A recipe of one kind pointed at a run folder (or ``resume=`` checkpoint) of the other kind
is refused before anything is built, naming both kinds: it used to fail deep in the resume
with "its weights were learnt for adapter.rollforward.mode 'absolute', not None"."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.cli.main import main
from frtc_train.trainer import checkpoint
from tests.fixtures.debug_runs import DEBUG, debug_cache, train_debug

POLICY = DEBUG.with_name("demo_policy.yaml")


@pytest.fixture(scope="module")
def adapter_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("adapter")
    out = root / "run"
    train_debug(debug_cache(root / "cache", [12, 10, 9]), out, "train.steps=2")
    return out


@pytest.mark.parametrize("resume", ["auto", "checkpoints/step_00000002", "absolute"])
def test_a_policy_recipe_cannot_resume_an_adapter_run(
    adapter_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], resume: str
) -> None:
    step = adapter_run / "checkpoints" / "step_00000002"
    if resume == "absolute":  # an adapter's checkpoint named for a new policy run
        resume, out = str(step), tmp_path / "new"
    else:
        out = adapter_run
    before = sorted(p.name for p in adapter_run.rglob("*"))
    argv = [str(POLICY), f"output_dir={out}", f"resume={resume}", "data.dataset=unused"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"frtc-train: error: checkpoint {step} is of a kind adapter run but this recipe is "
        "kind policy; a run cannot change kind: train into another output_dir"
    )
    assert (
        sorted(p.name for p in adapter_run.rglob("*")) == before and not (tmp_path / "new").exists()
    )


def test_the_same_kind_resumes(adapter_run: Path) -> None:
    checkpoint.check_kind(adapter_run / "checkpoints" / "step_00000002", "adapter")
