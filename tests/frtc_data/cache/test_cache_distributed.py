"""A `cache-latents` rank that fails makes every rank stop with its one-line error.

The unit tests run the ranks as threads over one real ``torch.distributed`` store; the
integration tests launch real ``torchrun`` runs (a refused ``--output`` on rank 0, a truncated
video only rank 1's shard reads, Ctrl-C of rank 1).
"""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch.distributed as dist

from frtc_data.cache import distributed
from frtc_data.cache.build import SLOW_ENV
from frtc_data.cache.distributed import PeerFailedError, Ranks
from frtc_data.cache.format import LOCK_FILE, LatentCache
from frtc_data.cache.store import PROGRESS_DIR
from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError
from tests.fixtures.dataset_factory import make_lerobot_dataset
from tests.fixtures.processes import default_sigint

ROOT = Path(__file__).resolve().parents[3]
HOLDER = """
import sys
from pathlib import Path
from frtc_data.locks import FolderLock
lock = FolderLock(Path(sys.argv[1]))
print("held", flush=True)
sys.stdin.read()
"""


@pytest.fixture(autouse=True)
def _no_exit_wait() -> Iterator[None]:
    """A stopped rank waits at its process's exit for the others; these threads share one."""
    yield
    atexit.unregister(distributed._exit_together)


def _group(world: int) -> list[Ranks]:
    store = dist.HashStore()
    return [Ranks(r, world, r, store) for r in range(world)]


def _in_thread(fn, ranks: Ranks) -> tuple[threading.Thread, list[BaseException]]:
    """Run ``fn`` as rank ``ranks`` does in ``build_cache``: a failure is posted with ``stop``."""
    errors: list[BaseException] = []

    def run() -> None:
        try:
            fn()
        except BaseException as err:  # handed to the test
            distributed.stop(ranks, err)
            errors.append(err)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, errors


def test_a_rank_waiting_at_a_barrier_stops_with_the_failed_ranks_error() -> None:
    main, other = _group(2)
    waiting, errors = _in_thread(lambda: distributed.barrier(other), other)
    time.sleep(0.2)
    assert waiting.is_alive()  # waits for rank 0

    def refuse() -> None:  # rank 0 refuses its folder instead of reaching the barrier
        raise FrtcUserError("--output x is in use by another cache-latents run (pid 1 on h)")

    started = time.monotonic()
    failing, failed = _in_thread(refuse, main)
    for thread in (waiting, failing):
        thread.join(timeout=60)
        assert not thread.is_alive()
    # both stop at once: neither waits out the 30 s a failed rank gives the others to stop
    # (they poll the store every 50 ms; the bound leaves a loaded machine room)
    assert time.monotonic() - started < 20
    assert len(errors) == 1 and isinstance(errors[0], PeerFailedError)
    assert str(errors[0]) == str(failed[0])


def test_a_rank_checks_between_batches_and_barriers_pass_when_all_arrive() -> None:
    ranks = _group(3)
    threads = [_in_thread(lambda r=r: distributed.barrier(r), r) for r in ranks]
    for thread, errors in threads:
        thread.join(timeout=10)
        assert not thread.is_alive() and not errors
    distributed.check(ranks[0])  # nothing failed
    ranks[2].world = 1  # (only its message matters here: stop waits for no other rank)
    distributed.stop(ranks[2], KeyboardInterrupt())
    with pytest.raises(PeerFailedError, match="interrupted on rank 2: run the same command again"):
        distributed.check(ranks[0])
    single = Ranks(0, 1, 0)
    distributed.barrier(single)
    distributed.stop(single, RuntimeError("x"))  # no store: nothing to tell


def test_world_size_without_torchrun_is_one_line(monkeypatch, tmp_path, capsys) -> None:
    # before: torch's "environment variable RANK expected, but not set" traceback
    monkeypatch.setenv("WORLD_SIZE", "2")
    for name in ("RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(name, raising=False)
    argv = ["cache-latents", str(tmp_path / "ds"), "--encoder", "pixels", "--output",
            str(tmp_path / "c"), "--no-progress"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "WORLD_SIZE=2 is set but this is not a torchrun" in err
    assert "or unset WORLD_SIZE" in err


# ---- real torchrun runs -------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four 6-frame episodes in one video file: rank 0 of 2 encodes 0 and 1, rank 1 2 and 3."""
    root = tmp_path_factory.mktemp("dist-ds") / "ds"
    return make_lerobot_dataset(root, episode_lengths=(6, 6, 6, 6), cameras={"front": (16, 16)})


def _command(dataset: Path, out: Path) -> list[str]:
    return [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
        "-m", "frtc_data.cli.main", "cache-latents", str(dataset), "--encoder", "pixels",
        "--output", str(out), "--batch-size", "2", "--no-progress",
    ]  # fmt: skip


def _errors(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("frtc-data: error: ")]


@pytest.mark.integration
def test_a_folder_refused_on_rank_0_stops_every_rank_with_its_error(dataset, tmp_path) -> None:
    out = tmp_path / "cache"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out / LOCK_FILE)], cwd=ROOT,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        run = subprocess.run(_command(dataset, out), capture_output=True, text=True, timeout=300)
    finally:
        assert holder.stdin is not None
        holder.stdin.close()
        holder.wait(timeout=30)
    assert run.returncode != 0
    errors = _errors(run.stderr)
    # both ranks end with rank 0's line (before: rank 1 waited until torchrun killed it)
    assert len(errors) == 2 and errors[0] == errors[1], run.stderr[-3000:]
    assert f"--output {out} is in use by another cache-latents run (pid {holder.pid}" in errors[0]
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]  # nothing written


@pytest.mark.integration
def test_a_video_error_on_rank_1_stops_rank_0_with_it(dataset, tmp_path) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    video = next(copy.glob("videos/**/*.mp4"))
    whole = video.read_bytes()
    video.write_bytes(whole[: int(len(whole) * 0.8)])  # episodes 2 and 3 (rank 1's) are cut
    out = tmp_path / "cache"
    run = subprocess.run(_command(copy, out), capture_output=True, text=True, timeout=300)
    assert run.returncode != 0
    errors = _errors(run.stderr)
    assert len(errors) == 2 and errors[0] == errors[1], run.stderr[-3000:]
    assert f"video {video} is corrupt" in errors[0] and "re-convert the dataset" in errors[0]
    # rank 0 stopped at once (maybe before its first marker); the episodes it finished stay
    marked = {p.name for p in (out / PROGRESS_DIR).glob("*.npz")}
    assert marked <= {"episode-000000.npz", "episode-000001.npz"}
    assert not LatentCache(out, require_complete=False).manifest.is_complete


SHARD = 10  # episodes per rank in the Ctrl-C test, each followed by a SLOW_S pause
SLOW_S = 3.0


@pytest.mark.integration
def test_ctrl_c_of_one_rank_stops_the_other_with_a_resume_hint(tmp_path) -> None:
    # rank 1 is signalled once it has finished an episode of its own (so it is encoding,
    # past every import and the first barrier) with 9 episodes and 27 s to go: a test or a
    # rank descheduled for seconds still interrupts a running rank
    dataset = make_lerobot_dataset(
        tmp_path / "ds", episode_lengths=(6,) * (2 * SHARD), cameras={"front": (16, 16)}
    )
    out = tmp_path / "cache"
    env = {**os.environ, SLOW_ENV: str(SLOW_S)}
    launcher = subprocess.Popen(
        _command(dataset, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, preexec_fn=default_sigint,
    )  # fmt: skip
    try:
        rank1_marks = [f"episode-{i:06d}.npz" for i in range(SHARD, 2 * SHARD)]
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and launcher.poll() is None:
            if any((out / PROGRESS_DIR / name).exists() for name in rank1_marks):
                break
            time.sleep(0.05)
        assert launcher.poll() is None, "the run ended before rank 1 was signalled"
        rank1 = _rank_pid(launcher.pid, 1)
        os.kill(rank1, signal.SIGINT)
        started = time.monotonic()
        _, stderr = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode != 0
    assert time.monotonic() - started < 60
    assert "frtc-data: interrupted" in stderr  # rank 1
    errors = _errors(stderr)
    assert len(errors) == 1, stderr[-3000:]  # rank 0
    assert "interrupted on rank 1: run the same command again to resume" in errors[0]
    rerun = subprocess.run(_command(dataset, out), capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert LatentCache(out).manifest.is_complete


def _rank_pid(launcher: int, rank: int) -> int:
    """The pid of the worker of ``rank`` among the launcher's children."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            environ = (stat.parent / "environ").read_bytes()
        except OSError:
            continue
        if parent == launcher and f"\0RANK={rank}\0".encode() in environ:
            return int(stat.parent.name)
    raise AssertionError(f"no worker of rank {rank} under pid {launcher}")
