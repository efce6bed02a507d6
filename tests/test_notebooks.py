"""The notebooks: committed without outputs (fast), executed headless on the quick demo (slow)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

from tests.fixtures.demo_factory import quick_demo  # noqa: F401  (session fixture)

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ["01_dataset", "02_latent_cache", "03_adapter_gates", "04_async_kinematics"]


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
