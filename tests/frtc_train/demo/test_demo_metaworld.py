"""``make demo-metaworld-quick``: the whole path in MetaWorld at toy size (CI's slow test).

record-env -> policy -> misalignment -> cache -> adapter -> ablation -> validate --env, through
``python -m frtc_train.demo --env metaworld:push-v3 --quick``. Needs ``frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_train.demo.cli import main
from frtc_train.simeval.modes import DEFAULT_MODES


@pytest.mark.slow
def test_quick_metaworld_demo(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("metaworld")
    root = tmp_path / "demo"
    argv = ["--env", "metaworld:push-v3", "--quick", "--output", str(root), "--device", "cpu"]
    assert main([*argv, "--quiet"]) == 0
    info = json.loads((root / "dataset" / "meta" / "info.json").read_text())
    assert info["robot_type"] == "sawyer_metaworld_relative_eef" and info["fps"] == 80
    results = json.loads((root / "validation" / "results.json").read_text())
    assert results["settings"]["env"] == "metaworld:push-v3"
    modes = {r["mode"] for r in results["rows"]}
    assert set(DEFAULT_MODES) <= modes and "futurertc[no_lpolicy]" in modes
    mis = json.loads((root / "misalignment" / "results.json").read_text())
    assert len({r["mode"] for r in mis["rows"]}) == 9  # sync + the 8 misalignment cells
    assert "== validation" in capsys.readouterr().out
    assert main([*argv, "--plan"]) == 0  # a second run reuses every stage
    assert capsys.readouterr().out.count(": reuse") == 7
