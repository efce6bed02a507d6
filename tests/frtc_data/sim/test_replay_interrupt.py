"""``frtc-data replay --workers 2`` stopped by ``kill`` (SIGTERM): exit 130 with one line, and
its workers end with it (they replayed their whole share as orphans)."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.fixtures.processes import default_sigint, interrupted_cleanly, spawned_workers
from tests.fixtures.sim_teleop import teleop_frames

EPISODES = 120  # a few seconds per worker: still replaying when the signal comes


def _dataset(root: Path) -> Path:
    """``EPISODES`` copies of one push teleop episode, through LeRobot's own writer."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    frames = teleop_frames(0, 0)
    features = {
        key: {"dtype": "float32", "shape": (values.shape[1],), "names": None}
        for key, values in frames.items()
    }
    dataset = LeRobotDataset.create(
        "frtc/replay-kill", fps=30, features=features, root=root, robot_type="frtc_sim_push"
    )
    for _ in range(EPISODES):
        for f in range(len(frames["action"])):
            dataset.add_frame({**{k: v[f] for k, v in frames.items()}, "task": "push"})
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.mark.integration
def test_sigterm_stops_the_replay_workers(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "ds")
    cmd = [sys.executable, "-m", "frtc_data.cli.main", "replay", str(root), "--workers", "2"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint
    )
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.append(proc.stderr.read()), daemon=True)
    reader.start()
    children: list[int] = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(children) < 2:  # both pool workers started
        children = spawned_workers(proc.pid)  # (an import's short-lived helpers are not them)
        time.sleep(0.05)
    assert len(children) == 2, "replay's workers did not start"
    # signalled at once: they are importing MuJoCo, their replay a few seconds from its end
    # (a signal that came after it, while this process exits, would end it by SIGTERM)
    assert proc.poll() is None, "the replay ended before the signal"
    proc.send_signal(signal.SIGTERM)
    interrupted_cleanly(proc, children, err, "frtc-data")
