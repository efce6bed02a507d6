"""The demo runner when a run is interrupted, its folder is edited or shared, or --output is odd.

Toy stages and fake stage outputs stand in for the real stages (no stage runs here), except for
the process-group test, which starts two sleeping Python processes.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from frtc_train.demo import runner
from frtc_train.demo.cli import LOCK_FILE, _claim
from frtc_train.demo.cli import main as demo_main
from frtc_train.demo.reuse import plan, read_marker
from frtc_train.demo.runner import run_stages
from frtc_train.demo.stage import Stage
from frtc_train.demo.stages import ADAPTER_FILES, POLICY_FILES
from tests.fixtures.demo_factory import FOLDER_PART, QUICK_TAG, finished_demo

TAG = QUICK_TAG


class _Sink:
    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


def _chain(root: Path, status: dict[str, int] | None = None, resumable: bool = False):
    """Stages a -> b -> c writing ``ROOT/<name>/out.txt``; ``status`` overrides exit codes."""
    codes = status or {}

    def stage(name: str, upstream: tuple[str, ...]) -> Stage:
        def run() -> int:
            (root / name).mkdir(parents=True, exist_ok=True)
            (root / name / "out.txt").write_text(f"{name}\n")
            return codes.get(name, 0)

        return Stage(
            name=name, title=f"stage {name}", run=run, command=f"make {name}", config={},
            outputs=(root / name / "out.txt",), clean=(root / name,), upstream=upstream,
            resumable=resumable,
        )  # fmt: skip

    return [stage("a", ()), stage("b", ("a",)), stage("c", ("b",))]


def _actions(stages: list[Stage], root: Path) -> list[str]:
    return [d.action for d in plan(stages, root)]


def _no_stage_may_run(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> list:
        raise AssertionError("the demo ran its stages")

    monkeypatch.setattr(runner, "run_stages", refuse)


def test_an_edited_or_corrupted_output_reruns_its_stage_and_downstream(tmp_path: Path) -> None:
    stages = _chain(tmp_path)
    run_stages(stages, tmp_path, out=_Sink())
    (tmp_path / "b" / "out.txt").write_text('{"rows": [')  # a results.json cut short
    decisions = plan(stages, tmp_path)
    assert [d.action for d in decisions] == ["reuse", "run", "run"]
    assert decisions[1].reason == f"its output {tmp_path / 'b' / 'out.txt'} changed since it ran"
    assert [r.status for r in run_stages(stages, tmp_path, out=_Sink())] == ["reused", "ran", "ran"]
    assert _actions(stages, tmp_path) == ["reuse", "reuse", "reuse"]


@pytest.mark.parametrize(
    ("folder", "rerun"),
    [
        ("recordings", {"record", "convert", "policy", "cache", "adapter", "ablation"}),
        ("dataset", {"convert", "policy", "cache", "adapter", "ablation"}),
        ("cache", {"cache", "adapter", "ablation"}),
    ],
)
def test_a_file_removed_from_an_output_folder_reruns_its_stage_and_downstream(
    folder: str, rerun: set[str], tmp_path: Path
) -> None:
    # e.g. a deleted dataset/data/ parquet file: meta/info.json alone looked finished
    stages = finished_demo(tmp_path)
    (tmp_path / folder / FOLDER_PART).unlink()
    decisions = {d.stage: d for d in plan(stages, tmp_path)}
    ran = {name for name, d in decisions.items() if d.action == "run"}
    assert rerun <= ran and "validate" in ran
    first = next(s.name for s in stages if s.name in rerun)
    assert decisions[first].reason == f"its output {tmp_path / folder} changed since it ran"


def test_a_rerun_misalignment_stage_revalidates(tmp_path: Path) -> None:
    # validate takes the sync/stale/naive_async/oracle rows over from the misalignment folder
    # (--reuse): rerunning that stage left the validation's rows from the run before
    stages = finished_demo(tmp_path)
    (tmp_path / "misalignment" / "results.json").write_text("{")
    names = [s.name for s in stages]
    rerun = {n for n, a in zip(names, _actions(stages, tmp_path), strict=True) if a == "run"}
    assert rerun == {"misalignment", "validate", "gap"}


def test_a_removed_adapter_weights_file_or_a_corrupt_result_reruns_downstream(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from frtc_data.encoders.demo import WEIGHTS_FILE as POLICY_WEIGHTS
    from frtc_train.adapter.model import CONFIG_FILE, WEIGHTS_FILE

    assert POLICY_WEIGHTS in POLICY_FILES and {CONFIG_FILE, WEIGHTS_FILE} == set(ADAPTER_FILES)
    stages = finished_demo(tmp_path)
    assert set(_actions(stages, tmp_path)) == {"reuse"}
    (tmp_path / "adapter" / "model" / WEIGHTS_FILE).unlink()
    names = [s.name for s in stages]
    rerun = {n for n, a in zip(names, _actions(stages, tmp_path), strict=True) if a == "run"}
    assert rerun == {"adapter", "validate", "gap"}
    stages = finished_demo(tmp_path)
    (tmp_path / "validation" / "results.json").write_text("{")
    assert demo_main(["--quick", "--output", str(tmp_path), "--plan"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[7] == (
        f"[8/9] validate: run (its output {tmp_path / 'validation' / 'results.json'} changed "
        "since it ran)"
    )
    assert lines[8] == "[9/9] gap: run (upstream stage 'validate' changed)"
    assert all(": reuse (" in line for line in lines[:7])


@pytest.mark.parametrize("resumable", [False, True], ids=["restarts", "resumable"])
def test_a_stage_interrupted_while_cleaning_its_old_output_is_not_taken_as_finished(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, resumable: bool
) -> None:
    """``--rerun b`` and Ctrl-C while b's old output is being deleted: the next plain run
    must run b (and c) again, not reuse (or resume into) the half-deleted folder."""
    stages = _chain(tmp_path, resumable=resumable)
    run_stages(stages, tmp_path, out=_Sink())
    (tmp_path / "b" / "more.bin").write_text("part of b's output\n")

    def interrupted_rmtree(path: Path) -> None:
        (Path(path) / "more.bin").unlink()  # half deleted when Ctrl-C lands
        raise KeyboardInterrupt

    monkeypatch.setattr(runner.shutil, "rmtree", interrupted_rmtree)
    with pytest.raises(KeyboardInterrupt):
        run_stages(stages, tmp_path, rerun=("b",), out=_Sink())
    monkeypatch.undo()
    assert _actions(stages, tmp_path) == ["reuse", "run", "run"]
    assert [r.status for r in run_stages(stages, tmp_path, out=_Sink())] == ["reused", "ran", "ran"]


def test_ctrl_c_caught_by_an_in_process_verb_is_an_interruption_not_a_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """frtc-data / frtc-train return 130 after Ctrl-C; the demo says it was interrupted (exit
    130), not that the stage failed (exit 2), and the stage is not finished."""
    stages = _chain(tmp_path, status={"b": 130})
    with pytest.raises(KeyboardInterrupt):
        run_stages(stages, tmp_path, out=_Sink())
    marker = read_marker(tmp_path, "b")
    assert marker is not None and marker.status == "running"
    assert plan(stages, tmp_path)[1].reason == "the last run was interrupted"
    monkeypatch.setattr(runner, "run_stages", lambda *a, **k: run_stages(stages, tmp_path))
    assert demo_main(["--quick", "--output", str(tmp_path / "demo")]) == 130
    captured = capsys.readouterr()
    assert "[2/3] stage b: interrupted" in captured.out
    assert "interrupted; finished stages are reused next time" in captured.err


def test_a_second_demo_run_into_a_folder_in_use_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    root = tmp_path / "demo"
    argv = ["--quick", "--output", str(root)]
    seen: dict[str, object] = {}

    def first_run(stages: list[Stage], root_: Path, rerun: object = ()) -> list:
        (root / "recordings").mkdir()
        (root / "recordings" / "episode_0000.mcap").write_text("being recorded\n")
        seen["second"] = demo_main(argv)  # while the first one is recording
        seen["plan"] = demo_main([*argv, "--plan"])
        seen["err"] = capsys.readouterr().err
        return []

    monkeypatch.setattr(runner, "run_stages", first_run)
    assert demo_main(argv) == 0
    assert seen["second"] == 2 and seen["plan"] == 2
    message = f"{root} is in use by another demo run (pid {os.getpid()} on "
    assert str(seen["err"]).count(message) == 2
    assert (root / "recordings" / "episode_0000.mcap").read_text() == "being recorded\n"
    assert not (root / "stages" / LOCK_FILE).exists()  # released when the run ends
    assert demo_main([*argv, "--plan"]) == 0  # a killed run's left-over lock file is free too
    with _claim(root, TAG):
        assert (root / "stages" / LOCK_FILE).is_file()
    (root / "stages" / LOCK_FILE).write_text("pid 1 on elsewhere\n")
    assert demo_main([*argv, "--plan"]) == 0


def test_output_pointing_at_a_file_is_refused_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    _no_stage_may_run(monkeypatch)
    notes = tmp_path / "notes.txt"
    notes.write_text("mine\n")
    for output in (notes, notes / "demo"):
        for extra in ([], ["--plan"]):
            assert demo_main(["--quick", "--output", str(output), *extra]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"{notes} is a file; pass a folder" in err
    assert notes.read_text() == "mine\n"


def test_output_pointing_at_a_folder_of_other_things_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """A fresh demo run deletes ROOT/dataset, ROOT/policy, ... before writing them: a folder
    that is not a demo folder must not lose its own dataset/ to it."""
    _no_stage_may_run(monkeypatch)
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "my_episodes.parquet").write_text("mine\n")
    for extra in ([], ["--plan"]):
        assert demo_main(["--quick", "--output", str(tmp_path), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "holds other things and no demo" in err
    assert (tmp_path / "dataset" / "my_episodes.parquet").read_text() == "mine\n"
    assert not (tmp_path / "stages").exists()
    (tmp_path / "empty").mkdir()
    assert demo_main(["--quick", "--output", str(tmp_path / "empty"), "--plan"]) == 0


def test_an_ignored_hangup_stays_ignored_while_the_trainer_runs() -> None:
    """Under ``nohup`` SIGHUP is ignored: closing the terminal must not stop the demo."""
    from frtc_train.demo.stages import interrupt_on

    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    term = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with interrupt_on(signal.SIGHUP, signal.SIGTERM):
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN)
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGHUP, previous)
        signal.signal(signal.SIGTERM, term)
