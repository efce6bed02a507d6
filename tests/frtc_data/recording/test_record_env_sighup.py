"""``frtc-data record-env --workers 2`` sent SIGHUP (``kill -HUP``, an ssh session that drops
while the command runs in the background of the shell) part way.

Before: only SIGTERM was turned into an interruption (``frtc_data.workers.sigterm_interrupts``);
SIGHUP killed the parent outright (exit 129, no message), leaving the hidden
``.OUT.partial-*`` folder beside the output and both spawned workers running on as orphans.
Needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from tests.fixtures.processes import interrupted_cleanly, spawned_workers, started_cli

pytestmark = pytest.mark.integration


def test_sighup_stops_the_workers_and_leaves_no_partial_dataset(tmp_path: Path) -> None:
    pytest.importorskip("metaworld")
    cmd = [sys.executable, "-m", "frtc_data.cli.main", "record-env", "--env", "metaworld:reach-v3"]
    cmd += ["--episodes", "300", "--output", str(tmp_path / "ds"), "--size", "32", "32"]
    cmd += ["--workers", "2"]
    proc, shown = started_cli(cmd)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        # the workers run, the dataset is open; 300 episodes (about 0.5 s each per worker)
        # leave the recording running however long this test is descheduled before the signal
        if "episodes 1/" in "".join(shown["stdout"]):
            break
        time.sleep(0.2)
    children = spawned_workers(proc.pid)
    assert proc.poll() is None and len(children) >= 2, "the workers did not start"
    proc.send_signal(signal.SIGHUP)
    interrupted_cleanly(proc, children, shown["stderr"], "frtc-data")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no dataset, no partial folder
