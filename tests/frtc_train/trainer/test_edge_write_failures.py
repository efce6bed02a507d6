"""A run folder that stops taking writes (read-only, a full disk) ends a run in one line naming
the write and what to do, leaves no half-written checkpoint, and the same command resumes once
the folder takes writes again."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from frtc_train.trainer import checkpoint
from tests.fixtures.debug_runs import DEBUG, debug_cache, steps_logged, train_debug
from tests.fixtures.processes import honour_file_modes


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return debug_cache(tmp_path_factory.mktemp("cache") / "cache", [12, 10, 9])


def small_disk() -> None:
    """``preexec_fn``: files may not grow past 20 kB, as on a full disk (the write fails with
    EFBIG instead of the process being killed by SIGXFSZ)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))


def train_cli(
    cache: Path, out: Path, preexec: Callable[[], None]
) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "frtc_train.cli.main", str(DEBUG), f"data.cache={cache}",
            f"output_dir={out}"]  # fmt: skip
    return subprocess.run(
        argv, capture_output=True, text=True, timeout=300, preexec_fn=preexec,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )  # fmt: skip


def test_a_read_only_checkpoints_folder_ends_in_one_line_and_the_run_resumes(
    cache: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    train_debug(cache, out, "train.stop_at=2")
    (out / "checkpoints").chmod(0o555)
    try:
        done = train_cli(cache, out, honour_file_modes)
    finally:
        (out / "checkpoints").chmod(0o755)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    err = done.stderr.strip().splitlines()[-1]
    assert "cannot write" in err and ".tmp-step_00000004 (Permission denied)" in err, err
    assert f"make output_dir {out} writable" in err and "resumes from step_00000002" in err
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["latest", "step_00000002"]
    train_debug(cache, out)  # writable again: the same command resumes
    assert steps_logged(out) == [1, 2, 3, 4]


def test_a_full_disk_leaves_no_half_written_checkpoint(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = train_cli(cache, out, small_disk)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    err = done.stderr.strip().splitlines()[-1]
    assert "cannot write checkpoint step_00000002 (" in err and "File too large" in err, err
    assert "(it starts again)" in err
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == []  # no .tmp-step_*
    train_debug(cache, out)
    assert checkpoint.latest_checkpoint(out / "checkpoints") == out / "checkpoints/step_00000004"
    assert steps_logged(out) == [1, 2, 3, 4]
