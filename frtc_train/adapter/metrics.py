"""Held-out adapter metrics per delay: prediction vs the stale / roll-forward baselines.

``latent_mse``: mean squared error of ``z_hat`` against ``z_future`` in the adapter's
normalised latent space (the space of L_obs), averaged over cameras; ``latent_mse_stale``:
the same for the stale latent ``z_stale``. ``state_mse``: mean squared ``s_future (-) s_hat``
(raw units, rotation-aware); ``state_mse_rollforward``: the same for the roll-forward ``s~``.
With a frozen policy that exposes ``readout(latents) -> [B, F]`` (the demo policy: its
keypoints and pooled features), ``readout_mse`` / ``readout_mse_stale`` are the same errors seen
through what the policy reads of the latents (mean squared difference of the readouts).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from frtc_train.adapter import AdapterOutput, FutureRTCAdapter

FIELDS = ("latent_mse", "latent_mse_stale", "state_mse", "state_mse_rollforward")
READOUT_FIELDS = ("readout_mse", "readout_mse_stale")
Readout = Callable[[dict[str, torch.Tensor]], torch.Tensor]  # latents per camera -> [B, F]


class DelayMetrics:
    """Sums of per-sample errors, bucketed by delay ``1..d_max``."""

    def __init__(self, d_max: int, readout: Readout | None = None) -> None:
        self.d_max = d_max
        self.readout = readout
        self.fields = FIELDS + (READOUT_FIELDS if readout is not None else ())
        self.count = torch.zeros(d_max + 1, dtype=torch.float64)
        self.sums = {name: torch.zeros(d_max + 1, dtype=torch.float64) for name in self.fields}

    def _latent(self, adapter: FutureRTCAdapter, z: dict[str, torch.Tensor],
                z_true: dict[str, torch.Tensor]) -> torch.Tensor:  # fmt: skip
        """Per-sample normalised MSE averaged over cameras: ``[B]``."""
        errs = []
        for key in adapter.config.camera_keys:
            diff = adapter.normalize_latent(key, z[key]) - adapter.normalize_latent(
                key, z_true[key]
            )
            errs.append(diff.float().pow(2).mean(dim=(1, 2)))
        return torch.stack(errs).mean(0)

    def add(self, adapter: FutureRTCAdapter, out: AdapterOutput, batch: dict[str, Any]) -> None:
        """Account one evaluated batch."""
        rf = adapter.rollforward
        s_true = batch["s_future"]
        per_sample = {
            "latent_mse": self._latent(adapter, out.z_hat, batch["z_future"]),
            "latent_mse_stale": self._latent(adapter, batch["z_stale"], batch["z_future"]),
            "state_mse": rf.ominus(s_true, out.s_hat).float().pow(2).mean(-1),
            "state_mse_rollforward": rf.ominus(s_true, out.s_tilde).float().pow(2).mean(-1),
        }
        if self.readout is not None:
            true = self.readout(batch["z_future"]).float()
            per_sample["readout_mse"] = (self.readout(out.z_hat).float() - true).pow(2).mean(-1)
            stale = self.readout(batch["z_stale"]).float()
            per_sample["readout_mse_stale"] = (stale - true).pow(2).mean(-1)
        delay = batch["delay"].cpu()
        self.count.index_add_(0, delay, torch.ones_like(delay, dtype=torch.float64))
        for name, values in per_sample.items():
            self.sums[name].index_add_(0, delay, values.detach().cpu().double())

    def rows(self) -> list[dict[str, Any]]:
        """One row per delay with samples, then ``delay: "all"`` (sample-weighted means)."""
        out: list[dict[str, Any]] = []
        for d in range(1, self.d_max + 1):
            n = float(self.count[d])
            if n:
                out.append({"delay": d, "n": int(n),
                            **{k: float(self.sums[k][d]) / n for k in self.fields}})  # fmt: skip
        total = float(self.count.sum())
        if total:
            out.append({"delay": "all", "n": int(total),
                        **{k: float(self.sums[k].sum()) / total for k in self.fields}})  # fmt: skip
        return out
