"""Load a recipe YAML (+ ``key=value`` overrides) into a typed :class:`Recipe`; save it back."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from frtc_data.errors import FrtcUserError
from frtc_data.schema import read_yaml_text
from frtc_train.recipe.kinds import get_task_kind
from frtc_train.recipe.overrides import apply_overrides, load_yaml, yaml_problem
from frtc_train.recipe.schema import COMMON_KEYS, Recipe
from frtc_train.recipe.typed import RecipeError, build, field_names, to_data, unknown_key_error

RESOLVED_FILE = "recipe.yaml"
RECIPE_HEADER = "# Resolved recipe of this run (defaults and overrides applied); re-run with it.\n"


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping stored in a recipe file."""
    file = Path(path)
    if file.is_dir():
        resolved = file / RESOLVED_FILE
        hint = (
            f" (a frtc-train run folder; its resolved recipe is {resolved})"
            if resolved.is_file() and resolved.read_text(errors="replace").startswith(RECIPE_HEADER)
            else ""
        )
        raise RecipeError(
            f"recipe {file} is a folder{hint}; pass a recipe YAML file (see recipes/)"
        )
    if not file.is_file():
        raise RecipeError(f"recipe {file} does not exist; pass a recipe YAML (see recipes/)")
    text = read_yaml_text(file, "recipe", RecipeError)  # UTF-8 or a one-line error
    try:
        data = load_yaml(text)
    except yaml.YAMLError as err:
        raise RecipeError(f"recipe {file} is not valid YAML: {yaml_problem(err)}") from err
    if not isinstance(data, dict):
        raise RecipeError(f"recipe {file} {_not_a_mapping(data)}")
    return data


def _not_a_mapping(data: object) -> str:
    """Why a parsed recipe document that is not a mapping cannot be a recipe."""
    shape = "is empty" if data is None else f"holds a {type(data).__name__}, not a mapping"
    return f"{shape}: a recipe is a mapping of sections (kind, output_dir, ...); see recipes/"


def _non_finite(data: Any, path: str = "") -> tuple[str, float] | None:
    """The dotted key and value of the first NaN or infinite number in a recipe mapping (lists
    included), or None."""
    if isinstance(data, float) and not math.isfinite(data):
        return path, data
    if isinstance(data, dict):
        items: list[tuple[str, Any]] = [
            (f"{path}.{k}" if path else str(k), v) for k, v in data.items()
        ]
    elif isinstance(data, list):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(data)]
    else:
        return None
    for key, value in items:
        found = _non_finite(value, key)
        if found is not None:
            return found
    return None


def recipe_from_data(data: dict[str, Any]) -> Recipe:
    """Validate a recipe mapping: shared sections plus the sections of its ``kind``."""
    if "kind" not in data:
        raise RecipeError("missing required key 'kind' (adapter or policy)")
    if not isinstance(data["kind"], str):
        raise RecipeError(f"'kind' must be a string, got {data['kind']!r}")
    try:
        kind = get_task_kind(data["kind"])
    except FrtcUserError as err:  # an unknown kind: the recipe error names the file and key
        raise RecipeError(f"'kind': {err}") from err
    own = field_names(kind.options)
    clash = sorted(set(own) & set(COMMON_KEYS))
    if clash:
        raise RecipeError(f"recipe kind '{kind.name}' redefines the shared section(s) {clash}")
    valid = [*COMMON_KEYS, *own]
    for key in data:
        if key not in valid:
            raise unknown_key_error(str(key), "", valid)
    recipe = build(Recipe, {k: v for k, v in data.items() if k in COMMON_KEYS})
    recipe.task = build(kind.options, {k: v for k, v in data.items() if k in own})
    bad = _non_finite(data)  # after the key checks: a mistyped key is named as unknown first
    if bad is not None:  # NaN passes every range check (nan < 0 is False), inf every ">= 0"
        key, value = bad  # one, and either breaks training (or never ends a validation episode)
        shown = "NaN" if math.isnan(value) else f"{value}"
        raise RecipeError(f"'{key}' is {shown}; give a finite number")
    return recipe


INPUT_PATHS = ("data.cache", "data.dataset", "policy.checkpoint")  # read, never written


def _value(data: dict[str, Any], key: str) -> Any:
    """The value at dotted ``key`` of a recipe mapping (None where absent)."""
    node: Any = data
    for part in key.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


def check_input_paths(path: str | Path, written: dict[str, Any], data: dict[str, Any]) -> None:
    """Refuse a relative input path written in the recipe file that is missing here but exists
    next to the recipe: relative paths are relative to the current directory (docs/training.md,
    "Paths"), and the user meant the recipe's folder."""
    folder = Path(path).resolve().parent
    for key in INPUT_PATHS:
        value = _value(data, key)
        if not isinstance(value, str) or value != _value(written, key) or value.startswith("~"):
            continue  # a command-line override is relative to the current directory
        if Path(value).is_absolute() or Path(value).exists() or not (folder / value).exists():
            continue
        raise RecipeError(
            f"recipe {path}: {key} {value!r} does not exist here (relative paths are relative "
            f"to the current directory {Path.cwd()}, not to the recipe's folder); run from "
            f"{folder} or give {key}={os.path.normpath(folder / value)}"
        )


def load_recipe(path: str | Path, overrides: Sequence[str] = ()) -> Recipe:
    """Read, override and validate a recipe; errors name the file and the dotted key."""
    written = read_yaml(path)
    data = apply_overrides(written, overrides)
    try:
        recipe = recipe_from_data(data)
    except RecipeError as err:
        raise RecipeError(f"recipe {path}: {err}") from err
    check_input_paths(path, written, data)
    return recipe


def recipe_to_data(recipe: Recipe) -> dict[str, Any]:
    """The resolved recipe as one flat mapping (what ``recipe.yaml`` in a run folder holds)."""
    common = {k: to_data(getattr(recipe, k)) for k in COMMON_KEYS}
    return {**common, **to_data(recipe.task)}


def save_recipe(recipe: Recipe, folder: str | Path) -> Path:
    """Write the resolved recipe to ``folder/recipe.yaml`` atomically; return the path."""
    path = Path(folder) / RESOLVED_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(RECIPE_HEADER + yaml.safe_dump(recipe_to_data(recipe), sort_keys=False))
    tmp.replace(path)
    return path
