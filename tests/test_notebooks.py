"""The notebooks: committed without outputs (fast), executed headless on the quick demo (slow)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

from tests.fixtures.demo_factory import quick_demo  # noqa: F401  (session fixture)

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ["01_dataset", "02_latent_cache", "03_adapter_gates", "04_async_kinematics"]
CHECK_MODE_COLOURS = """
drawn = [line for line in fig.axes[0].lines if line.get_label() in modes]
assert len(drawn) == len(modes), (len(drawn), modes)
assert len({line.get_color() for line in drawn}) == len(modes), "two modes share a colour"
"""


def _read(name: str) -> nbformat.NotebookNode:
    return nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_committed_without_outputs(name: str) -> None:
    book = _read(name)
    nbformat.validate(book)
    code = [c for c in book.cells if c.cell_type == "code"]
    assert code, "a notebook without code"
    assert all(c.outputs == [] and c.execution_count is None for c in code)
    assert book.metadata["kernelspec"]["name"] == "python3"
    assert "demo_dir(" in code[0].source  # reads the demo folder, not a hard-coded path


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_headless_on_the_quick_demo(
    name: str,
    quick_demo,  # noqa: F811
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from nbclient import NotebookClient

    root, _ = quick_demo
    monkeypatch.setenv("FRTC_DEMO_DIR", str(root))  # the kernel inherits the environment
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    book = _read(name)
    if name == "04_async_kinematics":  # every mode of the kinematics figure has its own colour
        book.cells.append(nbformat.v4.new_code_cell(CHECK_MODE_COLOURS))
    client = NotebookClient(
        book, kernel_name="python3", timeout=300, resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()  # raises CellExecutionError, with the cell and traceback, on any error
    outputs = [o for c in book.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    figures = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(figures) >= 3, f"{name} drew {len(figures)} figures"
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert str(root) in printed or name != "01_dataset"
    warned = [o.text for o in outputs if o.get("name") == "stderr" and "UserWarning" in o.text]
    assert not warned, f"{name} warned: {warned[0][:300]}"
    if name == "04_async_kinematics":  # the table's columns line up whatever the mode names
        table = [line for line in printed.splitlines() if "%" in line]
        assert len(table) > 1 and len({line.index("%") for line in table}) == 1, table
