"""Typed recipes for ``frtc-train``: schema, YAML loading, ``key=value`` overrides."""

from frtc_train.recipe.loader import load_recipe, recipe_from_data, recipe_to_data, save_recipe
from frtc_train.recipe.schema import OptimConfig, Recipe, TrainConfig
from frtc_train.recipe.typed import RecipeError

__all__ = [
    "OptimConfig",
    "Recipe",
    "RecipeError",
    "TrainConfig",
    "load_recipe",
    "recipe_from_data",
    "recipe_to_data",
    "save_recipe",
]
