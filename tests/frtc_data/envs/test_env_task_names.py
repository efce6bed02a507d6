"""MetaWorld task names a LeRobot user types that are not one task: LeRobot's comma list
(``--env.task=push-v3,reach-v3``) and a benchmark's name (``MT50``).

The list used to be read as one misspelt name (``did you mean push-back-v3, reach-v3, ...``,
leading with a task the user never named), the benchmark got no hint at all.
Needs ``pip install frtc[metaworld]`` (the task table is LeRobot's).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_data.cli.main import main
from frtc_data.envs import parse_env_name
from frtc_data.errors import FrtcUserError


@pytest.mark.parametrize(
    ("task", "named"),
    [("push-v3,reach-v3", "metaworld:push-v3, metaworld:reach-v3"),
     ("assembly-v3, dial_turn", "metaworld:assembly-v3, metaworld:dial-turn-v3")],
)  # fmt: skip
def test_a_comma_list_of_tasks_names_each_task(task: str, named: str) -> None:
    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError) as err:
        parse_env_name(f"metaworld:{task}")
    message = str(err.value)
    assert message.startswith(f"{task!r} names 2 tasks and frtc runs one task per --env"), message
    assert f"run each on its own, {named};" in message and "did you mean" not in message


@pytest.mark.parametrize("task", ["MT50", "mt10", "ML45"])
def test_a_benchmark_name_says_frtc_runs_one_task(task: str) -> None:
    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError) as err:
        parse_env_name(f"metaworld:{task}")
    assert str(err.value).startswith(f"{task!r} is a MetaWorld benchmark and frtc runs one task")


def test_record_env_refuses_a_task_list_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("metaworld")
    out = tmp_path / "ds"
    argv = ["record-env", "--env", "metaworld:push-v3,reach-v3", "--episodes", "1"]
    assert main([*argv, "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "names 2 tasks" in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("task", "first"),
    [("push-v3-goal-observable", "push-v3"), ("door-open-v3-goal-hidden", "door-open-v3"),
     ("SawyerPushEnvV3", "push-v3"), ("sawyer_push_v3", "push-v3"),
     ("SawyerButtonPressTopdownEnvV3", "button-press-topdown-v3"), ("pick place", "pick-place-v3")],
)  # fmt: skip
def test_metaworlds_own_names_lead_with_the_task(task: str, first: str) -> None:
    """MetaWorld's env-dict names (``-goal-observable``) and class names led with other tasks
    (``push-wall-v3``, ``stick-push-v3``, ``drawer-open-v3``), and ``pick place`` was read as a
    list of two tasks, both named ``pick-place-v3``."""
    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError) as err:
        parse_env_name(f"metaworld:{task}")
    message = str(err.value)
    assert message.startswith(f"unknown MetaWorld task {task!r} (did you mean {first},"), message
