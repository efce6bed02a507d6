"""``frtc-data record-env --output=~/DATASET``: a ``~`` the shell left as it is (after ``=``, or
quoted in a script or Makefile variable).

Before: the dataset writer expanded ``~`` and wrote the dataset into the home folder, but the
summary went to ``./~/DATASET.record_env.json``, which does not exist: after the whole recording
the command died with a FileNotFoundError traceback (exit 1), its summary lost.
Needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration


def test_a_tilde_output_puts_the_summary_beside_the_dataset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    pytest.importorskip("metaworld")
    from frtc_data.cli.main import main

    home, cwd = tmp_path / "home", tmp_path / "cwd"
    home.mkdir(), cwd.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(cwd)
    argv = ["record-env", "--env", "metaworld:reach-v3", "--episodes", "1", "--size", "32", "32"]
    assert main([*argv, "--output=~/mw", "--quiet"]) == 0
    assert "Traceback" not in capsys.readouterr().err
    summary = json.loads((home / "mw.record_env.json").read_text())
    info = json.loads((home / "mw" / "meta" / "info.json").read_text())
    assert summary["episodes_kept"] == info["total_episodes"] == 1
    assert list(cwd.iterdir()) == []
