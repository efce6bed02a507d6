"""``frtc-data record-sim`` options a user gets wrong: an --output that cannot be created, an
--fps the simulator cannot step at, a run stopped before its first recording is in place."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim import SimConfig
from frtc_data.sim.record import record_run, teleop_driver
from frtc_data.sim.rollout import RolloutResult


def _record_sim(out: Path, *extra: str) -> int:
    argv = ["record-sim", "--episodes", "1", "--output", str(out), "--size", "16", "16"]
    return frtc_data([*argv, "--quiet", *extra])


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    return lines[0]


def test_an_output_below_a_file_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    out = tmp_path / "notes.txt" / "rec"
    assert _record_sim(out) == 2
    assert "cannot create --output" in _one_line_error(capsys)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_an_fps_that_does_not_divide_the_physics_rate_names_the_rates_that_do(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rec"
    assert _record_sim(out, "--fps", "7") == 2
    line = _one_line_error(capsys)
    assert line.startswith("frtc-data: error: --fps 7 ") and "600 Hz" in line
    assert "10, 12, 15, 20, 24, 25, 30" in line and "physics_hz" not in line
    assert not out.exists()
    assert _record_sim(out, "--fps", "20") == 0  # one it names records


def _interrupt_at_start(*args: Any) -> RolloutResult:
    del args
    raise KeyboardInterrupt


def test_an_interrupted_run_removes_the_folders_it_created(tmp_path: Path) -> None:
    """Ctrl-C before any recording is in place leaves no empty --output (nor the parents the
    run made for it) behind; a folder that was there before stays."""
    out = tmp_path / "new" / "rec"
    config = SimConfig(image_size=(16, 16))
    with pytest.raises(KeyboardInterrupt):
        record_run(out, 2, config=config, progress=False, driver=_interrupt_at_start)
    assert not (tmp_path / "new").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(KeyboardInterrupt):
        record_run(kept, 2, config=config, progress=False, driver=_interrupt_at_start)
    assert kept.is_dir() and list(kept.iterdir()) == []
    records = record_run(out, 1, config=config, progress=False, driver=teleop_driver)
    assert [Path(r.path).name for r in records] == ["episode_000000.mcap"]


def test_recordings_of_a_scene_converted_with_another_scenes_preset_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """push-slide recordings as ``frtc-sim`` would claim the push scene's physics and
    absolute targets (its robot_type); the summary beside them says which preset is theirs."""
    out = tmp_path / "rec"
    assert (
        frtc_data([*argv_rec(out), "--quiet", "--scene", "push-slide", "--operator", "steady"]) == 0
    )
    data = tmp_path / "ds"
    recording = str(next(out.glob("episode_*")))
    argv = ["convert", recording, "--preset", "frtc-sim", "--output", str(data), "--quiet"]
    capsys.readouterr()
    assert frtc_data(argv) == 2
    assert "convert them with --preset frtc-sim-slide" in _one_line_error(capsys)
    assert not data.exists()
    assert frtc_data([*argv[:3], "frtc-sim-slide", *argv[4:]]) == 0
    # push and push-relative are the same recordings: either preset converts them
    push = tmp_path / "push"
    assert frtc_data([*argv_rec(push), "--quiet", "--scene", "push-relative"]) == 0
    recording = str(next(push.glob("episode_*")))
    assert frtc_data(["convert", recording, "--preset", "frtc-sim", "--output",
                      str(tmp_path / "ds-abs"), "--quiet"]) == 0  # fmt: skip


def argv_rec(out: Path) -> list[str]:
    return ["record-sim", "--episodes", "1", "--output", str(out), "--size", "32", "32"]


@pytest.mark.integration
def test_the_next_step_printed_at_another_fps_converts_a_dataset_that_replays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """At --fps 20 the printed convert command lays fps: 20 over the preset; without it convert
    refuses (it resampled to the preset's 30 fps, and replay missed by ~0.01 rad)."""
    import shlex
    import subprocess

    rec = tmp_path / "rec"
    argv = ["record-sim", "--episodes", "1", "--output", str(rec), "--fps", "20"]
    assert frtc_data([*argv, "--size", "32", "32", "--operator", "steady"]) == 0
    hint = capsys.readouterr().out.strip().splitlines()[-1]
    assert hint.startswith("next: ") and "fps: 20" in hint, hint
    command = hint.removeprefix("next: ").replace("data/sim", shlex.quote(str(tmp_path / "ds")))
    frtc = Path(sys.executable).with_name("frtc-data")
    command = command.replace("frtc-data ", f"{shlex.quote(str(frtc))} ")
    done = subprocess.run(command + " --quiet", shell=True, cwd=tmp_path, capture_output=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert frtc_data(["replay", str(tmp_path / "ds"), "--tolerance", "0"]) == 0
    # without it, convert refuses (it resampled to 30 fps, silently) and names the fix
    recordings = [str(p) for p in sorted(rec.glob("episode_*"))]
    argv = ["convert", *recordings, "--preset", "frtc-sim", "--output", str(tmp_path / "ds30")]
    capsys.readouterr()
    assert frtc_data(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "at 20 fps" in err[0] and "'fps: 20'" in err[0], err
    assert not (tmp_path / "ds30").exists()
