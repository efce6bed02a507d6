"""Held-out adapter metrics: token errors and errors through the policy's own readout."""

from __future__ import annotations

import pytest
import torch

from frtc_train.adapter.metrics import DelayMetrics
from tests.fixtures.validation_factory import CAMERAS, DIM, GRID, identity_adapter, tiny_policy


def _batch(b: int = 6) -> dict:
    torch.manual_seed(0)
    tokens = GRID[0] * GRID[1]
    future = {c: torch.randn(b, tokens, DIM) for c in CAMERAS}
    stale = {c: z + 0.5 * torch.randn_like(z) for c, z in future.items()}
    state = torch.randn(b, 4)
    return {
        "z_future": future, "z_stale": stale, "s_future": state,
        "delay": torch.tensor([1, 2, 2, 3, 3, 3]),
    }  # fmt: skip


def test_readout_errors_compare_what_the_policy_reads() -> None:
    adapter, policy = identity_adapter(d_max=4), tiny_policy()
    batch = _batch()
    mask = torch.arange(4)[None] < batch["delay"][:, None]
    out = adapter.predict({
        **batch, "z_init": batch["z_stale"], "s_stale": batch["s_future"],
        "actions_committed": torch.zeros(6, 4, 4), "committed_mask": mask,
    })  # fmt: skip
    out.z_hat = {c: z.clone() for c, z in batch["z_future"].items()}  # a perfect prediction
    metrics = DelayMetrics(4, policy.readout)
    metrics.add(adapter, out, batch)
    rows = {r["delay"]: r for r in metrics.rows()}
    assert set(rows) == {1, 2, 3, "all"} and rows["all"]["n"] == 6
    for row in rows.values():
        assert row["readout_mse"] == pytest.approx(0.0, abs=1e-12)
        assert row["readout_mse_stale"] > 0 and row["latent_mse_stale"] > 0
    plain = DelayMetrics(4)
    plain.add(adapter, out, batch)
    assert "readout_mse" not in plain.rows()[0]  # a policy without a readout: token errors only
