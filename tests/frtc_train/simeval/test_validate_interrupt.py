"""``frtc-train validate --workers 2`` stopped part way: by Ctrl-C at a terminal (SIGINT to
every process of the group), by SIGINT or by ``kill`` (SIGTERM) to the parent alone.

Before: each spawned worker printed its own ``KeyboardInterrupt`` traceback (while importing,
loading the models or running an episode) under the one-line ``frtc-train: interrupted``;
SIGINT to the parent alone left the pool running every group of episodes still queued before
the command ended; SIGTERM killed the parent and left the workers running their groups.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.fixtures.processes import default_sigint, interrupted_cleanly, spawned_workers
from tests.fixtures.validation_factory import write_models

pytestmark = pytest.mark.integration


def _start(tmp_path: Path) -> tuple[subprocess.Popen[str], list[int], list[str]]:
    """validate with 2 workers and many episodes, returned once both workers run."""
    policy, adapter = write_models(tmp_path / "models")
    cmd = [sys.executable, "-m", "frtc_train.cli.main", "validate", str(adapter)]
    cmd += ["--policy", str(policy), "--modes", "stale", "futurertc", "--delays", "2", "4"]
    cmd += ["--episodes", "40", "--batch", "1", "--execute", "4", "--workers", "2"]
    cmd += ["--output", str(tmp_path / "out")]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=default_sigint,  # a shell's background job ignores SIGINT; Ctrl-C does not
    )  # fmt: skip
    stderr: list[str] = []
    assert proc.stdout is not None and proc.stderr is not None
    err, out = proc.stderr, proc.stdout  # both read as they come (a full pipe would stall it)
    threading.Thread(target=lambda: stderr.extend(iter(err.readline, "")), daemon=True).start()
    threading.Thread(target=out.read, daemon=True).start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if len(spawned_workers(proc.pid)) == 2:  # (not the resource tracker, nor a helper)
            time.sleep(1.0)  # the workers import and load the models
            break
        time.sleep(0.2)
    children = spawned_workers(proc.pid)
    assert proc.poll() is None and len(children) >= 2, "the workers did not start"
    return proc, children, stderr


def test_ctrl_c_is_one_line_without_worker_tracebacks(tmp_path: Path) -> None:
    proc, children, stderr = _start(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends
    text = interrupted_cleanly(proc, children, stderr, "frtc-train")
    assert "KeyboardInterrupt" not in text and "Traceback" not in text, text[-1500:]
    assert not (tmp_path / "out").exists()  # nothing half-written


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_parent_alone_ends_the_workers_at_once(
    tmp_path: Path, signum: signal.Signals
) -> None:
    """The pool used to run every queued group (160 episodes here) before the command ended."""
    proc, children, stderr = _start(tmp_path)
    proc.send_signal(signum)
    interrupted_cleanly(proc, children, stderr, "frtc-train")
    assert not (tmp_path / "out").exists()
