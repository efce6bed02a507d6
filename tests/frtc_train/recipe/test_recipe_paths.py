"""Relative input paths in a recipe are relative to the current directory (docs/training.md,
"Paths"): one written relative to the recipe's folder is named with both readings, and a
latent cache that does not exist is said not to exist (not "not a latent cache")."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError
from frtc_train.recipe import RecipeError, load_recipe
from tests.fixtures.debug_runs import DEBUG, debug_cache


def project(tmp_path: Path) -> Path:
    """``tmp/proj/recipes/rel.yaml`` with ``data.cache: ../cache`` next to a real cache."""
    debug_cache(tmp_path / "proj" / "cache", [6, 6])
    (tmp_path / "proj" / "recipes").mkdir()
    recipe = tmp_path / "proj" / "recipes" / "rel.yaml"
    text = DEBUG.read_text().replace("cache: outputs/debug_cache", "cache: ../cache")
    recipe.write_text(text)
    return recipe


def test_a_path_relative_to_the_recipe_folder_names_both_readings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """It used to fail as ``../cache is not a latent cache (no manifest.json)``, although the
    folder was a cache, relative to the recipe."""
    recipe = project(tmp_path)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    with pytest.raises(RecipeError) as err:
        load_recipe(recipe)
    assert str(err.value) == (
        f"recipe {recipe}: data.cache '../cache' does not exist here (relative paths are "
        f"relative to the current directory {tmp_path / 'elsewhere'}, not to the recipe's "
        f"folder); run from {recipe.parent} or give data.cache={tmp_path / 'proj' / 'cache'}"
    )
    monkeypatch.chdir(recipe.parent)  # from the recipe's folder it is the cache
    assert load_recipe(recipe).task.data.cache == "../cache"
    monkeypatch.chdir(tmp_path / "elsewhere")  # an override is the user's own, cwd-relative
    assert load_recipe(recipe, ["data.cache=../proj/cache"]).task.data.cache == "../proj/cache"


def test_a_latent_cache_that_does_not_exist_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FrtcUserError) as err:
        LatentCache("nope")
    assert str(err.value) == (
        f"nope is not a latent cache: it does not exist (relative to {tmp_path}); build it "
        "with 'frtc-data cache-latents DATASET --encoder NAME --output nope' or fix the path"
    )
