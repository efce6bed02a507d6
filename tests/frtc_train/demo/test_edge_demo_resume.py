"""Resuming a demo: it ends with the figures of an uninterrupted one (each stage that runs in
the demo's process finds the process as a fresh one would be, whichever stages ran before it),
and a resumed stage that fails says how to run it afresh."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
import torch

from frtc_train.demo.reuse import plan, start_marker
from frtc_train.demo.runner import StageFailedError, run_stages
from frtc_train.demo.sizes import QUICK
from frtc_train.demo.stage import Stage
from frtc_train.demo.stages import build_stages
from frtc_train.policies.demo_policy.model import save_demo_policy
from tests.fixtures.validation_factory import tiny_policy_net


@pytest.mark.integration
def test_a_validation_stage_leaves_the_next_stages_their_torch_threads(tmp_path: Path) -> None:
    """The misalignment stage (``frtc-train validate`` in the demo's process) ran before the
    cache and adapter stages in a fresh demo, but not in one resumed after an interrupted cache
    (it is reused there): if it left torch at one thread, the adapters of the two runs were
    trained with other thread counts, other weights and other validation figures."""
    root = tmp_path / "demo"
    save_demo_policy(tiny_policy_net(chunk_size=8), root / "policy" / "model")
    stages = {s.name: s for s in build_stages(QUICK, root, quiet=True)}
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert stages["misalignment"].run() == 0
        assert (root / "misalignment" / "results.json").is_file()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


def test_a_resumed_stage_that_fails_says_how_to_run_it_afresh(tmp_path: Path) -> None:
    """A training stage resumed on what the interrupted run left (its newest checkpoint's
    weights removed by hand) fails; the trainer's own advice (another output_dir) is not one
    the demo takes, so the demo's line names ``--rerun STAGE``, which starts it afresh."""

    def stage(code: int) -> Stage:
        return Stage(
            name="policy", title="train", run=lambda: code, command="frtc-train demo.yaml",
            config={}, outputs=(tmp_path / "policy" / "model.safetensors",),
            clean=(tmp_path / "policy",), resumable=True,
        )  # fmt: skip

    start_marker(tmp_path, stage(2), {})  # interrupted: the marker says running
    assert plan([stage(2)], tmp_path)[0].action == "resume"
    with pytest.raises(StageFailedError) as failed:
        run_stages([stage(2)], tmp_path, out=io.StringIO())
    assert "it was resuming an interrupted run: --rerun policy runs it afresh" in str(failed.value)
    with pytest.raises(StageFailedError) as again:  # a fresh run that fails has no such hint
        run_stages([stage(2)], tmp_path, rerun=["policy"], out=io.StringIO())
    assert "resuming" not in str(again.value)
