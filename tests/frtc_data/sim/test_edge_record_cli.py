"""record-sim and replay as a user runs them: existing outputs, interruptions, --tolerance."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim import SimConfig
from frtc_data.sim.record import SUMMARY_FILE, Driver, record_run, teleop_driver
from frtc_data.sim.rollout import RolloutResult

SMALL = SimConfig(image_size=(32, 32))


def _record(out: Path, *extra: str) -> int:
    argv = ["record-sim", "--output", str(out), "--size", "32", "32", "--quiet", *extra]
    return frtc_data(argv if "--episodes" in extra else [*argv, "--episodes", "1"])


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` (hidden ones included) -> its bytes (None for a folder)."""
    return {
        str(p.relative_to(root)): None if p.is_dir() else p.read_bytes()
        for p in sorted(root.rglob("*"))
    }


def test_overwrite_replaces_recordings_only_and_user_files_do_not_block(tmp_path: Path) -> None:
    """Files of the user's that start with ``episode_`` are neither recordings that block a run
    nor deleted by ``--overwrite``; every earlier recording (also a longer run's) is."""
    out = tmp_path / "rec"
    (out / "episode_plots").mkdir(parents=True)
    (out / "episode_plots" / "a.png").write_bytes(b"png")
    (out / "episode_notes.txt").write_text("mine")
    (out / "notes.txt").write_text("mine")
    assert _record(out, "--episodes", "2") == 0  # no earlier recordings: nothing to overwrite
    assert (out / "episode_000001.mcap").is_file()
    assert _record(out, "--overwrite") == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "episode_000000.mcap",
        "episode_notes.txt",
        "episode_plots",
        "notes.txt",
        SUMMARY_FILE,
    ]
    assert (out / "episode_plots" / "a.png").read_bytes() == b"png"
    assert (out / "episode_notes.txt").read_text() == "mine"
    assert len(json.loads((out / SUMMARY_FILE).read_text())["episodes"]) == 1


def _interrupted_driver(after: int) -> Driver:
    """The teleop driver, interrupted (Ctrl-C) when episode ``after`` starts."""
    calls = {"n": 0}

    def driver(*args: Any) -> RolloutResult:
        calls["n"] += 1
        if calls["n"] > after:
            raise KeyboardInterrupt
        return teleop_driver(*args)

    return driver


def test_an_interrupted_run_leaves_the_output_as_it_was(tmp_path: Path) -> None:
    """Ctrl-C in episode 1 leaves no recording of the run (episode 0 was complete) and,
    with ``overwrite``, the earlier run untouched; a rerun then needs no ``--overwrite``."""
    out = tmp_path / "rec"
    with pytest.raises(KeyboardInterrupt):
        record_run(out, 3, config=SMALL, progress=False, driver=_interrupted_driver(1))
    assert _tree(out) == {}
    assert _record(out) == 0
    before = _tree(out)
    with pytest.raises(KeyboardInterrupt):
        record_run(
            out, 3, config=SMALL, progress=False, overwrite=True, driver=_interrupted_driver(1)
        )
    assert _tree(out) == before


def test_summary_names_the_scene_and_its_preset(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    assert _record(out, "--scene", "push-slide", "--operator", "steady") == 0
    summary = json.loads((out / SUMMARY_FILE).read_text())
    assert (summary["scene"], summary["preset"]) == ("push-slide", "frtc-sim-slide")
    assert summary["operator"] == "steady"


@pytest.fixture(scope="module")
def slide_as_push(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A push-slide recording converted with the push scene's preset (the wrong one): moved
    away from its record_sim.json first, which convert would refuse it by."""
    root = tmp_path_factory.mktemp("wrong-preset")
    assert _record(root / "rec", "--scene", "push-slide") == 0
    moved = root / "moved"
    moved.mkdir()
    for recording in (root / "rec").glob("episode_*"):
        recording.rename(moved / recording.name)
    recordings = [str(p) for p in sorted(moved.glob("episode_*"))]
    argv = ["convert", *recordings, "--preset", "frtc-sim", "--output", str(root / "data")]
    assert frtc_data(argv) == 0
    return root / "data"


def test_failing_tolerance_exits_1_with_one_line_saying_what_failed(
    slide_as_push: Path, capsys: pytest.CaptureFixture
) -> None:
    capsys.readouterr()
    assert frtc_data(["replay", str(slide_as_push), "--tolerance", "1e-4", "--quiet"]) == 1
    captured = capsys.readouterr()
    assert captured.out.startswith("replayed 1 episodes")
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "exceeds --tolerance 0.0001" in err[0] and "episode 0" in err[0]
    assert "recorded success not reproduced in episode(s) 0" in err[0]
    assert "preset of the scene" in err[0]
    # the friction differs: within a loose tolerance the puck still misses the goal
    assert frtc_data(["replay", str(slide_as_push), "--tolerance", "1", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "exceeds" not in err and "success not reproduced in episode(s) 0" in err


@pytest.mark.parametrize("tolerance", ["nan", "-1"])
def test_a_tolerance_that_cannot_be_met_or_missed_is_refused(
    slide_as_push: Path, capsys: pytest.CaptureFixture, tolerance: str
) -> None:
    """``--tolerance nan`` used to pass every dataset (no error exceeds NaN), -1 to fail all."""
    capsys.readouterr()
    argv = ["replay", str(slide_as_push), f"--tolerance={tolerance}", "--quiet"]
    assert frtc_data(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tolerance must be a number >= 0" in err[0]


def test_a_report_path_that_is_a_folder_is_refused_before_replaying(
    slide_as_push: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    capsys.readouterr()
    assert frtc_data(["replay", str(slide_as_push), "--report", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "is a folder" in captured.err


def test_a_report_below_a_file_is_refused_before_replaying(
    slide_as_push: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    (tmp_path / "notes").write_text("mine")
    capsys.readouterr()
    report = tmp_path / "notes" / "replay.json"
    assert frtc_data(["replay", str(slide_as_push), "--report", str(report)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    assert f"cannot write --report {report}: {tmp_path / 'notes'} is a file" in captured.err
    assert (tmp_path / "notes").read_text() == "mine"
