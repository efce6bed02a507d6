"""Benchmark the FutureRTC adapter at the paper's latent shapes (parameters and latency).

Shapes (the brief's "paper shapes"): 3 cameras x 64 tokens (8 x 8) x 960 (SmolVLA) and
3 cameras x 256 tokens (16 x 16) x 2048 (pi0.5); 14-D state and action; d_max 20; the
default widths of :class:`AdapterConfig`. For each: trainable parameters (against the
budgets 6 M / 7 M and the paper's +5.19 M / +6.45 M), forward latency at batch 1 and the
maximum delay (median of repeated passes; CPU here, the paper's 3.04 / 3.64 ms are on an
RTX 4090), and a training step (forward + backward, batch 8) in tuples/s.

The latency's same-process baseline is a *parameter-matched MLP over the same tokens*: every
camera token projected to the adapter's width and sent through plain linear layers until the
parameters match the adapter's. ``latency_over_matched_mlp`` near 1 means the adapter costs
what its parameters cost on its inputs; above 1 is the architecture's overhead (attention,
warping, small kernels), which a shared machine's speed cancels out of.
Run: ``python -m benchmarks.run adapter`` (``--quick``: fewer repeats).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import torch

from benchmarks.run import is_quick
from frtc_train.adapter import AdapterConfig, FutureRTCAdapter, count_parameters
from frtc_train.adapter.losses import LossWeights, adapter_loss
from frtc_train.adapter.summary import example_inputs, measure_latency_ms

SHAPES = {
    "smolvla": {
        "grid": [8, 8],
        "dim": 960,
        "budget": 6e6,
        "paper_params": 5.19e6,
        "paper_ms": 3.04,
    },
    "pi05": {
        "grid": [16, 16],
        "dim": 2048,
        "budget": 7e6,
        "paper_params": 6.45e6,
        "paper_ms": 3.64,
    },
}


def _config(grid: list[int], dim: int) -> AdapterConfig:
    cams = [{"key": f"camera{i}", "grid": grid, "dim": dim} for i in range(3)]
    return AdapterConfig(cameras=cams, state_dim=14, action_dim=14, d_max=20)


def _matched_mlp_ms(config: AdapterConfig, params: int, repeats: int) -> float:
    """Median forward time of a plain MLP with ``params`` parameters over the adapter's camera
    tokens ``[1, cameras * T, D]`` at batch 1 (the latency baseline)."""
    dim, width = config.cameras[0].dim, config.hidden
    tokens = sum(c.grid[0] * c.grid[1] for c in config.cameras)
    depth = max(1, round((params - dim * width) / (width * width)))
    layers: list[torch.nn.Module] = [torch.nn.Linear(dim, width)]
    for _ in range(depth):
        layers += [torch.nn.GELU(), torch.nn.Linear(width, width)]
    mlp = torch.nn.Sequential(*layers).eval()
    x = torch.randn(1, tokens, dim)
    times = []
    with torch.inference_mode():
        for i in range(2 + repeats):
            start = time.perf_counter()
            mlp(x)
            if i >= 2:
                times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def _train_tuples_per_s(adapter: FutureRTCAdapter, steps: int, batch: int = 8) -> float:
    inputs = example_inputs(adapter.config, batch)
    inputs["z_future"] = {k: v + 0.1 for k, v in inputs["z_stale"].items()}
    inputs["s_future"] = inputs["s_stale"] + 0.1
    opt = torch.optim.Adam(adapter.parameters(), lr=1e-4)
    weights = LossWeights(policy=0.0)
    times = []
    for i in range(steps + 1):
        start = time.perf_counter()
        loss = adapter_loss(adapter, adapter.predict(inputs), inputs, weights)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i:  # the first step allocates
            times.append(time.perf_counter() - start)
    return batch / min(times)


def main() -> dict[str, Any]:
    """Measure both shapes; print and return the figures."""
    repeats, steps = (3, 2) if is_quick() else (20, 5)
    torch.set_num_threads(1)  # stable figures on a shared machine
    result: dict[str, Any] = {"device": "cpu", "threads": torch.get_num_threads()}
    for name, shape in SHAPES.items():
        adapter = FutureRTCAdapter(_config(shape["grid"], shape["dim"])).eval()
        params = count_parameters(adapter)
        latency = measure_latency_ms(adapter, example_inputs(adapter.config, 1), repeats)
        baseline = _matched_mlp_ms(adapter.config, params, repeats)
        train = _train_tuples_per_s(adapter.train(), steps)
        result.update({
            f"{name}_params": params,
            f"{name}_params_over_budget": params / shape["budget"],
            f"{name}_params_over_paper": params / shape["paper_params"],
            f"{name}_latency_ms_batch1": latency,
            f"{name}_matched_mlp_ms_batch1": baseline,
            f"{name}_latency_over_matched_mlp": latency / baseline,
            f"{name}_paper_latency_ms_rtx4090": shape["paper_ms"],
            f"{name}_train_tuples_per_s_batch8": train,
        })  # fmt: skip
        print(
            f"adapter {name:>7}: {params / 1e6:.2f} M params ({params / shape['budget']:.2f} "
            f"of the {shape['budget'] / 1e6:.0f} M budget, paper "
            f"+{shape['paper_params'] / 1e6:.2f} M); "
            f"forward {latency:.1f} ms at batch 1 on CPU, {latency / baseline:.2f}x a "
            f"parameter-matched MLP over the same tokens (paper {shape['paper_ms']} ms on a "
            "4090); "
            f"training {train:.1f} tuples/s at batch 8"
        )
    return result


if __name__ == "__main__":
    main()
