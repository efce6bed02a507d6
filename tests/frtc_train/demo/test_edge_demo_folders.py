"""The demo as users meet it: ``kill`` while a stage's worker processes run, a demo folder that
takes no writes or whose old output cannot be deleted, another tool's ``stages/`` folder, and
the paths the closing summary prints.

The folder tests fake a finished quick demo (``finished_demo``): the demo refuses or fails
before any real stage runs. The ``kill`` test records real episodes in two worker processes.
"""

from __future__ import annotations

import json
import os
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from frtc_train.demo import runner
from frtc_train.demo.cli import main as demo_main
from frtc_train.demo.reuse import plan, read_marker
from frtc_train.demo.sizes import QUICK
from frtc_train.demo.stages import build_stages
from frtc_train.demo.summary import NOTEBOOKS, format_summary, write_summary
from tests.fixtures.demo_factory import finished_demo
from tests.fixtures.processes import default_sigint, honour_file_modes, spawned_workers

# the quick demo recording with two worker processes, as the full size does (workers = 2), and
# far more episodes (about 0.3 s each per worker) than run before the kill: a test or a demo
# descheduled for seconds still kills the recording, not a later stage
EPISODES = 400
TWO_WORKERS = f"""
import dataclasses, sys
from frtc_train.demo import sizes
sizes.SIZES["quick"] = dataclasses.replace(sizes.QUICK, workers=2, episodes={EPISODES})
from frtc_train.demo.cli import main
sys.exit(main(["--quick", "--quiet", "--device", "cpu", "--output", sys.argv[1]]))
"""


def _demo_as_a_user(*argv: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "frtc_train.demo", "--quick", *argv]
    return subprocess.run(
        command, capture_output=True, text=True, timeout=120, preexec_fn=honour_file_modes
    )


@pytest.mark.integration
def test_kill_while_workers_record_ends_them_and_the_demo_says_interrupted(
    tmp_path: Path,
) -> None:
    """``kill`` (SIGTERM) of the demo while record-sim's two workers record: the workers end
    with it (left over, they would record on into the folder the next run deletes, and hold
    the terminal's pipe: ``make demo | tee`` would hang), the demo ends with its one line and
    exit status 130, and the next run records again."""
    root = tmp_path / "demo"
    proc = subprocess.Popen(
        [sys.executable, "-c", TWO_WORKERS, str(root)], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint,
    )  # fmt: skip
    err: list[str] = []
    threading.Thread(target=lambda: err.extend(proc.stderr or ()), daemon=True).start()
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.5)  # the two spawned workers (and multiprocessing's resource tracker)
            workers = spawned_workers(proc.pid)
        assert len(workers) == 2, "record-sim's workers did not start"
        time.sleep(1)  # recording
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    said = "python -m frtc_train.demo: interrupted; finished stages are reused next time"
    deadline = time.monotonic() + 30  # the reader thread takes the last of stderr
    while time.monotonic() < deadline and not (err and said in err[-1]):
        time.sleep(0.1)
    assert proc.returncode == 130, "".join(err)[-800:]
    assert said in err[-1], "".join(err)[-800:]
    deadline = time.monotonic() + 30  # the episodes they are recording end first
    while time.monotonic() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.2)
    left = [w for w in workers if Path(f"/proc/{w}").exists()]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, "record-sim's workers kept running after the demo was killed"
    marker = read_marker(root, "record")
    assert marker is not None and marker.status == "running"
    first = plan(build_stages(replace(QUICK, workers=2, episodes=EPISODES), root), root)[0]
    assert (first.action, first.reason) == ("run", "the last run was interrupted")


@pytest.mark.integration
def test_a_read_only_demo_folder_is_refused_in_one_line(tmp_path: Path) -> None:
    """A finished demo made read-only (``chmod -R a-w``, a read-only mount), with or without a
    killed run's lock file in it, and a new ``--output`` under a read-only folder: one line
    naming the folder, for the run and for ``--plan`` alike, not a traceback."""
    root = tmp_path / "demo"
    finished_demo(root)
    (root / "stages" / ".frtc-demo.lock").write_text("pid 1 on elsewhere\n")
    shelf = tmp_path / "shelf"
    shelf.mkdir()
    for folder in (root / "stages", root, shelf):
        folder.chmod(0o555)
    try:
        for output, folder in ((root, root / "stages"), (shelf / "demo", shelf)):
            for extra in ([], ["--plan"]):
                done = _demo_as_a_user("--output", str(output), *extra)
                assert done.returncode == 2, done.stderr[-800:]
                assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
                assert f"cannot write into {folder} (Permission denied)" in done.stderr
        (root / "stages" / ".frtc-demo.lock").unlink()  # as a cleanly ended run leaves it
        done = _demo_as_a_user("--output", str(root), "--plan")
        assert done.returncode == 2 and "cannot write into" in done.stderr
    finally:
        for folder in (root / "stages", root, shelf):
            folder.chmod(0o755)


@pytest.mark.integration
def test_an_old_output_that_cannot_be_deleted_fails_its_stage_in_one_line(
    tmp_path: Path,
) -> None:
    """``--rerun policy`` where the old policy folder holds a read-only checkpoint folder: the
    policy stage fails in one line saying what it could not delete (not a traceback), and the
    stages before it stay finished."""
    root = tmp_path / "demo"
    finished_demo(root)
    locked = root / "policy" / "checkpoints" / "step_00000080"
    locked.mkdir(parents=True)
    (locked / "weights.safetensors").write_text("weights\n")
    locked.chmod(0o555)
    try:
        done = _demo_as_a_user("--output", str(root), "--rerun", "policy", "--quiet")
    finally:
        locked.chmod(0o755)
    assert done.returncode == 2, done.stderr[-800:]
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1
    assert f"cannot delete the old {root / 'policy'} to run its stage again" in done.stderr
    assert "finished stages (record, convert) are reused when you run again" in done.stderr
    actions = [d.action for d in plan(build_stages(QUICK, root), root)]
    assert actions[:3] == ["reuse", "reuse", "run"]


def test_a_folder_with_another_tools_stages_folder_is_not_taken_for_a_demo(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """A project folder with its own ``stages/`` (another pipeline's) and a ``dataset/``: the
    demo would delete that dataset/ before converting into it, so it refuses in one line."""

    def refuse(*args: object, **kwargs: object) -> list:
        raise AssertionError("the demo ran its stages")

    monkeypatch.setattr(runner, "run_stages", refuse)
    (tmp_path / "stages").mkdir()
    (tmp_path / "stages" / "train.yaml").write_text("cmd: python train.py\n")
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "episodes.parquet").write_text("mine\n")
    for extra in ([], ["--plan"]):
        assert demo_main(["--quick", "--output", str(tmp_path), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "holds other things and no demo" in err
    assert (tmp_path / "dataset" / "episodes.parquet").read_text() == "mine\n"
    assert sorted(p.name for p in (tmp_path / "stages").iterdir()) == ["train.yaml"]


def test_every_path_the_summary_prints_exists_from_any_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Started outside the checkout (or after ``pip install``), the demo's closing lines name
    notebooks that exist (not ``notebooks/NAME.ipynb`` relative to wherever it was started);
    a reused validation whose video or CSV was deleted since is not listed with them."""
    root = tmp_path / "demo"
    (root / "validation" / "videos").mkdir(parents=True)
    results = {"rows": [], "videos": ["videos/state_0_d4.mp4", "videos/state_1_d4.mp4"]}
    (root / "validation" / "results.json").write_text(json.dumps(results))
    (root / "validation" / "results.md").write_text("# the table\n")
    (root / "validation" / "videos" / "state_0_d4.mp4").write_bytes(b"mp4")
    (root / "validation" / "success_vs_delay.png").write_bytes(b"png")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    summary = write_summary(root, "quick", [])
    (root / "validation" / "success_vs_delay.png").unlink()  # gone before the summary prints
    text = format_summary(root, summary)
    line = next(t for t in text.splitlines() if t.startswith("notebooks:"))
    assert "jupyter execute notebooks/" not in line
    printed = re.findall(r"(?<![\w.])(/[^\s,()]+)", text)
    assert str(root / "validation" / "videos" / "state_0_d4.mp4") in printed
    for path in printed:
        names = NOTEBOOKS if path.endswith("/NAME.ipynb") else (Path(path).name,)
        assert all((Path(path).parent / name).exists() for name in names), path
    # demo.json names only the stage outputs this demo wrote (a MetaWorld demo: no gap/)
    assert summary["paths"] == {"validation": str(root / "validation")}


def _small_disk() -> None:
    """``preexec_fn``: files may not grow past 1 kB, as on a full disk (the write fails with
    EFBIG instead of the process being killed by SIGXFSZ)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))


# a stage whose marker (its settings are long) does not fit on the disk
BIG_MARKER = """
import sys
from pathlib import Path
from frtc_data.errors import FrtcUserError
from frtc_train.demo.runner import run_stages
from frtc_train.demo.stage import Stage
root = Path(sys.argv[1])
stage = Stage(name="record", title="t", run=lambda: 0, command="c",
              config={"argv": ["x" * 3000]}, outputs=())
try:
    run_stages([stage], root)
except FrtcUserError as err:
    print("ERROR", err)
"""


@pytest.mark.integration
def test_a_full_disk_at_the_demos_own_writes_is_one_line_and_keeps_what_was_there(
    tmp_path: Path,
) -> None:
    """The disk fills up when the demo writes ``demo.json`` (every stage reused) or a stage's
    marker: one line naming the file and what to do, not a traceback, and the ``demo.json``
    of the last run stays whole (not cut off where the disk ended)."""
    root = tmp_path / "demo"
    finished_demo(root)
    (root / "demo.json").write_text('{"size": "quick"}\n')
    command = [sys.executable, "-m", "frtc_train.demo", "--quick", "--output", str(root)]
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=120, preexec_fn=_small_disk
    )
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr[-800:]
    assert f"cannot write {root / 'demo.json'} (File too large)" in done.stderr
    assert (root / "demo.json").read_text() == '{"size": "quick"}\n'
    assert sorted(p.name for p in root.glob(".*")) == []
    marker = subprocess.run(
        [sys.executable, "-c", BIG_MARKER, str(tmp_path / "other")], capture_output=True,
        text=True, timeout=120, preexec_fn=_small_disk,
    )  # fmt: skip
    assert "Traceback" not in marker.stderr, marker.stderr[-800:]
    assert "ERROR cannot write the marker" in marker.stdout and "(File too large)" in marker.stdout
    assert not list((tmp_path / "other" / "stages").glob("*.tmp"))
