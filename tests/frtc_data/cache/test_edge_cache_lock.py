"""One `cache-latents` run per `--output`: a second run into a folder whose lock is held is
refused in one line naming the holder and changes nothing; the lock is not cache data."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from frtc_data.cache.format import LOCK_FILE, LatentCache
from frtc_data.cache.info import cache_summary
from frtc_data.cache.store import output_lock
from frtc_data.cache.verify import open_cache
from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError
from tests.fixtures.dataset_factory import make_lerobot_dataset

ROOT = Path(__file__).resolve().parents[3]
# holds the lock of the folder in argv[1] until its stdin closes (another cache-latents run)
HOLDER = """
import sys
from pathlib import Path
from frtc_data.locks import FolderLock
lock = FolderLock(Path(sys.argv[1]))
print("held", flush=True)
sys.stdin.read()
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lock-ds") / "ds"
    return make_lerobot_dataset(root, episode_lengths=(5, 4), cameras={"front": (16, 16)})


def _argv(dataset: Path, out: Path) -> list[str]:
    return ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out),
            "--no-progress"]  # fmt: skip


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@contextmanager
def held(folder: Path) -> Iterator[int]:
    """The lock of ``folder`` held by another process (its pid) while the block runs."""
    folder.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(folder / LOCK_FILE)], cwd=ROOT,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        yield proc.pid
    finally:
        assert proc.stdin is not None
        proc.stdin.close()
        proc.wait(timeout=30)


def _refused(argv: list[str], pid: int, out: Path, capsys: pytest.CaptureFixture) -> None:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"--output {out} is in use by another cache-latents run (pid {pid} on " in err
    assert socket.gethostname() in err and "run the same command again" in err


def test_a_second_run_into_a_held_folder_is_refused_and_changes_nothing(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "cache"
    argv = _argv(dataset, out)
    with held(out) as pid:  # a first run that has only just taken its folder
        before = _tree(out)
        _refused(argv, pid, out, capsys)
        assert _tree(out) == before  # still only the holder's lock file, as it wrote it
    # after the holder ends, the same command builds the cache and leaves no lock behind
    assert main(argv) == 0
    assert LatentCache(out).manifest.is_complete
    assert not (out / LOCK_FILE).exists()


def test_a_held_complete_cache_is_left_untouched(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "cache"
    argv = _argv(dataset, out)
    assert main(argv) == 0
    with held(out) as pid:
        before = _tree(out)
        _refused(argv, pid, out, capsys)
        assert _tree(out) == before
        # readers do not take the lock: the cache opens and summarises while a run holds it
        assert open_cache(out, dataset=dataset).manifest.is_complete
        assert cache_summary(out)["complete"]
    assert main(argv) == 0
    assert "already complete (2 episodes)" in capsys.readouterr().out


def test_a_lock_left_by_a_killed_run_is_not_cache_data(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / LOCK_FILE).write_text("pid 1 on gone\n")  # unlocked: its holder was SIGKILLed
    assert main(_argv(dataset, fresh)) == 0  # not "a non-empty folder that is not a cache"
    assert not (fresh / LOCK_FILE).exists()
    reference = _tree(fresh)
    (fresh / LOCK_FILE).write_text("pid 1 on gone\n")
    assert main(_argv(dataset, fresh)) == 0  # the resume check ignores it
    assert "already complete" in capsys.readouterr().out
    assert _tree(fresh) == reference
    (fresh / LOCK_FILE).write_text("pid 1 on gone\n")
    summary = cache_summary(fresh)
    assert summary["complete"] and summary["bytes_apparent"] == sum(map(len, reference.values()))


def test_a_folder_of_other_files_gets_no_lock_file(dataset: Path, tmp_path: Path) -> None:
    own = tmp_path / "project"
    own.mkdir()
    (own / "notes.txt").write_text("notes")
    with pytest.raises(FrtcUserError, match="not a latent cache"), output_lock(own):
        pass
    assert sorted(p.name for p in own.iterdir()) == ["notes.txt"]
    with output_lock(tmp_path / "new"):  # a folder the lock created and nothing wrote into
        assert (tmp_path / "new" / LOCK_FILE).is_file()
    assert not (tmp_path / "new").exists()
    with output_lock(tmp_path / "rank1", enabled=False):  # ranks other than 0 hold nothing
        assert not (tmp_path / "rank1").exists()
