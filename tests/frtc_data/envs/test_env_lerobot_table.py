"""LeRobot's MetaWorld table (``lerobot.envs.metaworld``) next to a MetaWorld it does not fit.

LeRobot's table names each task's scripted expert class in ``metaworld.policies``. Another
MetaWorld release that renames one made every ``--env metaworld:...`` die in a bare
AttributeError traceback; a task LeRobot lists without an expert passed the name check and
then died in a KeyError, in ``record-env`` after its dataset folder was opened. The real
table is edited here (one entry taken out), as such an install would have it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from frtc_data.envs import parse_env_name
from frtc_data.errors import FrtcUserError

pytestmark = pytest.mark.integration


def test_a_renamed_expert_class_is_one_line_naming_metaworld(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pytest.importorskip("metaworld")
    import lerobot.envs.metaworld  # noqa: F401  # the module monkeypatch puts back afterwards
    import metaworld.policies

    monkeypatch.delattr(metaworld.policies, "SawyerReachV3Policy")
    monkeypatch.delitem(sys.modules, "lerobot.envs.metaworld")
    with pytest.raises(FrtcUserError, match="does not import with the installed MetaWorld") as err:
        parse_env_name("metaworld:push-v3")
    assert "SawyerReachV3Policy" in str(err.value) and "metaworld==3.0.0" in str(err.value)


def test_a_task_without_an_expert_is_refused_by_name(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    pytest.importorskip("metaworld")
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING

    from frtc_data.cli.main import main

    monkeypatch.delitem(TASK_POLICY_MAPPING, "reach-v3")
    with pytest.raises(FrtcUserError, match="has no scripted expert"):
        parse_env_name("metaworld:reach-v3")
    out = tmp_path / "ds"
    argv = ["record-env", "--env", "metaworld:reach-v3", "--episodes", "1", "--size", "32", "32"]
    assert main([*argv, "--output", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no scripted expert" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
