"""Recipe files and values users get wrong: each one is a one-line RecipeError naming the fix."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.recipe import RecipeError, load_recipe, recipe_from_data
from frtc_train.recipe.overrides import parse_override

DEBUG = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"


def minimal() -> dict:
    return {"kind": "adapter", "output_dir": "out", "data": {"cache": "c"}}


def load_error(tmp_path: Path, text: str) -> str:
    path = tmp_path / "recipe.yaml"
    path.write_text(text)
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    return message


def test_a_key_given_twice_is_refused_naming_it_and_its_line(tmp_path: Path) -> None:
    # plain YAML keeps the last value silently: the run would train on the other cache
    text = "kind: adapter\noutput_dir: out\ndata:\n  cache: a\n  d_max: 4\n  cache: b\n"
    message = load_error(tmp_path, text)
    assert "key 'cache' is given twice" in message and "line 6" in message


def test_merge_keys_are_not_duplicates(tmp_path: Path) -> None:
    path = tmp_path / "recipe.yaml"
    path.write_text(
        "kind: adapter\noutput_dir: out\ndata:\n  <<: {cache: a, d_max: 3}\n  d_max: 5\n"
    )
    assert load_recipe(path).task.data.d_max == 5  # an explicit key overrides a merged one


def test_invalid_yaml_says_what_and_where(tmp_path: Path) -> None:
    message = load_error(tmp_path, "kind: adapter\n\toutput_dir: out\n")
    assert "found character '\\t' that cannot start any token (line 2, column 1)" in message


@pytest.mark.parametrize(
    ("text", "expected"),
    [("", "is empty"), ("# only a comment\n", "is empty"), ("- kind: adapter\n", "holds a list")],
)
def test_a_recipe_that_is_not_a_mapping_says_what_it_is(
    tmp_path: Path, text: str, expected: str
) -> None:
    message = load_error(tmp_path, text)
    assert expected in message and "a recipe is a mapping of sections" in message


def test_a_folder_given_as_the_recipe_is_named_a_folder(tmp_path: Path) -> None:
    with pytest.raises(RecipeError, match="is a folder; pass a recipe YAML file"):
        load_recipe(tmp_path)


def test_of_a_key_given_twice_the_last_override_wins() -> None:
    # a wrapper's base overrides, then the caller's own (as Hydra and argparse order them)
    recipe = load_recipe(DEBUG, ["train.steps=7", "optim.lr=1e-4", "train.steps=9"])
    assert recipe.train.steps == 9 and recipe.optim.lr == pytest.approx(1e-4)


def test_an_override_value_that_is_not_yaml_is_one_line() -> None:
    # what the shell leaves of an unquoted `data.cameras=[front, wrist]`
    with pytest.raises(RecipeError) as info:
        parse_override("data.cameras=[front,")
    message = str(info.value)
    assert len(message.splitlines()) == 1
    assert "(line 1, column" in message and "quote it" in message


@pytest.mark.parametrize(
    ("optim", "expected"),
    [
        ({"eps": -1.0}, "optim.eps must be > 0"),
        ({"eps": 0}, "optim.eps must be > 0"),
        ({"weight_decay": -0.1}, "optim.weight_decay must be >= 0"),
        ({"lr": 1e-5, "final_lr": 1e-3}, "optim.final_lr (0.001) is above optim.lr (1e-05)"),
    ],
)
def test_optimiser_values_torch_would_refuse_or_misuse(optim: dict, expected: str) -> None:
    with pytest.raises(RecipeError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        recipe_from_data(minimal() | {"optim": optim})


def test_a_rising_final_lr_is_fine_with_a_constant_schedule() -> None:
    constant = {"lr": 1e-5, "final_lr": 1e-3, "schedule": "constant"}
    recipe = recipe_from_data(minimal() | {"optim": constant})
    assert recipe.optim.final_lr > recipe.optim.lr


@pytest.mark.parametrize(("resume", "hint"), [("autoo", "'auto'"), ("nevr", "'never'"), ("", "")])
def test_a_mistyped_resume_mode_is_not_taken_for_a_folder(resume: str, hint: str) -> None:
    with pytest.raises(RecipeError, match="resume must be auto, never or a checkpoints/step_"):
        recipe_from_data(minimal() | {"resume": resume})
    if hint:
        with pytest.raises(RecipeError, match=f"did you mean {hint}"):
            recipe_from_data(minimal() | {"resume": resume})


def test_a_home_relative_path_is_expanded(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    # the shell does not expand `~` inside key=~/x or in YAML: without this the run would
    # land in a folder literally called "~" under the current directory
    monkeypatch.setenv("HOME", str(tmp_path))
    recipe = load_recipe(
        DEBUG,
        ["output_dir=~/runs/a", "resume=~/runs/b/checkpoints/step_00000002",
         "policy.backend=demo", "policy.checkpoint=~/p", "validate.output=~/v",
         "validate.compare={other: ~/o}"],
    )  # fmt: skip
    assert recipe.output_dir == str(tmp_path / "runs" / "a")
    assert recipe.resume == str(tmp_path / "runs" / "b" / "checkpoints" / "step_00000002")
    assert recipe.task.validate.output == str(tmp_path / "v")
    assert recipe.task.validate.compare == {"other": str(tmp_path / "o")}


def test_relative_paths_stay_relative_to_the_current_directory() -> None:
    recipe = load_recipe(DEBUG, ["output_dir=runs/a", "resume=auto"])
    assert recipe.output_dir == "runs/a" and recipe.task.data.cache == "outputs/debug_cache"


def test_a_delay_longer_than_the_chunk_is_refused() -> None:
    # a chunk is computed while the previous one runs, so d <= K <= H: d_max > H is never usable
    with pytest.raises(RecipeError, match=r"data\.d_max \(20\) is above data\.chunk_size \(16\)"):
        recipe_from_data(minimal() | {"data": {"cache": "c", "d_max": 20, "chunk_size": 16}})
    equal = recipe_from_data(minimal() | {"data": {"cache": "c", "d_max": 16, "chunk_size": 16}})
    assert equal.task.data.d_max == 16


@pytest.mark.parametrize(
    ("override", "key"),
    [("optim.lr=.nan", "optim.lr"), ("loss.state=.NaN", "loss.state"),
     ("optim.eps=.nan", "optim.eps"), ("train.grad_clip=.nan", "train.grad_clip")],
)  # fmt: skip
def test_a_nan_value_is_refused_naming_its_key(override: str, key: str) -> None:
    """NaN passes every range check (``nan < 0`` is False): ``optim.lr=.nan`` and
    ``optim.eps=.nan`` ended in torch's traceback, ``loss.state=.nan`` and
    ``train.grad_clip=.nan`` trained silently without the term or the clipping."""
    with pytest.raises(RecipeError) as info:
        load_recipe(DEBUG, [override])
    assert str(info.value) == f"recipe {DEBUG}: '{key}' is NaN; give a finite number"


def test_a_run_folder_given_as_the_recipe_names_its_resolved_recipe(tmp_path: Path) -> None:
    from frtc_train.recipe.loader import save_recipe

    save_recipe(load_recipe(DEBUG, ["data.cache=c"]), tmp_path)
    with pytest.raises(RecipeError) as info:
        load_recipe(tmp_path)
    assert str(info.value) == (
        f"recipe {tmp_path} is a folder (a frtc-train run folder; its "
        f"resolved recipe is {tmp_path / 'recipe.yaml'}); pass a recipe YAML file (see recipes/)"
    )
