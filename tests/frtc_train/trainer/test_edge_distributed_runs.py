"""Multi-process runs as a team starts them: two runs in one output_dir, a rank that fails, a
refused start (torchrun with 2 CPU processes on gloo)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from frtc_train.recipe import load_recipe
from frtc_train.trainer import checkpoint
from frtc_train.trainer.loop import LOCK_FILE, run
from tests.fixtures.latent_cache_factory import write_latent_cache

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[3]
DEBUG = ROOT / "recipes" / "debug.yaml"
TORCHRUN = Path(sys.executable).with_name("torchrun")
CAMS = {"observation.images.front": ((2, 3), 8, "float16")}
ENV = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1")
# a torchrun start (two ranks importing torch) can take a minute on a loaded 2-core machine,
# more beside a training run: the waits below are for correctness, not speed
START_S = 240

# rank 1 of the job reads a corrupt shard: its batch of step FAIL_AT raises
FAILING_RANK = """
import os, sys
from frtc_train.adapter import task

if os.environ["RANK"] == "1":
    batches = task.AdapterTask.batches

    def corrupt(self, start):
        for step, batch in enumerate(batches(self, start), start):
            if step == int(os.environ["FAIL_AT"]):
                raise ValueError("corrupt latents in rank 1's shard")
            yield batch

    task.AdapterTask.batches = corrupt
from frtc_train.cli.main import main
sys.exit(main())
"""


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "cache"
    return write_latent_cache(root, [12, 10, 9, 11], cameras=CAMS, values="random")


def torchrun(*args: str, script: Path | None = None) -> list[str]:
    entry = [str(script)] if script else ["-m", "frtc_train.cli.main"]
    return [str(TORCHRUN), "--standalone", "--nproc-per-node", "2", *entry, str(DEBUG), *args]


def finish(proc: subprocess.Popen[str], timeout: float) -> tuple[str, str]:
    """Output of ``proc`` within ``timeout`` s (killed, with its process group, past it)."""
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


def files_of(out: Path) -> dict[str, bytes]:
    """Every file of a run folder but the lock (which names the pid of its last holder)."""
    found = (p for p in sorted(out.rglob("*")) if p.is_file() and p.name != LOCK_FILE)
    return {str(p.relative_to(out)): p.read_bytes() for p in found}


def steps_logged(out: Path) -> list[int]:
    return [json.loads(line)["step"] for line in (out / "train.jsonl").read_text().splitlines()]


def test_a_second_run_into_a_busy_output_dir_is_refused(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [f"data.cache={cache}", f"output_dir={out}", "train.steps=1000000",
            "train.checkpoint_every=5", "train.eval_every=0"]  # fmt: skip
    first = subprocess.Popen(torchrun(*args), env=ENV, text=True, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + START_S
        while checkpoint.latest_checkpoint(out / "checkpoints") is None:
            assert time.monotonic() < deadline and first.poll() is None
            time.sleep(0.1)
        second = subprocess.Popen(torchrun(*args), env=ENV, text=True, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
        _, err = finish(second, START_S)  # without the lock it resumes the first run's checkpoint
        assert second.returncode != 0
        assert f"error: output_dir {out} is in use by another frtc-train run (pid " in err, err
        assert first.poll() is None  # the first run trains on, alone
    finally:
        first.terminate()  # torchrun stops its workers
        finish(first, START_S)
    steps = steps_logged(out)
    assert steps == list(range(1, len(steps) + 1))  # each step logged once, by one run
    # the lock went with the processes: the same command continues the run
    last = checkpoint.latest_checkpoint(out / "checkpoints")
    assert last is not None
    step = int(last.name.removeprefix("step_"))
    again = subprocess.run(torchrun(*args[:2], f"train.steps={step + 1}", "train.eval_every=0"),
                           env=ENV, capture_output=True, text=True, timeout=START_S)  # fmt: skip
    assert again.returncode == 0, again.stderr[-2000:]
    assert steps_logged(out) == list(range(1, step + 2))
    assert again.stdout.count("frtc-train: done; run folder") == 1  # rank 0 says it, once


def test_a_failing_rank_ends_every_process_promptly(cache: Path, tmp_path: Path) -> None:
    script = tmp_path / "failing_rank.py"
    script.write_text(FAILING_RANK)
    out = tmp_path / "run"
    env = dict(ENV, FAIL_AT="3", PYTHONPATH=str(ROOT))
    args = [f"data.cache={cache}", f"output_dir={out}", "train.steps=6", "train.checkpoint_every=2"]
    proc = subprocess.Popen(torchrun(*args, script=script), env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    started = time.monotonic()
    _, err = finish(proc, START_S)
    assert proc.returncode != 0
    assert time.monotonic() - started < START_S  # not gloo's 30 min for the rank left waiting
    assert "corrupt latents in rank 1's shard" in err
    # the checkpoint before the failure is complete; nothing of a later step was published
    assert checkpoint.latest_checkpoint(out / "checkpoints") == out / "checkpoints/step_00000002"
    assert [p.name for p in (out / "checkpoints").glob("step_*")] == ["step_00000002"]
    assert not (out / "model").exists()


def test_a_refused_torchrun_start_leaves_no_folder(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    run = subprocess.run(
        torchrun(f"data.cache={cache}", f"output_dir={out}", "train.batch_size=7"),
        env=ENV, capture_output=True, text=True, timeout=START_S,
    )  # fmt: skip
    assert run.returncode != 0
    assert "train.batch_size 7 does not split evenly across 2 ranks" in run.stderr
    assert not out.exists()  # rank 0 made the folder for its lock and removed it again


def test_a_single_process_run_resumed_by_two_processes_is_refused(
    cache: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    args = [f"data.cache={cache}", f"output_dir={out}", "train.eval_every=0"]
    run(load_recipe(DEBUG, [*args, "train.steps=2"]))
    before = files_of(out)
    refused = subprocess.run(torchrun(*args, "train.steps=4"), env=ENV, capture_output=True,
                             text=True, timeout=START_S)  # fmt: skip
    assert refused.returncode != 0
    assert "was written by a run of 1 process(es) but this one has 2; resume without torchrun" in (
        refused.stderr
    )
    assert files_of(out) == before  # the run folder is as the single-process run left it
    run(load_recipe(DEBUG, [*args, "train.steps=4"]))  # resumed as told: without torchrun
    assert steps_logged(out) == [1, 2, 3, 4]
