"""Test-wide setup: never touch the network or the user's caches."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

_HF_HOME = tempfile.mkdtemp(prefix="frtc-test-hf-")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_HOME"] = _HF_HOME
os.environ["HF_DATASETS_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")

CONFORMANCE = Path(
    os.environ.get("FRTC_CONFORMANCE")
    or Path(__file__).resolve().parents[1].parent / "shared" / "conformance"
)
"""The shared real recordings: ``../shared/conformance`` from the project root, or
``$FRTC_CONFORMANCE`` (a git worktree elsewhere)."""


@pytest.fixture(scope="session")
def conformance_dir() -> Path:
    """The shared real recordings (read in place, never copied)."""
    if not CONFORMANCE.is_dir():
        pytest.skip(f"conformance recordings not found at {CONFORMANCE}")
    return CONFORMANCE


@pytest.fixture(autouse=True, scope="session")
def _single_torch_thread() -> None:
    """Tiny test models run far faster on one thread than contending for two shared cores."""
    import torch

    torch.set_num_threads(1)
