"""``frtc-data record-env --workers 2`` stopped part way: by ``kill`` (SIGTERM to the parent
alone) or by Ctrl-C at a terminal (SIGINT to every process of the group).

Before: SIGTERM killed the parent outright, leaving the hidden ``.OUT.partial-*`` folder beside
the output and both spawned workers running on as orphans; Ctrl-C printed a
``KeyboardInterrupt`` traceback from each worker still importing or building its env.
Needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fixtures.processes import interrupted_cleanly, spawned_workers, started_cli

pytestmark = pytest.mark.integration

# far more than run before the signal (about 0.5 s each per worker): a test or a command
# descheduled for seconds still signals the recording, not a command that has finished
EPISODES = 300


def _start(tmp_path: Path, *, written: bool) -> tuple[subprocess.Popen[str], list[int], list[str]]:
    """record-env with 2 workers, returned once the first episode is written (``written``) or
    while both workers still import and build their envs (the first 5-15 s)."""
    pytest.importorskip("metaworld")
    cmd = [sys.executable, "-m", "frtc_data.cli.main", "record-env", "--env", "metaworld:reach-v3"]
    cmd += ["--episodes", str(EPISODES), "--output", str(tmp_path / "ds"), "--size", "32", "32"]
    cmd += ["--workers", "2"]
    proc, shown = started_cli(cmd)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if written and "episodes 1/" in "".join(shown["stdout"]):
            break
        if not written and len(spawned_workers(proc.pid)) == 2:  # both pool workers started
            time.sleep(1.0)  # and importing (their SIGINT blocked: only the parent's acts)
            break
        time.sleep(0.2)
    children = spawned_workers(proc.pid)
    assert proc.poll() is None and len(children) >= 2, "the workers did not start"
    assert any(tmp_path.glob(".ds.partial-*")), "the dataset is not being written"
    return proc, children, shown["stderr"]


def _check_stopped(
    proc: subprocess.Popen[str], children: list[int], stderr_parts: list[str], tmp_path: Path
) -> str:
    text = interrupted_cleanly(proc, children, stderr_parts, "frtc-data")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no dataset, no partial folder
    return text


def test_sigterm_stops_the_workers_and_leaves_no_partial_dataset(tmp_path: Path) -> None:
    proc, children, stderr = _start(tmp_path, written=True)
    proc.send_signal(signal.SIGTERM)
    _check_stopped(proc, children, stderr, tmp_path)


def test_ctrl_c_is_one_line_without_worker_tracebacks(tmp_path: Path) -> None:
    proc, children, stderr = _start(tmp_path, written=False)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends
    text = _check_stopped(proc, children, stderr, tmp_path)
    # each worker used to print its KeyboardInterrupt traceback (a worker ended while glfw's
    # library probe, a grandchild, writes to it may still print that probe's BrokenPipeError)
    assert "KeyboardInterrupt" not in text, text[-800:]
