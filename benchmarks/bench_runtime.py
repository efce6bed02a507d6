"""Benchmark what one chunk costs per runtime mode: does RTC's guidance pay for its smoothness?

One ``FutureRTCRuntime.next_chunk`` call (encode the stale frames, the adapter where the mode
runs it, the flow's Euler steps) on LeRobot SmolVLA through frtc's backend: the tiny test
checkpoint (``frtc_train.testing.tiny_vla``; chunk 16, K = 8, d = 8, two 64 x 64 cameras, 10
Euler steps) and a small adapter. Guided modes (``rtc``, ``futurertc_rtc``) differentiate every
Euler step's one-step estimate through the action expert, so they cost a backward pass per step.
Figures, all in this process (median of the timed calls):

- ``<mode>_ms``: milliseconds per chunk for ``stale``, ``futurertc``, ``rtc``, ``futurertc_rtc``;
- ``futurertc_rtc_over_futurertc``: the guided adapter mode's cost over the plain one;
- ``rtc_over_stale``: RTC's own overhead on the same policy (the baseline the paper names).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.run import is_quick
from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter
from frtc_train.policies.base import build_policy
from frtc_train.runtime.futurertc import FutureRTCRuntime
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla

MODES = ("stale", "futurertc", "rtc", "futurertc_rtc")
H, K, D, STATE, ACTION = 16, 8, 8, 6, 6


def _adapter() -> FutureRTCAdapter:
    layout = [CameraLayout(key=c, grid=[4, 4], dim=32) for c in DEFAULT_CAMERAS]
    config = AdapterConfig(
        cameras=layout, state_dim=STATE, action_dim=ACTION, d_max=D, hidden=32, motion_dim=32,
        motion_layers=1, motion_heads=2, synth_dim=16, fuse_blocks=1, scm_hidden=32,
        rollforward={"mode": "absolute", "state_dims": list(range(ACTION))},
    )  # fmt: skip
    return FutureRTCAdapter(config)


def _chunk_ms(runtime: FutureRTCRuntime, calls: int) -> float:
    """Median milliseconds of ``calls`` chunks from fixed inputs (after one warm-up call)."""
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for c in DEFAULT_CAMERAS}
    state = rng.normal(size=STATE)
    committed, pending = rng.normal(size=(D, ACTION)), rng.normal(size=(H - K, ACTION))
    runtime.reset(images, seed=0)
    runtime.next_chunk(images, state, committed, pending)
    times = []
    for _ in range(calls):
        started = time.perf_counter()
        runtime.next_chunk(images, state, committed, pending)
        times.append(time.perf_counter() - started)
    return 1000.0 * statistics.median(times)


def main() -> dict[str, Any]:
    """Run the benchmark, print a summary, return the figures."""
    torch.manual_seed(0)
    calls = 5 if is_quick() else 30
    with tempfile.TemporaryDirectory(prefix="frtc-bench-runtime-") as tmp:
        folder = build_tiny_smolvla(
            Path(tmp) / "smolvla", chunk_size=H, state_dim=STATE, action_dim=ACTION
        )
        policy = build_policy("smolvla", folder, device="cpu", task="push the puck")
        adapter = _adapter()
        figures: dict[str, Any] = {"calls": calls, "steps": 10}
        for mode in MODES:
            runtime = FutureRTCRuntime(
                policy, adapter, execute=K, delay=D, mode=mode, steps=10
            )  # fmt: skip
            figures[f"{mode}_ms"] = _chunk_ms(runtime, calls)
    figures["futurertc_rtc_over_futurertc"] = figures["futurertc_rtc_ms"] / figures["futurertc_ms"]
    figures["rtc_over_stale"] = figures["rtc_ms"] / figures["stale_ms"]
    print(
        "ms per chunk (tiny SmolVLA, 10 Euler steps): "
        + ", ".join(f"{m} {figures[f'{m}_ms']:.1f}" for m in MODES)
        + f"; futurertc_rtc / futurertc {figures['futurertc_rtc_over_futurertc']:.2f} x, "
        f"rtc / stale {figures['rtc_over_stale']:.2f} x"
    )
    return figures


if __name__ == "__main__":
    main()
