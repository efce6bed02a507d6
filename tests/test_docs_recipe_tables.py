"""The recipe key tables of the user docs, checked against the schema they describe.

docs/training.md, "Schema": the default of every key a user leaves out (what ``frtc-train``
fills in); docs/demo_policy.md: the values of ``recipes/demo_policy.yaml`` (and, where given,
what a recipe without the key gets).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from frtc_train.recipe.loader import load_recipe, recipe_from_data, recipe_to_data

ROOT = Path(__file__).resolve().parents[1]
TABLE_HEAD = "| key | {} | meaning |\n|---|---|---|\n| `{}`"
REQUIRED = "—"  # training.md's default cell of a key without a default


def _split(text: str) -> list[str]:
    """``a, [b, c] / d`` -> ``["a", "[b, c]", "d"]``: split at ", " and " / " outside brackets."""
    parts, depth, current, i = [], 0, "", 0
    while i < len(text):
        depth += text[i] in "[{"
        depth -= text[i] in "]}"
        sep = next((s for s in (", ", " / ") if depth == 0 and text.startswith(s, i)), None)
        if sep:
            parts.append(current)
            current, i = "", i + len(sep)
            continue
        current, i = current + text[i], i + 1
    return [*parts, current]


def _rows(doc: str, value_column: str, first_key: str) -> Iterator[tuple[list[str], str]]:
    """``(dotted keys, value cell)`` of each row of the table that starts with ``first_key``.

    A row naming several keys gives the later ones either in full or as the first one's last
    part (``adapter.hidden``, ``motion_dim`` -> ``adapter.motion_dim``)."""
    text = (ROOT / doc).read_text()
    start = text.index(TABLE_HEAD.format(value_column, first_key))
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("|"):
            return
        keys_cell, value_cell = (c.strip() for c in line.strip("|").split("|")[:2])
        keys = re.findall(r"`([^`]+)`", keys_cell)
        prefix = keys[0].rsplit(".", 1)[0] + "." if "." in keys[0] else ""
        yield [k if "." in k else prefix + k for k in keys], value_cell


def _value(cell: str) -> Any:
    """A table cell as YAML: ``1e-6`` is a number, as the recipe loader reads it."""
    text = cell.strip().strip("`")
    return yaml.safe_load(re.sub(r"^(\d+)e-", r"\1.0e-", text))


def _get(data: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        data = data[part]
    return data


def _same(doc: Any, code: Any) -> bool:
    if isinstance(code, float) and isinstance(doc, int | float) and not isinstance(doc, bool):
        return float(doc) == code
    return bool(doc == code)


def _mismatches(rows: Iterator[tuple[list[str], str]], values: dict[str, Any]) -> list[str]:
    wrong, checked = [], 0
    for keys, cell in rows:
        if cell == REQUIRED:
            continue
        cells = _split(re.sub(r"\s*\([^)]*\)", "", cell))  # "(required)", "(a recipe ...)"
        assert len(cells) == len(keys), (keys, cell)
        for key, text in zip(keys, cells, strict=True):
            checked += 1
            if not _same(_value(text), _get(values, key)):
                wrong.append(f"{key}: the doc says {text}, the code gives {_get(values, key)!r}")
    assert checked >= 10, "the table was not found or not read"
    return wrong


@pytest.mark.parametrize("first_key", ["kind", "data.cache"])
def test_training_schema_tables_give_the_code_defaults(first_key: str) -> None:
    defaults = recipe_to_data(
        recipe_from_data({"kind": "adapter", "output_dir": "run", "data": {"cache": "cache"}})
    )
    wrong = _mismatches(_rows("docs/training.md", "default", first_key), defaults)
    assert not wrong, "\n".join(wrong)


def test_demo_policy_table_gives_the_shipped_recipe() -> None:
    shipped = recipe_to_data(load_recipe(ROOT / "recipes" / "demo_policy.yaml"))
    wrong = _mismatches(_rows("docs/demo_policy.md", "in the recipe", "data.dataset"), shipped)
    assert not wrong, "\n".join(wrong)


def test_demo_policy_table_gives_the_defaults_a_recipe_without_the_key_gets() -> None:
    """The ``(without the key: X)`` notes are the code's defaults."""
    defaults = recipe_to_data(
        recipe_from_data({"kind": "policy", "output_dir": "run", "data": {"dataset": "data"}})
    )
    notes = 0
    for keys, cell in _rows("docs/demo_policy.md", "in the recipe", "data.dataset"):
        note = re.search(r"\((?:a recipe )?without the key: (.+?)\)", cell)
        if note:
            notes += 1
            assert _same(_value(note.group(1)), _get(defaults, keys[-1])), (keys[-1], cell)
    assert notes >= 2
