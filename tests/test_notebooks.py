"""The notebooks: committed without outputs (fast), executed headless on the quick demo (slow)."""

from __future__ import annotations

import json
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


def _execute(
    book: nbformat.NotebookNode, root: Path, monkeypatch: pytest.MonkeyPatch
) -> tuple[list, str, list]:
    """Run ``book`` headless on the folder ``root``: its figures, printed text and outputs."""
    from nbclient import NotebookClient

    monkeypatch.setenv("FRTC_DEMO_DIR", str(root))  # the kernel inherits the environment
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    client = NotebookClient(
        book, kernel_name="python3", timeout=300, resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()  # raises CellExecutionError, with the cell and traceback, on any error
    outputs = [o for c in book.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    figures = [o for o in outputs if "image/png" in o.get("data", {})]
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    return figures, printed, outputs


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
    root, _ = quick_demo
    book = _read(name)
    if name == "04_async_kinematics":  # every mode of the kinematics figure has its own colour
        book.cells.append(nbformat.v4.new_code_cell(CHECK_MODE_COLOURS))
    figures, printed, outputs = _execute(book, root, monkeypatch)
    assert len(figures) >= 3, f"{name} drew {len(figures)} figures"
    assert str(root) in printed or name != "01_dataset"
    warned = [o.text for o in outputs if o.get("name") == "stderr" and "UserWarning" in o.text]
    assert not warned, f"{name} warned: {warned[0][:300]}"
    if name == "04_async_kinematics":  # the table's columns line up whatever the mode names
        table = [line for line in printed.splitlines() if "%" in line]
        assert len(table) > 1 and len({line.index("%") for line in table}) == 1, table


@pytest.mark.slow
def test_dataset_notebook_runs_on_a_dataset_without_recordings(
    quick_demo,  # noqa: F811
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    # the MetaWorld demo's folder: a dataset recorded by record-env, no recordings/ nor report
    root, _ = quick_demo
    (tmp_path / "dataset").symlink_to(root / "dataset")
    figures, printed, _ = _execute(_read("01_dataset"), tmp_path, monkeypatch)
    assert f"{tmp_path} has no convert_report.json" in printed
    assert len(figures) == 1  # the camera frames; the raw-stream plots need the recordings


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["validate_output", "demo_folder"])
def test_kinematics_notebook_reads_a_validate_folder_and_each_delays_episodes(
    layout: str,
    quick_demo,  # noqa: F811
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    # a run with its own episode count per delay (`--episodes 2 3`, as the demo's 50 50 100),
    # read from a `frtc-train validate --output DIR` folder or from a demo folder's validation/
    root, _ = quick_demo
    results = json.loads((root / "validation" / "results.json").read_text())
    largest = max(int(r["delay"]) for r in results["rows"])
    for row in results["rows"]:
        row["episodes"] = 3 if int(row["delay"]) == largest else 2
    report = tmp_path / ("validation" if layout == "demo_folder" else "report")
    report.mkdir()
    (report / "results.json").write_text(json.dumps(results))
    given = tmp_path if layout == "demo_folder" else report
    figures, printed, _ = _execute(_read("04_async_kinematics"), given, monkeypatch)
    assert f"d={largest}: 3)" in printed, printed[:500]
    assert "d=2: 2," in printed and str(report) in printed
    assert len(figures) == 1  # the profiles (the validation's own PNGs are not in the copy)
