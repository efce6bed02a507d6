"""Build typed dataclasses from YAML data, naming every wrong key by its full dotted path.

Supported field types: nested dataclasses, ``int``, ``float`` (an int is accepted), ``str``,
``bool``, ``Any``, ``Literal[...]``, ``list[X]``, ``dict[str, X]`` and unions such as
``int | list[int]`` or ``X | None``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, Union

from frtc_data.errors import FrtcUserError, did_you_mean


class RecipeError(FrtcUserError):
    """A recipe is wrong: an unknown key, a value of the wrong type, a failed check.

    (Mapping files have their own :class:`frtc_data.errors.MappingError`.)
    """


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def field_names(cls: type) -> list[str]:
    """The field names of dataclass ``cls`` in declaration order."""
    return [f.name for f in dataclasses.fields(cls)]


def unknown_key_error(key: str, path: str, valid: list[str]) -> RecipeError:
    """``unknown key 'optim.lrr' (did you mean 'optim.lr'?)`` with full dotted paths."""
    full = [_join(path, v) for v in valid]
    hint = did_you_mean(_join(path, key), full) or f" (valid keys: {', '.join(full)})"
    return RecipeError(f"unknown key '{_join(path, key)}'{hint}")


def build[T](cls: type[T], data: Any, path: str = "") -> T:
    """Instantiate dataclass ``cls`` from a mapping; errors name the dotted ``path``."""
    where = path or "the recipe"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise RecipeError(f"'{where}' must be a mapping of keys, got {_type_name(type(data))}")
    hints = typing.get_type_hints(cls)
    names = field_names(cls)
    for key in data:
        if key not in names:
            raise unknown_key_error(str(key), path, names)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        key_path = _join(path, field.name)
        if field.name in data:
            values[field.name] = convert(hints[field.name], data[field.name], key_path)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise RecipeError(f"missing required key '{key_path}'")
    try:
        return cls(**values)
    except (FrtcUserError, ValueError) as err:
        raise RecipeError(f"'{where}': {err}") from err


def convert(tp: Any, value: Any, path: str) -> Any:
    """Check/convert one YAML value against the annotation ``tp``."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return build(tp, value, path)
    if origin in (Union, types.UnionType):
        return _convert_union(typing.get_args(tp), value, path)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            names = [str(c) for c in choices]
            raise RecipeError(
                f"'{path}' must be one of {', '.join(names)}, got {value!r}"
                f"{did_you_mean(str(value), names)}"
            )
        return value
    if origin is list:
        if not isinstance(value, list):
            raise _wrong_type(path, tp, value)
        (item,) = typing.get_args(tp) or (Any,)
        return [convert(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise _wrong_type(path, tp, value)
        _, item = typing.get_args(tp) or (str, Any)
        return {str(k): convert(item, v, _join(path, str(k))) for k, v in value.items()}
    return _convert_scalar(tp, value, path)


def _convert_union(options: tuple[Any, ...], value: Any, path: str) -> Any:
    if value is None:
        if type(None) in options:
            return None
        raise _wrong_type(path, options, value)
    errors = []
    for option in options:
        if option is type(None):
            continue
        try:
            return convert(option, value, path)
        except RecipeError as err:
            errors.append(err)
    sections = [o for o in options if dataclasses.is_dataclass(o) and isinstance(value, dict)]
    if sections and len(errors) == 1:  # a mapping for the one section type: its own error
        raise errors[0]
    structured = [e for e in errors if "unknown key" in str(e) or "missing required" in str(e)]
    if structured:
        raise structured[0]
    raise _wrong_type(path, options, value)


def _convert_scalar(tp: Any, value: Any, path: str) -> Any:
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif isinstance(tp, type) and isinstance(value, tp):
        return value
    raise _wrong_type(path, tp, value)


def _wrong_type(path: str, tp: Any, value: Any) -> RecipeError:
    want = " or ".join(_type_name(t) for t in tp) if isinstance(tp, tuple) else _type_name(tp)
    return RecipeError(f"'{path}' must be {want}, got {value!r} ({_type_name(type(value))})")


def to_data(obj: Any) -> Any:
    """A dataclass tree -> plain dicts/lists (what YAML stores)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_data(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, list | tuple):
        return [to_data(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_data(v) for k, v in obj.items()}
    return obj
