"""Recipe schema: typed loading, dotted-path errors with suggestions, overrides, shipped recipes."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import yaml

from frtc_train.cli.main import main
from frtc_train.recipe import RecipeError, load_recipe, recipe_from_data, save_recipe
from frtc_train.recipe.overrides import apply_overrides, parse_override
from frtc_train.recipe.schema import OptimConfig
from frtc_train.trainer.optim import lr_at

RECIPES = sorted((Path(__file__).resolve().parents[3] / "recipes").glob("*.yaml"))
DEBUG = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"


def minimal() -> dict:
    return {"kind": "adapter", "output_dir": "out", "data": {"cache": "c"}}


def error_of(data: dict) -> str:
    with pytest.raises(RecipeError) as info:
        recipe_from_data(data)
    return str(info.value)


def test_defaults_are_the_papers() -> None:
    recipe = recipe_from_data(minimal())
    assert recipe.optim.name == "adam"
    assert recipe.optim.lr == 3e-4 and recipe.optim.final_lr == 1e-6
    assert recipe.optim.schedule == "cosine" and recipe.optim.warmup_steps > 0
    assert recipe.train.batch_size == 128 and recipe.train.steps == 200_000
    assert recipe.train.grad_clip > 0
    assert recipe.task.loss.policy == 10.0
    assert recipe.task.data.cache == "c"


def test_unknown_nested_key_names_full_path_and_nearest() -> None:
    data = minimal() | {"optim": {"lrr": 1e-3}}
    message = error_of(data)
    assert "'optim.lrr'" in message and "did you mean 'optim.lr'" in message


def test_unknown_key_in_task_section_and_at_top_level() -> None:
    msg = error_of(minimal() | {"loss": {"polcy": 1.0}})
    assert "'loss.polcy'" in msg and "'loss.policy'" in msg
    msg = error_of({k: v for k, v in minimal().items() if k != "data"} | {"dat": {"cache": "c"}})
    assert "'dat'" in msg and "'data'" in msg


def test_wrong_type_and_missing_required_key() -> None:
    assert "'train.steps' must be int" in error_of(minimal() | {"train": {"steps": "many"}})
    assert "'train.steps' must be int" in error_of(minimal() | {"train": {"steps": True}})
    assert "missing required key 'data.cache'" in error_of(minimal() | {"data": {"d_max": 3}})
    assert "'precision' must be one of" in error_of(minimal() | {"precision": "fp16"})


def test_checks_at_construction_name_the_field() -> None:
    assert "train.batch_size" in error_of(minimal() | {"train": {"batch_size": 0}})
    assert "loss weight 'obs'" in error_of(minimal() | {"loss": {"obs": -1.0}})
    assert "policy.checkpoint" in error_of(minimal() | {"policy": {"backend": "demo"}})


def test_unknown_kind_suggests() -> None:
    with pytest.raises(Exception, match="did you mean 'adapter'"):
        recipe_from_data(minimal() | {"kind": "adaptor"})


def test_an_unknown_kind_names_the_recipe_file_and_the_key() -> None:
    with pytest.raises(
        RecipeError, match=rf"^recipe {DEBUG}: 'kind': unknown recipe kind 'adaptr'"
    ):
        load_recipe(DEBUG, ["kind=adaptr"])


def test_overrides_are_dotted_and_yaml_typed() -> None:
    assert parse_override("optim.lr=1e-4") == (["optim", "lr"], 1e-4)
    data = apply_overrides(
        minimal(),
        ["optim.lr=1e-4", "data.cameras=[front, wrist]", "data.eval_episodes=[3, 4]",
         "adapter.rollforward.mode=absolute", "train.stop_at=null"],
    )  # fmt: skip
    recipe = recipe_from_data(data)
    assert recipe.optim.lr == pytest.approx(1e-4)
    assert recipe.task.data.cameras == ["front", "wrist"]
    assert recipe.task.data.eval_episodes == [3, 4]
    assert recipe.task.adapter.rollforward == {"mode": "absolute"}
    assert minimal()["data"] == {"cache": "c"}  # the input is not modified


def test_bad_overrides() -> None:
    with pytest.raises(RecipeError, match="not key=value"):
        parse_override("optim.lr")
    with pytest.raises(RecipeError, match=r"'data\.cache' is a value"):
        apply_overrides(minimal(), ["data.cache.x=1"])


def test_resolved_recipe_round_trips(tmp_path: Path) -> None:
    recipe = load_recipe(DEBUG, ["train.steps=7", f"output_dir={tmp_path}"])
    path = save_recipe(recipe, tmp_path)
    again = load_recipe(path)
    assert again == recipe
    assert again.train.steps == 7


@pytest.mark.parametrize("path", RECIPES, ids=[p.name for p in RECIPES])
def test_every_shipped_recipe_validates(path: Path) -> None:
    text = path.read_text()
    first = text.splitlines()[0]
    assert first.startswith("#"), "a recipe opens with a comment"
    assert "frtc-train" in text.split("\nkind:")[0], "the header gives the launch command"
    kind = yaml.safe_load(text)["kind"]
    recipe = load_recipe(path)
    assert recipe.kind == kind


def test_paper_recipes_use_paper_hyperparameters() -> None:
    for name in ("smolvla_adapter.yaml", "pi05_adapter.yaml"):
        recipe = load_recipe(DEBUG.parent / name)
        assert (recipe.optim.lr, recipe.optim.final_lr) == (3e-4, 1e-6)
        assert recipe.train.batch_size == 128 and recipe.train.steps == 200_000
        assert recipe.task.loss.policy == 10.0 and recipe.precision in ("auto", "bf16")


def test_cli_reports_a_bad_key_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(DEBUG), "optim.lrr=1", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "optim.lrr" in err and "did you mean 'optim.lr'" in err


def test_cli_dry_run_prints_resolved_recipe(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", str(DEBUG), "optim.lr=0.5", "--dry-run"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["optim"]["lr"] == 0.5 and printed["kind"] == "adapter"
    assert printed["optim"]["betas"] == [0.9, 0.999]  # defaults filled in


def test_learning_rate_schedule() -> None:
    cfg = OptimConfig(lr=1.0, final_lr=0.01, warmup_steps=10)
    lrs = [lr_at(s, 110, cfg) for s in range(110)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert lrs[10] == pytest.approx(1.0) and lrs[-1] == pytest.approx(0.01)
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))
    constant = OptimConfig(lr=0.5, warmup_steps=0, schedule="constant")
    assert {lr_at(s, 20, constant) for s in range(20)} == {0.5}
