"""docs/training.md, "Paths": a leading ``~`` in a recipe path is expanded and "the resolved
``recipe.yaml`` holds the expanded path" - for ``data.cache``, ``data.dataset`` and
``policy.checkpoint`` too, so the verbs that read a run's ``recipe.yaml`` (``validate RUN``,
``serve``, the recipe's own ``validate:`` section) find the policy."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.recipe.loader import load_recipe, recipe_to_data

RECIPES = Path(__file__).resolve().parents[3] / "recipes"


@pytest.mark.parametrize(
    ("recipe", "overrides", "keys"),
    [
        ("debug.yaml", ["data.cache=~/cache", "policy.backend=demo", "policy.checkpoint=~/policy"],
         [("data", "cache"), ("policy", "checkpoint")]),
        ("demo_policy.yaml", ["data.dataset=~/data"], [("data", "dataset")]),
    ],
)  # fmt: skip
def test_resolved_recipe_holds_home_paths_expanded(
    recipe: str, overrides: list[str], keys: list[tuple[str, str]], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.setenv("HOME", str(tmp_path))
    for name in ("cache", "policy", "data"):
        (tmp_path / name).mkdir()
    data = recipe_to_data(load_recipe(RECIPES / recipe, overrides))
    for section, key in keys:
        assert data[section][key] == str(tmp_path / data[section][key].rsplit("/", 1)[-1])


def test_a_run_saved_with_a_home_checkpoint_is_validated_from_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run whose recipe.yaml still holds ``~/policy`` (saved before the expansion) finds it."""
    import argparse

    import yaml

    from frtc_train.cli.validate import RECIPE_FILE, resolve_policy

    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "policy").mkdir()
    run = tmp_path / "run"
    run.mkdir()
    (run / RECIPE_FILE).write_text(yaml.safe_dump({"policy": {"checkpoint": "~/policy"}}))
    args = argparse.Namespace(policy=None, backend=None)
    assert resolve_policy(args, run) == ("demo", tmp_path / "policy")
