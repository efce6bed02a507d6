"""``--env libero:SUITE`` is refused when the name is parsed, with what LIBERO needs.

LIBERO cannot run next to frtc's MuJoCo 4 (docs/metaworld.md, "LIBERO"). The name used to pass
the parse and fail later: ``validate`` loaded the policy and then said "unknown MetaWorld task
'libero_10'", and a recipe's ``validate.env: libero:...`` passed its check, so the run trained
to the end before its validation failed.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from frtc_data.envs import parse_env_name
from frtc_data.errors import FrtcUserError

NEEDS = "needs LeRobot's LIBERO extra (hf-libero"


@pytest.mark.parametrize("name", ["libero:libero_10", "libero:libero_spatial/3"])
def test_parsing_a_libero_name_says_what_it_needs(name: str) -> None:
    with pytest.raises(FrtcUserError, match=re.escape(NEEDS)) as err:
        parse_env_name(name)
    assert "\n" not in str(err.value)


def test_validate_names_libero_not_a_metaworld_task(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from frtc_train.cli.main import main
    from frtc_train.policies.demo_policy.model import save_demo_policy
    from tests.fixtures.validation_factory import tiny_policy_net

    policy = save_demo_policy(
        tiny_policy_net(8, cameras=["observation.images.corner2"]), tmp_path / "policy"
    )
    argv = ["validate", "--policy", str(policy), "--env", "libero:libero_10", "--modes", "sync"]
    assert main([*argv, "--output", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert NEEDS in err and "MetaWorld task" not in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_recipe_with_a_libero_validate_env_fails_its_check() -> None:
    from frtc_train.cli.train import check_validation_env

    expected = re.escape(f"validate.env: --env libero:libero_goal {NEEDS}")
    with pytest.raises(FrtcUserError, match=expected):
        check_validation_env("libero:libero_goal")
