"""Real interrupted and sharded `cache-latents` runs (subprocesses, SIGKILL, torchrun)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from frtc_data.cache.build import SLOW_ENV, CacheRequest, build_cache
from frtc_data.cache.format import read_manifest
from frtc_data.cache.store import PROGRESS_DIR
from frtc_data.cli.main import main
from frtc_data.encoders.demo import DemoEncoderConfig, DemoEncoderNet, save_demo_encoder
from tests.fixtures.dataset_factory import make_lerobot_dataset

pytestmark = pytest.mark.integration

FRONT, WRIST = "observation.images.front", "observation.images.wrist"
LENGTHS = (8, 6, 9, 7, 8, 5)
# CPU convolutions may round differently with another thread count, so every run here
# (reference, killed, resumed, sharded) uses one thread per process, as torchrun does.
THREADS = {"OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(dataset, demo checkpoint, reference cache built in one uninterrupted run)."""
    base = tmp_path_factory.mktemp("resume")
    dataset = make_lerobot_dataset(
        base / "ds", episode_lengths=LENGTHS, cameras={"front": (48, 64), "wrist": (32, 32)}
    )
    torch.manual_seed(0)
    net = DemoEncoderNet(DemoEncoderConfig(cameras=[FRONT, WRIST], widths=[8, 16, 16], dim=16))
    checkpoint = save_demo_encoder(net, base / "enc")
    reference = base / "reference"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the thread count of the subprocesses (see THREADS)
    try:
        build_cache(
            CacheRequest(
                dataset, "demo", reference, checkpoint=checkpoint, batch_size=4, progress=False
            )
        )
    finally:
        torch.set_num_threads(threads)
    return dataset, checkpoint, reference


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _args(dataset: Path, checkpoint: Path, out: Path) -> list[str]:
    return [
        "cache-latents",
        str(dataset),
        "--encoder",
        "demo",
        "--checkpoint",
        str(checkpoint),
        "--output",
        str(out),
        "--batch-size",
        "4",
        "--device",
        "cpu",
        "--no-progress",
    ]


def _markers(out: Path) -> list[Path]:
    return sorted((out / PROGRESS_DIR).glob("episode-*.npz"))


def test_sigkilled_run_resumes_to_identical_bytes(setup, tmp_path, capsys) -> None:
    dataset, checkpoint, reference = setup
    out = tmp_path / "cache"
    command = [sys.executable, "-m", "frtc_data.cli.main", *_args(dataset, checkpoint, out)]
    env = {**os.environ, **THREADS}
    # a pause after each episode: killed after its second, the run has four more pauses (24 s)
    # before its last episode, however long this test is descheduled before the kill
    slow_env = {**env, SLOW_ENV: "6"}
    proc = subprocess.Popen(command, env=slow_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(_markers(out)) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before the kill"
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done = len(_markers(out))
    assert 2 <= done < len(LENGTHS)
    assert not read_manifest(out).is_complete
    assert main(["cache-info", str(out)]) == 0
    info = capsys.readouterr().out
    assert f"episodes   {done}/{len(LENGTHS)} complete" in info and "INCOMPLETE" in info

    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert rerun.returncode == 0, rerun.stderr
    assert f"encoded {len(LENGTHS) - done} episodes" in rerun.stdout
    assert f"{done} of {len(LENGTHS)} were already complete" in rerun.stdout
    assert _tree(out) == _tree(reference)


def test_torchrun_two_processes_equal_one(setup, tmp_path) -> None:
    dataset, checkpoint, reference = setup
    out = tmp_path / "cache"
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "-m",
        "frtc_data.cli.main",
        *_args(dataset, checkpoint, out),
    ]
    env = {**os.environ, **THREADS}
    run = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    # both ranks encoded a share of the episodes
    # (the two ranks print concurrently: their lines may share one line of the captured output)
    shares = re.findall(r"encoded (\d+) episodes", run.stdout)
    assert len(shares) == 2 and all(int(n) > 0 for n in shares), run.stdout
    assert _tree(out) == _tree(reference)
