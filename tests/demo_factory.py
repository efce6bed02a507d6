"""The quick demo, run once per test session and shared by the demo and notebook tests.

The demo folder lives in the session's base temp directory, so whichever test asks first runs
the demo and the others find every stage finished (the demo's own stage reuse).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from frtc_train.demo.cli import main as demo_main


def run_quick_demo(root: Path) -> dict[str, Any]:
    """Run ``python -m frtc_train.demo --quick`` into ``root``; its ``demo.json``."""
    status = demo_main(["--quick", "--output", str(root), "--quiet", "--device", "cpu"])
    assert status == 0, "the quick demo failed (run it by hand to see why)"
    return json.loads((root / "demo.json").read_text())


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """``(demo folder, demo.json of its first run in this session)``."""
    root = tmp_path_factory.getbasetemp() / "demo-quick"
    return root, run_quick_demo(root)
