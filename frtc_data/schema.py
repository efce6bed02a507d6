"""frtc's one schema engine: YAML text and values -> typed dataclasses, errors by dotted path.

Used by the mapping parser (:mod:`frtc_data.convert.mapping`) and the recipe loader
(``frtc_train.recipe``). What it gives both:

- :func:`read_yaml_text`: a configuration file as UTF-8 text, or one line saying why it is not
  (missing, unreadable, binary, UTF-16, bytes that are not UTF-8 with the fix).
- :class:`Schema`: ``build(cls, data)`` instantiates a dataclass tree from plain YAML values,
  checking every key and type: nested dataclasses, ``int``, ``float`` (an int is accepted),
  ``str``, ``bool``, ``Any``, ``Literal[...]``, ``list[X]``, ``dict[str, X]`` and unions such
  as ``int | list[int]`` or ``X | None``. Unknown keys name their full dotted path and the
  nearest valid key (``unknown key 'optim.lrr' (did you mean 'optim.lr'?)``).
- :func:`join`, :func:`unknown_key_hint`, :func:`choice_error`: the same path and hint
  formatting for parsers whose YAML shape is not a dataclass shape.

Errors are the ``error`` class a :class:`Schema` is made with (a :class:`FrtcUserError`).
The engine is hand-written on purpose (docs/decisions.md: "One schema engine").
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal, Union

from frtc_data.errors import FrtcUserError, did_you_mean


def join(path: str, key: str) -> str:
    """``path.key`` (``key`` alone at the top; ``path[i]`` for an index ``"[i]"``)."""
    if not path:
        return key
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


def type_name(tp: Any) -> str:
    """How a type is written in error messages (``None`` is YAML's ``null``)."""
    if tp is type(None):
        return "null"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def unknown_key_hint(key: str, valid: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` or, when nothing is close, `` (valid keys: a, b)``."""
    valid = list(valid)
    return did_you_mean(key, valid) or f" (valid keys: {', '.join(valid)})"


def choice_error(text: str, options: Iterable[str]) -> str:
    """``'x' is not one of a, b (did you mean 'a'?)``."""
    options = [str(o) for o in options]
    return f"'{text}' is not one of {', '.join(options)}{did_you_mean(text, options)}"


def read_yaml_text(path: Path, what: str, error: type[FrtcUserError]) -> str:
    """The text of the configuration file ``path`` (``what``: e.g. "mapping file").

    UTF-8, a leading byte-order mark allowed; anything else raises ``error`` in one line
    naming the file and the fix.
    """
    if not path.is_file():
        raise error(f"{what} {path} not found: pass an existing YAML file")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise error(f"{what} {path} cannot be read ({err.strerror})") from err
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise error(
            f"{what} {path} is UTF-16 text: save it as UTF-8 (e.g. iconv -f utf-16 -t utf-8)"
        )
    if b"\x00" in raw[:8192]:
        raise error(f"{what} {path} is a binary file, not YAML text: pass the .yaml file")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise error(
            f"{what} {path} is not UTF-8 text (byte 0x{raw[err.start]:02x} on line "
            f"{line}): save it as UTF-8 (from Latin-1: iconv -f latin1 -t utf-8 OLD > NEW)"
        ) from err


def field_names(cls: type) -> list[str]:
    """The field names of dataclass ``cls`` in declaration order."""
    return [f.name for f in dataclasses.fields(cls)]


def to_data(obj: Any) -> Any:
    """A dataclass tree -> plain dicts/lists (what YAML stores)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_data(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, list | tuple):
        return [to_data(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_data(v) for k, v in obj.items()}
    return obj


class Schema:
    """Typed dataclasses from YAML values; every failure is ``error`` naming a dotted path.

    ``what``: how the whole document is called where there is no path ("the recipe").
    """

    def __init__(self, error: type[FrtcUserError], what: str = "the document") -> None:
        self.error, self.what = error, what

    def unknown_key_error(self, key: str, path: str, valid: list[str]) -> FrtcUserError:
        """``unknown key 'optim.lrr' (did you mean 'optim.lr'?)`` with full dotted paths."""
        full = [join(path, v) for v in valid]
        return self.error(
            f"unknown key '{join(path, key)}'{unknown_key_hint(join(path, key), full)}"
        )

    def build[T](self, cls: type[T], data: Any, path: str = "") -> T:
        """Instantiate dataclass ``cls`` from a mapping; errors name the dotted ``path``."""
        where = path or self.what
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise self.error(f"'{where}' must be a mapping of keys, got {type_name(type(data))}")
        hints = typing.get_type_hints(cls)
        names = field_names(cls)
        for key in data:
            if key not in names:
                raise self.unknown_key_error(str(key), path, names)
        values: dict[str, Any] = {}
        for field in dataclasses.fields(cls):  # type: ignore[arg-type]
            key_path = join(path, field.name)
            if field.name in data:
                values[field.name] = self.convert(hints[field.name], data[field.name], key_path)
            elif (
                field.default is dataclasses.MISSING
                and field.default_factory is dataclasses.MISSING
            ):
                raise self.error(f"missing required key '{key_path}'")
        try:
            return cls(**values)
        except (FrtcUserError, ValueError) as err:
            raise self.error(located(str(err), path)) from err

    def convert(self, tp: Any, value: Any, path: str) -> Any:
        """Check/convert one YAML value against the annotation ``tp``."""
        origin = typing.get_origin(tp)
        if tp is Any:
            return value
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            return self.build(tp, value, path)
        if origin in (Union, types.UnionType):
            return self._convert_union(typing.get_args(tp), value, path)
        if origin is Literal:
            choices = typing.get_args(tp)
            if value not in choices:
                names = [str(c) for c in choices]
                raise self.error(
                    f"'{path}' must be one of {', '.join(names)}, got {value!r}"
                    f"{did_you_mean(str(value), names)}"
                )
            return value
        if origin is list:
            if not isinstance(value, list):
                raise self._wrong_type(path, tp, value)
            (item,) = typing.get_args(tp) or (Any,)
            return [self.convert(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
        if origin is dict:
            if not isinstance(value, dict):
                raise self._wrong_type(path, tp, value)
            _, item = typing.get_args(tp) or (str, Any)
            return {str(k): self.convert(item, v, join(path, str(k))) for k, v in value.items()}
        return self._convert_scalar(tp, value, path)

    def _convert_union(self, options: tuple[Any, ...], value: Any, path: str) -> Any:
        if value is None:
            if type(None) in options:
                return None
            raise self._wrong_type(path, options, value)
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return self.convert(option, value, path)
            except self.error as err:
                errors.append(err)
        sections = [o for o in options if dataclasses.is_dataclass(o) and isinstance(value, dict)]
        if sections and len(errors) == 1:  # a mapping for the one section type: its own error
            raise errors[0]
        structured = [e for e in errors if "unknown key" in str(e) or "missing required" in str(e)]
        if structured:
            raise structured[0]
        raise self._wrong_type(path, options, value)

    def _convert_scalar(self, tp: Any, value: Any, path: str) -> Any:
        if tp is bool:
            if isinstance(value, bool):
                return value
        elif tp is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            if isinstance(value, float) and value.is_integer() and abs(value) <= 2**53:
                return int(value)  # 1e3 or 2.0e5 on a command line or in YAML: a whole number
        elif tp is float:
            if isinstance(value, int | float) and not isinstance(value, bool):
                return float(value)
        elif tp is str:
            if isinstance(value, str):
                return value
        elif isinstance(tp, type) and isinstance(value, tp):
            return value
        raise self._wrong_type(path, tp, value)

    def _wrong_type(self, path: str, tp: Any, value: Any) -> FrtcUserError:
        want = " or ".join(type_name(t) for t in tp) if isinstance(tp, tuple) else type_name(tp)
        return self.error(f"'{path}' must be {want}, got {value!r} ({type_name(type(value))})")


def located(message: str, path: str) -> str:
    """A section's own error, prefixed with its dotted ``path`` unless it already names a key
    there (``train.steps must be >= 1``) or the section is the top level."""
    named = message.split(" ", 1)[0].strip("'`(")
    if not path or named == path or named.startswith(f"{path}."):
        return message
    return f"'{path}': {message}"
