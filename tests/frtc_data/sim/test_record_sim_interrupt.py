"""``frtc-data record-sim`` stopped part way by ``kill`` (SIGTERM to the parent alone) or by
``kill -HUP`` / a closed ssh session (SIGHUP), with an earlier run in ``--output``.

Before: the parent died at once (exit 143 / 129, no message) and, with ``--workers 2``, both
spawned workers ran on as orphans recording every episode left into the hidden staging folder
(holding the parent's stdout open, so ``record-sim ... | tee log`` never ended); that folder
stayed in ``--output``.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim.record import STAGING_PREFIX
from tests.fixtures.processes import child_pids, interrupted_cleanly, started_cli

pytestmark = pytest.mark.integration

# far more than run before the signal (about 0.3 s each per worker): a test or a command
# descheduled for seconds still signals the recording, not a command that has finished
EPISODES = 400


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` (hidden ones included) -> its bytes (None for a folder)."""
    return {
        str(p.relative_to(root)): None if p.is_dir() else p.read_bytes()
        for p in sorted(root.rglob("*"))
    }


def _start(out: Path, workers: int) -> tuple[subprocess.Popen[str], list[int], list[str]]:
    """record-sim of ``EPISODES`` episodes over ``out`` (``--overwrite``), returned once the first
    episodes of the run are being written (the workers started)."""
    cmd = [sys.executable, "-m", "frtc_data.cli.main", "record-sim", "--episodes", str(EPISODES)]
    cmd += ["--output", str(out), "--size", "32", "32", "--workers", str(workers), "--overwrite"]
    proc, shown = started_cli(cmd)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(out.glob(f"{STAGING_PREFIX}*/episode_*"))) > workers:  # one of them done
            break
        time.sleep(0.2)
    children = child_pids(proc.pid)
    assert proc.poll() is None, "".join(shown["stderr"])[-800:]
    assert len(children) >= workers or workers == 1, "the workers did not start"
    return proc, children, shown["stderr"]


@pytest.mark.parametrize(
    ("sig", "workers"), [(signal.SIGTERM, 2), (signal.SIGHUP, 2), (signal.SIGTERM, 1)]
)
def test_a_signal_stops_the_workers_and_keeps_the_earlier_recordings(
    tmp_path: Path, sig: signal.Signals, workers: int
) -> None:
    out = tmp_path / "rec"
    argv = ["record-sim", "--episodes", "1", "--output", str(out), "--size", "32", "32"]
    assert frtc_data([*argv, "--quiet"]) == 0
    before = _tree(out)
    proc, children, stderr = _start(out, workers)
    proc.send_signal(sig)
    interrupted_cleanly(proc, children, stderr, "frtc-data")
    assert _tree(out) == before  # the earlier run as it was, no staging folder
