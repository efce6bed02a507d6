"""The README's main job: ``python -m frtc_data.testing.sample OUTDIR``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.testing.sample import FORMATS, MARKER, main, prepare


@pytest.mark.integration
def test_sample_converts_and_verifies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sample"
    assert main([str(out), "--duration", "1.0"]) == 0
    text = capsys.readouterr().out
    assert f"{len(FORMATS)} episodes" in text and "camera frames match the recordings" in text
    report = json.loads((out / "report.json").read_text())
    assert report["totals"]["episodes"] == len(FORMATS) and report["totals"]["stale_ticks"] == 0
    assert (out / "dataset" / "meta" / "info.json").is_file()


def test_rerun_replaces_only_its_own_folder(tmp_path: Path) -> None:
    prepare(tmp_path / "s")
    (tmp_path / "s" / "old.txt").write_text("from an earlier run")
    prepare(tmp_path / "s")
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [MARKER]
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(FrtcUserError, match="not made by the sample"):
        prepare(tmp_path)
    assert (tmp_path / "mine.txt").read_text() == "keep me"
