"""L_readout: the latent error seen through the frozen demo policy's readout (loss.readout)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError
from frtc_data.sampler import DelaySampler
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.adapter.losses import LossWeights, adapter_loss, readout_loss
from frtc_train.adapter.task import AdapterTask, state_tuples
from frtc_train.policies.demo_policy.model import DemoPolicy
from tests.fixtures.latent_cache_factory import write_latent_cache
from tests.fixtures.validation_factory import CAMERAS, DIM, GRID, tiny_policy

H = 12  # the toy policy's chunk
SMALL = {"hidden": 16, "motion_dim": 16, "motion_heads": 2, "synth_dim": 8, "scm_hidden": 16}


@pytest.fixture
def setup(tmp_path: Path) -> tuple[LatentCache, FutureRTCAdapter, DemoPolicy]:
    layout = {key: (tuple(GRID), DIM, "float16") for key in CAMERAS}
    root = write_latent_cache(tmp_path / "c", [30, 24], cameras=layout, state_dim=4,  # type: ignore[arg-type]
                              action_dim=4, values="random")  # fmt: skip
    cache = LatentCache(root)
    adapter = FutureRTCAdapter.for_cache(
        cache, d_max=4, tuples=state_tuples(cache, 4, None), rollforward={"mode": "delta"}, **SMALL
    )
    return cache, adapter, tiny_policy(H)


def _perturbed(adapter: FutureRTCAdapter) -> FutureRTCAdapter:
    torch.manual_seed(3)
    with torch.no_grad():
        for p in adapter.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return adapter


def test_zero_for_the_true_latent_and_gradients_reach_the_adapter_only(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=4, chunk_size=H, seed=1).batch(16)
    out = _perturbed(adapter).predict(batch)
    loss = readout_loss(policy, out, batch)
    assert loss.item() > 0
    loss.backward()
    assert all(p.grad is None for p in policy.net.parameters())
    assert adapter.opm is not None and adapter.opm.synth_head.weight.grad.abs().sum() > 0
    out.z_hat = batch["z_future"]
    assert readout_loss(policy, out, batch).item() == 0.0


def test_in_units_of_the_readout_variance(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=4, chunk_size=H, seed=2).batch(16)
    out = adapter.predict(batch)  # untrained: z_hat = z_stale
    keys = list(policy.cameras)
    with torch.no_grad():
        true = policy.readout({k: batch["z_future"][k] for k in keys})
        stale = policy.readout({k: batch["z_stale"][k] for k in keys})
    expected = (stale - true).pow(2).mean() / true.var(dim=0, unbiased=False).mean()
    assert torch.allclose(readout_loss(policy, out, batch).detach(), expected)


def test_weight_switches_and_user_errors(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=4, chunk_size=H, seed=4).batch(8)
    out = _perturbed(adapter).predict(batch)
    weights = LossWeights(policy=0.0, readout=2.0)
    terms = adapter_loss(adapter, out, batch, weights, policy)
    assert torch.allclose(terms["loss"], terms["state"] + terms["obs"] + 2.0 * terms["readout"])
    assert "readout" not in adapter_loss(adapter, out, batch, LossWeights(policy=0.0), policy)
    with pytest.raises(FrtcUserError, match=r"loss.readout needs .*NoneType.*loss.readout=0"):
        adapter_loss(adapter, out, batch, weights)

    class NoReadout:
        cameras = policy.cameras

    with pytest.raises(FrtcUserError, match=r"loss.readout needs .*NoReadout.*loss.readout=0"):
        readout_loss(NoReadout(), out, batch)  # type: ignore[arg-type]
    with pytest.raises(FrtcUserError, match="'readout' must be >= 0"):
        LossWeights(readout=-1.0)


def test_training_on_it_brings_the_readout_nearer(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    sampler = DelaySampler(cache, d_max=4, chunk_size=H, seed=5)
    held = sampler.draw(64, step=10**6)
    before = readout_loss(policy, adapter.predict(held), held).item()
    opt = torch.optim.Adam(adapter.parameters(), lr=3e-3)
    weights = LossWeights(state=0.0, obs=0.0, policy=0.0, readout=1.0)
    for _ in range(60):
        batch = sampler.batch(32)
        loss = adapter_loss(adapter, adapter.predict(batch), batch, weights, policy)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = readout_loss(policy, adapter.predict(held), held).item()
    assert after < 0.8 * before, (before, after)


def test_a_recipe_asking_for_it_without_a_readout_is_refused_before_training(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    sampler = DelaySampler(cache, d_max=4, chunk_size=H)
    weights = LossWeights(readout=1.0)
    AdapterTask(adapter, sampler, batch_size=4, weights=weights, policy=policy)  # has a readout
    with pytest.raises(FrtcUserError, match=r"loss.readout needs .*NoneType.*loss.readout=0"):
        AdapterTask(adapter, sampler, batch_size=4, weights=weights, policy=None)
