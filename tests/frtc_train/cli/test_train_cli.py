"""``frtc-train [train] RECIPE [key=value ...]``: argument order, verb typos, and a recipe's
``validate:`` section checked before training rather than after it."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from frtc_train.cli.main import main
from tests.fixtures.latent_cache_factory import write_latent_cache

DEBUG = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"


def test_a_flag_between_overrides_is_read(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(DEBUG), "optim.lr=0.5", "--dry-run", "train.steps=3"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["optim"]["lr"] == 0.5 and printed["train"]["steps"] == 3


def test_a_mistyped_verb_is_named_as_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["valdiate", "outputs/run"]) == 2
    err = capsys.readouterr().err
    assert "'valdiate' is neither a verb nor a recipe file (did you mean 'validate'" in err


def test_an_override_before_the_recipe_says_to_put_the_recipe_first(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """It was called a mistyped verb ("did you mean 'train'?")."""
    assert main(["train.steps=3", str(DEBUG)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "frtc-train: error: 'train.steps=3' is an override: give the recipe first, then "
        "key=value overrides (frtc-train RECIPE.yaml train.steps=3)"
    )


def test_a_missing_recipe_file_is_still_called_a_recipe(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["no_such_recipe.yaml"]) == 2
    assert "recipe no_such_recipe.yaml does not exist" in capsys.readouterr().err


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "cache"
    cams = {"observation.images.front": ((2, 3), 8, "float16")}
    return write_latent_cache(root, [12, 10, 9], cameras=cams, values="random")


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        (["validate.modes=[futurtc]"], "unknown mode 'futurtc' (did you mean 'futurertc'"),
        (["validate.scene=pushh"], "unknown scene 'pushh' (did you mean 'push'"),
        (["validate.compare={old: /nonexistent}"], "/nonexistent holds no exported adapter"),
        (["validate.execute=8"], "executes A[0:8] but the policy's chunk has only 4 actions"),
        (["validate.execute=2", "validate.delays=[3]"], "delay 3 is outside 0..K=2"),
        (["validate.execute=3", "validate.delays=[2]", "validate.modes=[naive_async]"],
         "mode naive_async executes A[2:5] at d = 2 but the policy's chunk has only 4 actions"),
        (["validate.execute=3", "validate.delays=[2]", "validate.modes=[te]"],
         "mode te executes A[2:5] at d = 2"),  # te runs on naive_async's runtime: named as te
        (["validate.delays=[2, 2]"], "validate.delays lists 2 twice"),
        (["validate.modes=[stale, stale]"], "validate.modes lists 'stale' twice"),
        (["data.action_space=delt"], "data.action_space 'delt' is not one of auto"),
        (["data.cameras=[front, front]"], "data.cameras lists 'front' twice"),
        (["data.cameras=[]"], "data.cameras is empty: name the cameras the policy reads"),
        (["validate.execute=4", "validate.delays=[4]", "data.d_max=3", "validate.modes=[scm]"],
         "delay 4 is above data.d_max=3"),
    ],
)  # fmt: skip
def test_the_validate_section_is_checked_before_training(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], section: list, expected: str
) -> None:
    out = tmp_path / "run"
    policy = ["policy.backend=demo", "policy.checkpoint=unused", "validate.episodes=1"]
    assert main([str(DEBUG), f"data.cache={cache}", f"output_dir={out}", *policy, *section]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()  # nothing trained, nothing written


def test_delays_a_sync_only_validation_may_use(cache: Path, tmp_path: Path) -> None:
    """``sync`` waits for each chunk: its delay may exceed K, and no adapter runs."""
    from frtc_train.cli.train import check_validate_section
    from frtc_train.recipe import load_recipe

    recipe = load_recipe(
        DEBUG,
        [f"data.cache={cache}", f"output_dir={tmp_path / 'run'}", "policy.backend=demo",
         "policy.checkpoint=unused", "validate.modes=[sync]", "validate.execute=2",
         "validate.delays=[6]"],
    )  # fmt: skip
    check_validate_section(recipe)  # no error


@pytest.mark.parametrize(
    ("override", "said"),
    [
        ("adapter.rollforward.mode=absolut", "mode 'absolut' is unknown (did you mean 'absolute'"),
        ("adapter.rollforward.gian=auto", "adapter.rollforward.gian is not an option of mode"),
    ],
)
def test_a_dry_run_refuses_a_misspelt_rollforward(
    override: str, said: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """The roll-forward's names need no cache: a dry run that called them valid let the
    mistake through to the training run."""
    assert main([str(DEBUG), override, "--dry-run"]) == 2
    assert said in capsys.readouterr().err
