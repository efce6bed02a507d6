"""``adapter_summary``: parameter count and measured forward latency (for ``frtc-train info``)."""

from __future__ import annotations

import statistics
import time
from typing import Any

import torch

from frtc_train.adapter.config import AdapterConfig
from frtc_train.adapter.model import FutureRTCAdapter


def count_parameters(module: torch.nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def example_inputs(
    config: AdapterConfig, batch: int = 1, delay: int | None = None
) -> dict[str, Any]:
    """Random inputs of the right shapes (a sampler batch without targets)."""
    d = config.d_max if delay is None else delay
    gen = torch.Generator().manual_seed(0)
    z = {c.key: torch.randn(batch, c.tokens, c.dim, generator=gen) for c in config.cameras}
    mask = torch.arange(config.d_max)[None, :].expand(batch, -1) < d
    return {
        "z_stale": z,
        "z_init": {k: v.clone() for k, v in z.items()},
        "s_stale": torch.randn(batch, config.state_dim, generator=gen),
        "actions_committed": torch.randn(batch, config.d_max, config.action_dim, generator=gen),
        "committed_mask": mask.clone(),
        "delay": torch.full((batch,), d, dtype=torch.long),
    }


def measure_latency_ms(
    adapter: FutureRTCAdapter, batch: dict[str, Any], repeats: int = 10, warmup: int = 2
) -> float:
    """Median wall time of one forward pass in milliseconds (no gradients)."""
    device = next(adapter.parameters(), torch.zeros(0)).device
    times = []
    with torch.inference_mode():
        for i in range(warmup + repeats):
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            start = time.perf_counter()
            adapter.predict(batch)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if i >= warmup:
                times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def _to(batch: dict[str, Any], device: torch.device | str) -> dict[str, Any]:
    return {
        k: {c: t.to(device) for c, t in v.items()} if isinstance(v, dict) else v.to(device)
        for k, v in batch.items()
    }


def adapter_summary(
    config: AdapterConfig, *, batch: int = 1, repeats: int = 10, device: str = "cpu"
) -> dict[str, Any]:
    """``{"params", "params_scm", "params_opm", "latency_ms", "device", "batch"}`` at max delay."""
    adapter = FutureRTCAdapter(config).to(device).eval()
    scm = count_parameters(adapter.scm) if adapter.scm is not None else 0
    latency = measure_latency_ms(adapter, _to(example_inputs(config, batch), device), repeats)
    total = count_parameters(adapter)
    return {
        "params": total,
        "params_scm": scm,
        "params_opm": total - scm,
        "latency_ms": latency,
        "device": str(device),
        "batch": batch,
    }
