"""DDP through torchrun: 2 CPU processes (gloo) train, checkpoint (rank 0 writes) and resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from frtc_train.trainer import checkpoint
from tests.fixtures.latent_cache_factory import write_latent_cache

ROOT = Path(__file__).resolve().parents[3]
TORCHRUN = Path(sys.executable).with_name("torchrun")
CAMS = {"observation.images.front": ((2, 3), 8, "float16")}


def torchrun(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1")
    cmd = [str(TORCHRUN), "--standalone", "--nproc-per-node", "2", "-m", "frtc_train.cli.main",
           str(ROOT / "recipes" / "debug.yaml"), *args]  # fmt: skip
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.integration
def test_two_gloo_ranks_train_checkpoint_and_resume(tmp_path: Path) -> None:
    cache = write_latent_cache(tmp_path / "cache", [12, 10, 9, 11], cameras=CAMS, values="random")
    out = tmp_path / "run"
    common = [f"data.cache={cache}", f"output_dir={out}", "train.checkpoint_every=1"]
    first = torchrun(*common, "train.steps=2")
    assert first.returncode == 0, first.stderr[-2000:]
    folder = out / "checkpoints" / "step_00000002"
    assert (folder / "rng_rank0.safetensors").is_file()
    assert (folder / "rng_rank1.safetensors").is_file()
    state = json.loads((folder / checkpoint.STATE_FILE).read_text())
    assert state["world_size"] == 2 and state["task"]["sampler"]["world_size"] == 2
    second = torchrun(*common, "train.steps=4")
    assert second.returncode == 0, second.stderr[-2000:]
    assert "resumed from" in second.stdout + second.stderr
    steps = [json.loads(line)["step"] for line in (out / "train.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]  # one row per step: only rank 0 logs
    assert checkpoint.latest_checkpoint(out / "checkpoints") == out / "checkpoints/step_00000004"
    assert not list((out / "checkpoints").glob(".tmp-*"))
