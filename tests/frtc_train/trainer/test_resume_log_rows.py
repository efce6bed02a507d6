"""A resumed run logs the same ``train.jsonl`` loss rows as an uninterrupted one.

A row holds the mean loss terms since the previous row. A checkpoint written between two log
rows (``train.checkpoint_every`` not a multiple of ``train.log_every``) used to drop the steps
of the open window: after a crash (or a resume from that checkpoint) the next row averaged only
the steps the new process trained, and the loss of the steps between the last row and the
checkpoint was in no row at all.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.fixtures.debug_runs import debug_cache, train_debug

LOSS_KEYS = ("loss", "state", "obs", "grad_norm", "lr")
RUN = ("train.steps=6", "train.log_every=3", "train.checkpoint_every=2", "train.eval_every=0",
       "train.keep_checkpoints=0")  # fmt: skip


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return debug_cache(tmp_path_factory.mktemp("cache") / "cache", [12, 10, 9])


def loss_rows(out: Path) -> list[dict[str, float]]:
    rows = [json.loads(line) for line in (out / "train.jsonl").read_text().splitlines()]
    return [{k: row[k] for k in ("step", *LOSS_KEYS)} for row in rows]


def test_a_run_restarted_from_a_checkpoint_between_log_rows_logs_the_same_rows(
    cache: Path, tmp_path: Path
) -> None:
    straight, crashed = tmp_path / "straight", tmp_path / "crashed"
    train_debug(cache, straight, *RUN)
    assert [r["step"] for r in loss_rows(straight)] == [3, 6]

    # a run killed after its step-4 checkpoint (before step 6 was logged or checkpointed)
    train_debug(cache, crashed, *RUN)
    shutil.rmtree(crashed / "checkpoints" / "step_00000006")
    (crashed / "checkpoints" / "latest").write_text("step_00000004\n")
    train_debug(cache, crashed, *RUN)  # resume: auto, from step 4
    assert loss_rows(crashed) == loss_rows(straight)  # step 6's row covers steps 4, 5 and 6


def test_resuming_at_a_log_row_and_stop_at_are_unchanged(cache: Path, tmp_path: Path) -> None:
    """A row written at ``train.stop_at`` closes its window: the next run's row starts after it."""
    straight, split = tmp_path / "straight", tmp_path / "split"
    train_debug(cache, straight, *RUN)
    train_debug(cache, split, *RUN, "train.stop_at=4")
    train_debug(cache, split, *RUN)
    got, want = loss_rows(split), loss_rows(straight)
    assert [r["step"] for r in got] == [3, 4, 6]
    assert got[0] == want[0]
    assert got[2]["lr"] == want[1]["lr"]
