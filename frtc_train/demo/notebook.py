"""Small helpers the notebooks in ``notebooks/`` share (where the demo is, raw streams, gates).

The notebooks read a finished demo folder: ``$FRTC_DEMO_DIR``, else ``outputs/demo`` of the
source checkout they sit in (what ``make demo`` writes) when it holds what the notebook reads,
else ``outputs/demo-quick`` (``make demo-quick``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from frtc_data.errors import FrtcUserError

ENV_VAR = "FRTC_DEMO_DIR"
DEFAULT_DEMOS = (Path("outputs") / "demo", Path("outputs") / "demo-quick")  # in this order


def demo_dir(*needs: str, start: Path | None = None) -> Path:
    """The demo folder; ``needs`` are sub-paths that must exist in it (e.g. ``"dataset"``)."""
    env = os.environ.get(ENV_VAR)
    if env:
        root = Path(env).expanduser()
        missing = [root / need for need in needs if not (root / need).exists()]
        if missing:
            raise FrtcUserError(
                f"{missing[0]} does not exist: {ENV_VAR}={env} is not a finished demo folder "
                "(run `make demo` or `make demo-quick`, or point it at another folder)"
            )
        return root
    here = (start or Path.cwd()).resolve()
    base = next((p for p in (here, *here.parents) if (p / "pyproject.toml").is_file()), here)
    for candidate in DEFAULT_DEMOS:
        if (base / candidate).is_dir() and all((base / candidate / n).exists() for n in needs):
            return base / candidate
    tried = " or ".join(str(base / candidate) for candidate in DEFAULT_DEMOS)
    raise FrtcUserError(
        f"no finished demo in {tried} holds {', '.join(needs)}: run `make demo` (or "
        f"`make demo-quick`, a few minutes) first, or set {ENV_VAR} to a finished demo folder"
    )


def joint_stream(recording: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Capture stamps ``[M]`` (int ns) and positions ``[M, J]`` of a JointState topic."""
    from frtc_data.readers.base import capture_stamp_ns
    from frtc_data.readers.open import open_recording

    stamps, positions = [], []
    with open_recording(recording) as rec:
        for message in rec.messages([topic]):
            payload = message.decode()
            stamps.append(capture_stamp_ns(payload) or message.log_time_ns)
            positions.append(np.asarray(payload.position, dtype=np.float64))
    if not stamps:
        raise FrtcUserError(f"{recording} has no messages on {topic}")
    order = np.argsort(np.asarray(stamps), kind="stable")
    return np.asarray(stamps, dtype=np.int64)[order], np.stack(positions)[order]


def latest_at_or_before(stamps: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Index ``[F]`` of the newest of the sorted ``stamps`` at or before each tick (-1: none)."""
    return np.searchsorted(stamps, ticks, side="right") - 1


def upsample_gate(
    gate: torch.Tensor | np.ndarray, grid: tuple[int, int], size: tuple[int, int]
) -> np.ndarray:
    """A gate over ``T = gh·gw`` tokens (row-major) -> ``[H, W]`` image, nearest neighbour."""
    values = np.asarray(gate, dtype=np.float32).reshape(grid)
    rows = (np.arange(size[0]) * grid[0]) // size[0]
    cols = (np.arange(size[1]) * grid[1]) // size[1]
    return values[rows][:, cols]
