"""Build typed recipe dataclasses from YAML data, naming every wrong key by its full dotted path.

The engine is frtc's one schema engine, :class:`frtc_data.schema.Schema` (shared with the
mapping parser); here it raises :class:`RecipeError`. Supported field types: nested
dataclasses, ``int``, ``float`` (an int is accepted), ``str``, ``bool``, ``Any``,
``Literal[...]``, ``list[X]``, ``dict[str, X]`` and unions such as ``int | list[int]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_data.schema import Schema, field_names, to_data

__all__ = [
    "RecipeError", "build", "convert", "expand_home", "field_names", "to_data", "unknown_key_error",
]  # fmt: skip


class RecipeError(FrtcUserError):
    """A recipe is wrong: an unknown key, a value of the wrong type, a failed check.

    (Mapping files have their own :class:`frtc_data.errors.MappingError`.)
    """


_SCHEMA = Schema(RecipeError, "the recipe")


def build[T](cls: type[T], data: Any, path: str = "") -> T:
    """Instantiate dataclass ``cls`` from a mapping; errors name the dotted ``path``."""
    return _SCHEMA.build(cls, data, path)


def convert(tp: Any, value: Any, path: str) -> Any:
    """Check/convert one YAML value against the annotation ``tp``."""
    return _SCHEMA.convert(tp, value, path)


def unknown_key_error(key: str, path: str, valid: list[str]) -> RecipeError:
    """``unknown key 'optim.lrr' (did you mean 'optim.lr'?)`` with full dotted paths."""
    error = _SCHEMA.unknown_key_error(key, path, valid)
    assert isinstance(error, RecipeError)
    return error


def expand_home(path: str) -> str:
    """A recipe path with a leading ``~`` expanded (the shell does not expand it in YAML or in
    ``key=~/x``); other paths are kept as written (relative ones: to the current directory)."""
    return str(Path(path).expanduser()) if path.startswith("~") else path
