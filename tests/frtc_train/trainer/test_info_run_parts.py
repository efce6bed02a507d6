"""``frtc-train info`` pointed at a run's ``checkpoints/`` folder or its ``checkpoints/latest``
file (what tab completion gives): it describes the run, as for the run folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.cli.main import main
from tests.fixtures.debug_runs import debug_cache, train_debug


@pytest.mark.parametrize("part", ["checkpoints", "checkpoints/latest"])
def test_the_checkpoints_folder_or_its_latest_file_describes_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], part: str
) -> None:
    """The folder was refused as "not a frtc-train run", the file read as a recipe ("recipe
    .../latest holds a str, not a mapping")."""
    run = tmp_path / "run"
    train_debug(debug_cache(tmp_path / "cache", [12, 10, 9]), run, "train.stop_at=2")
    capsys.readouterr()
    code = main(["info", str(run / part), "--repeats", "1"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert f"run         {run} (kind adapter)" in out.splitlines()
    assert "progress    step 2 of 4: stopped; its training command resumes it (resume: auto)" in out
