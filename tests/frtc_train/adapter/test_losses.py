"""Losses: L_state, L_obs (+ cosine), L_policy through a real frozen flow policy, switches."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError
from frtc_data.sampler import DelaySampler
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.adapter.losses import (
    LossWeights,
    adapter_loss,
    obs_loss,
    one_step_estimate,
    policy_loss,
    state_loss,
)
from frtc_train.adapter.task import state_tuples
from tests.fixtures.latent_cache_factory import write_latent_cache

CAMS = {"front": ((2, 2), 6, "float16"), "side": ((1, 3), 6, "float16")}
SMALL = {"hidden": 16, "motion_dim": 16, "motion_heads": 2, "synth_dim": 8, "scm_hidden": 16}
H = 4


class TinyFlowPolicy(nn.Module):
    """A small frozen flow policy honouring the FrozenPolicy protocol.

    The velocity of chunk step k depends on x_tau[k], tau, k, pooled latents and the state
    (no mixing across steps), which lets a test check that padded steps are ignored.
    """

    def __init__(self, cameras: list[str], dim: int, state_dim: int, action_dim: int) -> None:
        super().__init__()
        self.cameras, self.chunk_size = cameras, H
        self.action_dim, self.state_dim = action_dim, state_dim
        ctx = len(cameras) * dim + state_dim
        self.net = nn.Sequential(nn.Linear(action_dim + 2 + ctx, 32), nn.Tanh(),
                                 nn.Linear(32, action_dim))  # fmt: skip
        self.pixels = nn.Linear(3, dim)
        self.requires_grad_(False)
        self.eval()

    def encode(self, images: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.pixels(v.float().mean((1, 2)) / 255.0)[:, None] for k, v in images.items()}

    def velocity(self, x_tau, tau, latents, state, *, task=None):  # type: ignore[no-untyped-def]
        b = x_tau.shape[0]
        ctx = torch.cat([latents[k].mean(1) for k in self.cameras] + [state], dim=-1)
        k = torch.arange(H, dtype=x_tau.dtype).expand(b, H)[..., None] / H
        per_step = [x_tau, tau[:, None, None].expand(b, H, 1), k, ctx[:, None].expand(b, H, -1)]
        return self.net(torch.cat(per_step, dim=-1))

    def sample(self, latents, state, noise, steps, *, task=None):  # type: ignore[no-untyped-def]
        x, dt = noise, 1.0 / steps
        for i in range(steps):
            tau = torch.full((noise.shape[0],), 1.0 - i * dt)
            x = x - dt * self.velocity(x, tau, latents, state)
        return self.from_policy_actions(x)

    def to_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        return chunk / 2.0

    def from_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        return chunk * 2.0


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def setup(tmp_path: Path) -> tuple[LatentCache, FutureRTCAdapter, TinyFlowPolicy]:
    cache = LatentCache(write_latent_cache(tmp_path / "c", [10, 7], cameras=CAMS, state_dim=3,
                                           action_dim=3, values="random"))  # fmt: skip
    adapter = _for_cache(cache, 3, rollforward={"mode": "delta"}, **SMALL)
    torch.manual_seed(0)
    policy = TinyFlowPolicy(list(CAMS), 6, 3, 3)
    return cache, adapter, policy


def _for_cache(cache: LatentCache, d_max: int, **options: Any) -> FutureRTCAdapter:
    """A fresh adapter with statistics on the cache's delay tuples (every episode)."""
    tuples = state_tuples(cache, d_max, None)
    return FutureRTCAdapter.for_cache(cache, d_max=d_max, tuples=tuples, **options)


def _perturbed(adapter: FutureRTCAdapter) -> FutureRTCAdapter:
    with torch.no_grad():
        for p in adapter.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return adapter


def test_policy_estimate_matches_the_flow_convention(setup) -> None:  # type: ignore[no-untyped-def]
    _, _, policy = setup
    latents = {k: torch.randn(2, 4, 6) for k in CAMS}
    x, tau, state = torch.randn(2, H, 3), torch.tensor([0.3, 0.7]), torch.randn(2, 3)
    v = policy.velocity(x, tau, latents, state)
    expected = x - tau[:, None, None] * v  # A_hat = x_tau - tau * v
    assert torch.equal(one_step_estimate(policy, x, tau, latents, state), expected)


def test_policy_loss_is_zero_for_the_true_context(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H).batch(8)
    out = adapter.predict(batch)
    out.z_hat, out.s_hat = batch["z_future"], batch["s_future"]
    gen = torch.Generator().manual_seed(0)
    assert policy_loss(policy, out, batch, generator=gen).item() == 0.0


def test_policy_loss_against_the_data_is_the_policy_flow_error(setup) -> None:  # type: ignore[no-untyped-def]
    """``policy_target: data``: at the true context the term is the frozen policy's own
    flow-matching error on the recorded chunks (not 0, as against the teacher), by hand."""
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H, seed=5).batch(8)
    out = adapter.predict(batch)
    out.z_hat, out.s_hat = batch["z_future"], batch["s_future"]
    loss = policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(6),
                       policy_target="data")  # fmt: skip
    gen = torch.Generator().manual_seed(6)  # the same draw: noise, then tau
    target = policy.to_policy_actions(batch["chunk_future"])
    noise = torch.randn(target.shape, generator=gen)
    tau = 0.1 + 0.8 * torch.rand(target.shape[0], generator=gen)
    x_tau = tau[:, None, None] * noise + (1 - tau[:, None, None]) * target
    estimate = one_step_estimate(policy, x_tau, tau, batch["z_future"], batch["s_future"])
    keep = (~batch["chunk_pad"]).float()[..., None]
    expected = (((estimate - target) ** 2) * keep).sum() / (keep.sum() * target.shape[-1])
    assert loss.item() > 0
    assert torch.allclose(loss, expected)
    assert policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(6)) == 0.0


def test_an_unknown_policy_target_is_named() -> None:
    with pytest.raises(FrtcUserError, match=r"policy_target 'dat' is not one of teacher, data"):
        LossWeights(policy_target="dat")


def test_policy_loss_gradients_reach_the_adapter_only(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H, seed=2).batch(8)
    out = _perturbed(adapter).predict(batch)
    loss = policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(1))
    assert loss.item() > 0
    loss.backward()
    assert all(p.grad is None for p in policy.parameters())
    assert adapter.opm is not None and adapter.scm is not None
    assert adapter.opm.synth_head.weight.grad.abs().sum() > 0
    assert adapter.scm.head.weight.grad.abs().sum() > 0


def test_policy_loss_ignores_padded_chunk_steps(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H, seed=3).batch(64)
    assert batch["chunk_pad"].any()
    out = _perturbed(adapter).predict(batch)
    base = policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(4))
    changed = dict(batch)
    changed["chunk_future"] = batch["chunk_future"].masked_fill(batch["chunk_pad"][..., None], 1e3)
    again = policy_loss(policy, out, changed, generator=torch.Generator().manual_seed(4))
    assert torch.allclose(base, again)


def test_state_and_obs_losses_by_hand(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, _ = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H, seed=5).batch(16)
    out = adapter.predict(batch)  # identity adapter: s_delta = 0, z_hat = z_stale
    residual = batch["s_future"] - out.s_tilde  # delta mode: (-) is a difference
    expected_state = ((residual / adapter.norm.residual_scale) ** 2).mean()
    assert torch.allclose(state_loss(adapter, out, batch), expected_state)
    per_cam = []
    for i, key in enumerate(CAMS):
        std = adapter.norm.latent_std[i]
        per_cam.append((((batch["z_stale"][key] - batch["z_future"][key]) / std) ** 2).mean())
    assert torch.allclose(obs_loss(adapter, out, batch), torch.stack(per_cam).mean())
    with_cos = obs_loss(adapter, out, batch, cosine=0.5)
    assert with_cos > obs_loss(adapter, out, batch)


def test_total_and_switches(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H, seed=6).batch(8)
    out = _perturbed(adapter).predict(batch)
    gen = torch.Generator().manual_seed(7)
    terms = adapter_loss(adapter, out, batch, LossWeights(), policy, generator=gen)
    expected = terms["state"] + terms["obs"] + 10.0 * terms["policy"]
    assert torch.allclose(terms["loss"], expected)
    only_obs = adapter_loss(adapter, out, batch, LossWeights(state=0.0, policy=0.0))
    assert "policy" not in only_obs and not only_obs["state"].requires_grad
    assert torch.allclose(only_obs["loss"], only_obs["obs"])
    with pytest.raises(FrtcUserError, match="needs the frozen policy"):
        adapter_loss(adapter, out, batch, LossWeights())
    with pytest.raises(FrtcUserError, match="must be >= 0"):
        LossWeights(obs=-1.0)


def test_chunk_size_mismatch_is_a_user_error(setup) -> None:  # type: ignore[no-untyped-def]
    cache, adapter, policy = setup
    batch = DelaySampler(cache, d_max=3, chunk_size=H + 1).batch(2)
    with pytest.raises(FrtcUserError, match="chunk_size"):
        policy_loss(policy, adapter.predict(batch), batch)


@pytest.mark.integration
def test_state_correction_learns_a_systematic_lag(tmp_path: Path) -> None:
    """The follower loses 0.02 per step against its delta commands: SCM learns -0.02 * d."""
    root = write_latent_cache(tmp_path / "lag", [20] * 6, state_dim=2, action_dim=2,
                              values="random")  # fmt: skip
    action = np.load(root / "action.npy") * 0.1
    state = np.zeros_like(action)
    for e in range(6):
        for t in range(1, 20):
            r = e * 20 + t
            state[r] = state[r - 1] + action[r - 1] - 0.02
    np.save(root / "action.npy", action.astype(np.float32))
    np.save(root / "state.npy", state.astype(np.float32))
    (root / "stats.json").unlink()
    cache = LatentCache(root)
    adapter = _for_cache(cache, 4, rollforward={"mode": "delta"},
                                         opm=False, scm_hidden=32)  # fmt: skip
    sampler = DelaySampler(cache, d_max=4, chunk_size=1)
    held = sampler.draw(256, step=10**6)
    before = state_loss(adapter, adapter.predict(held), held).item()
    opt = torch.optim.Adam(adapter.parameters(), lr=3e-3)
    for _ in range(150):
        batch = sampler.batch(64)
        loss = adapter_loss(adapter, adapter.predict(batch), batch, LossWeights(policy=0.0))
        opt.zero_grad()
        loss["loss"].backward()
        opt.step()
    after = state_loss(adapter, adapter.predict(held), held).item()
    assert after < 0.05 * before, (before, after)


@pytest.mark.integration
def test_policy_loss_through_lerobot_smolvla(tmp_path: Path) -> None:
    """L_policy through a tiny real LeRobot SmolVLA backend (frtc_train.testing.tiny_vla)."""
    from frtc_train.policies.base import build_policy
    from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla

    folder = build_tiny_smolvla(tmp_path / "smolvla", state_dim=6, action_dim=5, chunk_size=8)
    policy = build_policy("smolvla", folder, device="cpu", task="push the block")
    cams = dict.fromkeys(DEFAULT_CAMERAS, ((4, 4), 32, "float16"))
    cache = LatentCache(write_latent_cache(tmp_path / "c", [12, 12], cameras=cams, state_dim=6,
                                           action_dim=5, values="random"))  # fmt: skip
    adapter = _for_cache(cache, 3, rollforward={"mode": "delta"}, **SMALL)
    batch = DelaySampler(cache, d_max=3, chunk_size=8, seed=1).batch(4)
    out = adapter.predict(batch)
    out.z_hat, out.s_hat = batch["z_future"], batch["s_future"]
    assert policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(0)) == 0.0
    out = _perturbed(adapter).predict(batch)
    loss = policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(0))
    assert loss.item() > 0
    loss.backward()
    assert adapter.opm is not None and adapter.opm.synth_head.weight.grad.abs().sum() > 0


@pytest.mark.integration
@pytest.mark.parametrize("backend", ["smolvla", "pi05"])
def test_policy_loss_covers_the_real_action_dims_only(backend: str, tmp_path: Path) -> None:
    """LeRobot pads actions to max_action_dim (8 here, 5 real) and never trains the padding:
    L_policy is the mean over the real dims of the one-step estimates' squared difference."""
    from frtc_train.adapter.losses import one_step_estimate
    from frtc_train.policies.base import build_policy
    from frtc_train.testing import tiny_vla

    build = tiny_vla.build_tiny_pi05 if backend == "pi05" else tiny_vla.build_tiny_smolvla
    policy = build_policy(backend, build(tmp_path / backend), device="cpu")
    assert (policy.action_dim, policy.policy_action_dim) == (5, 8)
    cams = dict.fromkeys(tiny_vla.DEFAULT_CAMERAS, ((4, 4), 32, "float16"))
    cache = LatentCache(write_latent_cache(tmp_path / "c", [12, 12], cameras=cams, state_dim=6,
                                           action_dim=5, values="random"))  # fmt: skip
    adapter = _perturbed(_for_cache(cache, 3, rollforward={"mode": "delta"}, **SMALL))
    batch = DelaySampler(cache, d_max=3, chunk_size=8, seed=1).batch(4)
    out = adapter.predict(batch)
    loss = policy_loss(policy, out, batch, generator=torch.Generator().manual_seed(0))
    # the same draw by hand: noise, then tau, as policy_loss takes them from its generator
    gen = torch.Generator().manual_seed(0)
    target = policy.to_policy_actions(batch["chunk_future"])
    noise = torch.randn(target.shape, generator=gen)
    tau = 0.1 + 0.8 * torch.rand(target.shape[0], generator=gen)
    x_tau = tau[:, None, None] * noise + (1 - tau[:, None, None]) * target
    with torch.no_grad():
        teacher = one_step_estimate(policy, x_tau, tau, batch["z_future"], batch["s_future"],
                                    batch["task"])  # fmt: skip
        student = one_step_estimate(policy, x_tau, tau, out.z_hat, out.s_hat, batch["task"])
    keep = ~batch["chunk_pad"]
    sq = (student - teacher) ** 2  # [B, H, 8]
    real, padded = sq[..., :5][keep].mean(), sq[..., 5:][keep].mean()
    assert padded > 0.01 * real  # the padding's outputs do differ: leaving them out matters
    torch.testing.assert_close(loss.detach(), real, rtol=1e-5, atol=1e-7)
    assert not torch.isclose(loss.detach(), sq[keep].mean(), rtol=1e-3)
