"""``evaluate-policy`` / ``record-rollouts`` / ``validate`` with ``--env``: the built-in scene's
options are refused next to ``--env`` with one line, before the policy loads (they were
silently ignored: ``--scene push-slide`` or ``--jpeg-quality 50`` ran the env as if they were
not there)."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.cli.main import main

ENV = ["--env", "metaworld:reach-v3", "--episodes", "1"]


@pytest.mark.parametrize(
    ("verb", "extra", "named"),
    [
        (["evaluate-policy"], ["--scene", "push-slide"], "--scene"),
        (["evaluate-policy"], ["--jpeg-quality", "50"], "--jpeg-quality"),
        (["record-rollouts"], ["--scene", "push", "--output", "rollouts"], "--scene"),
        (["validate", "--policy"], ["--scene", "push-slide", "--output", "rollouts"], "--scene"),
        (
            ["validate", "--policy"],
            ["--jpeg-quality", "50", "--output", "rollouts"],
            "--jpeg-quality",
        ),
    ],
)
def test_a_scene_option_next_to_env_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], verb: list[str], extra: list[str],
    named: str,
) -> None:  # fmt: skip
    extra = [str(tmp_path / a) if a == "rollouts" else a for a in extra]
    assert main([*verb, str(tmp_path / "no-policy"), *ENV, *extra]) == 2
    err = capsys.readouterr().err
    assert f"{named} is an option of the built-in scene" in err and "metaworld:reach-v3" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "rollouts").exists()
