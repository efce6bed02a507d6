"""frtc_data.schema: the one schema engine, and both its users failing alike on bad files."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from frtc_data.convert.mapping import load_mapping
from frtc_data.errors import FrtcUserError, MappingError
from frtc_data.schema import Schema, choice_error, join, read_yaml_text, unknown_key_hint
from frtc_train.cli.main import main as frtc_train
from frtc_train.recipe import RecipeError, load_recipe


class DocError(FrtcUserError):
    """The error class a test schema raises."""


@dataclass
class Inner:
    lr: float = 1e-3
    mode: Literal["a", "b"] = "a"


@dataclass
class Checked:
    steps: int = 1

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise DocError(f"checked.steps must be >= 1, got {self.steps}")
        if self.steps > 9:
            raise DocError(f"at most 9 steps, got {self.steps}")


@dataclass
class Doc:
    name: str
    inner: Inner = field(default_factory=Inner)
    checked: Checked = field(default_factory=Checked)
    sizes: int | list[int] = 1
    extra: dict[str, int] = field(default_factory=dict)


SCHEMA = Schema(DocError, "the doc")


def failure(data: object) -> str:
    with pytest.raises(DocError) as info:
        SCHEMA.build(Doc, data)
    return str(info.value)


def test_a_valid_document_builds_typed_values():
    doc = SCHEMA.build(Doc, {"name": "x", "inner": {"lr": 1}, "sizes": [2, 3], "extra": {"k": 4}})
    assert doc == Doc("x", Inner(lr=1.0), Checked(), [2, 3], {"k": 4})
    assert isinstance(doc.inner.lr, float)


def test_errors_name_the_dotted_path_and_the_nearest_key():
    assert failure({"name": "x", "inner": {"lrr": 1}}).startswith(
        "unknown key 'inner.lrr' (did you mean 'inner.lr'"
    )
    assert failure({"name": "x", "zzz": 1}).endswith(
        "(valid keys: name, inner, checked, sizes, extra)"
    )
    assert failure({"inner": {}}) == "missing required key 'name'"
    assert "'inner.mode' must be one of a, b, got 'c'" in failure(
        {"name": "x", "inner": {"mode": "c"}}
    )
    assert failure({"name": "x", "sizes": [1, "2"]}).startswith("'sizes' must be int or list[int]")
    assert failure({"name": "x", "extra": {"k": True}}) == "'extra.k' must be int, got True (bool)"
    assert failure([1]) == "'the doc' must be a mapping of keys, got list"


def test_a_sections_own_check_is_located_once():
    # the section's message already names its key: no second "'checked': " in front of it
    assert failure({"name": "x", "checked": {"steps": 0}}) == "checked.steps must be >= 1, got 0"
    assert failure({"name": "x", "checked": {"steps": 10}}) == "'checked': at most 9 steps, got 10"


def test_path_and_hint_helpers():
    assert join("", "a") == "a" and join("a", "b") == "a.b" and join("a", "[0]") == "a[0]"
    assert unknown_key_hint("feild", ["field", "topic"]) == " (did you mean 'field'?)"
    assert choice_error("headers", ["header", "log"]) == (
        "'headers' is not one of header, log (did you mean 'header'?)"
    )


BAD_FILES = [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "is a binary file, not YAML text"),
    ("fps: 30\ntask: 'caf\u00e9'\n".encode("latin-1"), "is not UTF-8 text (byte 0xe9 on line 2)"),
    ("fps: 30\n".encode("utf-16"), "is UTF-16 text: save it as UTF-8"),
]


@pytest.mark.parametrize(("raw", "message"), BAD_FILES)
def test_a_file_that_is_not_utf8_text_is_one_line_for_mappings_and_recipes(
    tmp_path: Path, raw: bytes, message: str
):
    path = tmp_path / "bad.yaml"
    path.write_bytes(raw)
    for what, error, read in (
        ("doc", DocError, lambda: read_yaml_text(path, "doc", DocError)),
        ("mapping file", MappingError, lambda: load_mapping(path)),
        ("recipe", RecipeError, lambda: load_recipe(path)),
    ):
        with pytest.raises(error) as info:
            read()
        assert str(info.value).startswith(f"{what} {path} {message}")
        assert "\n" not in str(info.value)


def test_the_recipe_cli_refuses_a_latin1_recipe_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("kind: adapter\noutput_dir: 'r\u00e9sultats'\n".encode("latin-1"))
    assert frtc_train([str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is not UTF-8 text (byte 0xe9 on line 2)" in err
    assert "iconv" in err and "Traceback" not in err


def test_a_utf8_file_with_a_byte_order_mark_reads(tmp_path: Path):
    path = tmp_path / "bom.yaml"
    path.write_bytes("\ufeffname: caf\u00e9\n".encode())
    assert read_yaml_text(path, "doc", DocError) == "name: caf\u00e9\n"


def test_a_whole_number_written_as_a_float_is_an_int() -> None:
    """``train.steps=1e3`` (or ``2.0e5`` in YAML) is a whole number; ``2.5`` stays refused."""
    assert SCHEMA.build(Doc, {"name": "x", "sizes": 1e3}).sizes == 1000
    assert isinstance(SCHEMA.build(Doc, {"name": "x", "sizes": 4.0}).sizes, int)
    assert failure({"name": "x", "sizes": 2.5}).startswith("'sizes' must be int or list[int]")
