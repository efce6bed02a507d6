"""``key=value`` command-line overrides: dotted keys, YAML-typed values."""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from typing import Any

import yaml

from frtc_data.errors import one_line
from frtc_train.recipe.typed import RecipeError

MERGE_TAG = "tag:yaml.org,2002:merge"


class RecipeLoader(yaml.SafeLoader):
    """YAML 1.1 safe loader that also reads ``1e-4`` (no dot) as a float, as users write it,
    and refuses a key given twice in one mapping (plain YAML silently keeps the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        """The mapping of ``node``; a repeated key is a YAML error naming it and its line."""
        seen: list[Any] = []  # a list: YAML keys may be unhashable (a list as a key)
        for key_node, _ in node.value:
            if key_node.tag == MERGE_TAG:
                continue
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key '{key}' is given twice in one mapping", key_node.start_mark
                )
            seen.append(key)
        return super().construct_mapping(node, deep)


RecipeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str) -> object:
    """Parse recipe YAML text with :class:`RecipeLoader`."""
    return yaml.load(text, Loader=RecipeLoader)


def yaml_problem(err: yaml.YAMLError) -> str:
    """One line saying what is wrong with some YAML and where (``... (line 3, column 5)``)."""
    if isinstance(err, yaml.MarkedYAMLError) and err.problem:
        mark = err.problem_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        return f"{err.problem}{where}"
    return one_line(err)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"optim.lr=1e-4"`` -> ``(["optim", "lr"], 0.0001)`` (the value is parsed as YAML)."""
    key, sep, raw = text.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise RecipeError(
            f"override '{text}' is not key=value (e.g. optim.lr=1e-4 or data.cache=/path)"
        )
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError as err:
        raise RecipeError(
            f"override '{text}': the value is not valid YAML ({yaml_problem(err)}); quote it "
            "for the shell, e.g. 'data.cameras=[front, wrist]'"
        ) from err
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of the recipe mapping ``data`` with every ``key=value`` applied in order."""
    out = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        node = out
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                prefix = ".".join(parts[: depth + 1])
                raise RecipeError(
                    f"override '{text}': '{prefix}' is a value ({child!r}), not a section"
                )
            node = child
        node[parts[-1]] = value
    return out
