"""FutureRTC training losses (DESIGN.md "Losses").

``L = w_state * L_state + w_obs * L_obs + lambda * L_policy`` with

* ``L_state = |((s[h] (-) s~) - s_delta) / scale|^2`` (scale: the adapter's residual scale),
* ``L_obs = |norm(z[h]) - norm(z_hat)|^2`` on normalised latents, plus an optional
  ``w_cos * (1 - cos(z[h], z_hat))`` per token,
* ``L_policy = |A_hat(z_hat, s_hat) - A_hat(z[h], s[h])|^2`` with the frozen policy's one-step
  estimate at a shared noise and a shared ``x_tau`` built from the true chunk (the paper's
  consistency with the policy at the true context); with ``policy_target: data`` the recorded
  chunk ``A`` itself replaces the teacher, ``|A_hat(z_hat, s_hat) - A|^2`` (the policy's own
  flow-matching target, read through the adapter's context),
* optional ``w_readout * L_readout = |R(z_hat) - R(z[h])|^2 / var(R(z[h]))``: the latent error
  seen through the frozen policy's readout ``R`` (policies that expose ``readout``, the demo
  policy), in units of the batch's readout variance.

Flow time as LeRobot/openpi: ``x_tau = tau * eps + (1 - tau) * A`` (tau = 1 noise),
``A_hat = x_tau - tau * v(x_tau, tau)``; ``tau ~ U[tau_min, tau_max]`` per sample. The teacher
side runs without gradient; padded chunk steps (``chunk_pad``) are left out of the mean, and so
are the flow's padded action dims: LeRobot's SmolVLA and pi0.5 pad actions to ``max_action_dim``
(32) and never train the padding, so ``L_policy`` averages over the robot's ``action_dim`` real
dims only (the first ones of ``A'``). Teacher and student see the tuple's own instruction
(``batch["task"]``, one per row). Means are over all elements, so the terms are independent of
batch and latent sizes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from frtc_data.errors import FrtcUserError
from frtc_train.adapter.model import AdapterOutput, FutureRTCAdapter
from frtc_train.policies.base import FrozenPolicy

POLICY_TARGETS = ("teacher", "data")


@dataclass
class LossWeights:
    """Weights of the loss terms; 0 switches a term off (the paper's ablation rows)."""

    state: float = 1.0  # L_state (State Correction)
    obs: float = 1.0  # L_obs (Observation Prediction)
    policy: float = 10.0  # lambda of L_policy (the paper's value)
    cosine: float = 0.0  # optional cosine term inside L_obs
    tau_min: float = 0.1  # flow time range of L_policy (tau = 1 is noise)
    tau_max: float = 0.9
    readout: float = 0.0  # optional L_readout (needs a policy with ``readout``)
    policy_target: str = "teacher"  # L_policy against: teacher (true context) or data (chunk)

    def __post_init__(self) -> None:
        if self.policy_target not in POLICY_TARGETS:
            raise FrtcUserError(
                f"loss.policy_target '{self.policy_target}' is not one of "
                f"{', '.join(POLICY_TARGETS)} (teacher: the frozen policy at the true context, "
                "the paper's; data: the recorded chunk)"
            )
        for name in ("state", "obs", "policy", "cosine", "readout"):
            if getattr(self, name) < 0:
                raise FrtcUserError(f"loss weight '{name}' must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.tau_min <= self.tau_max <= 1.0:
            raise FrtcUserError(
                f"loss tau range [{self.tau_min}, {self.tau_max}] must lie within [0, 1]"
            )


def state_loss(
    adapter: FutureRTCAdapter, out: AdapterOutput, batch: dict[str, Any]
) -> torch.Tensor:
    """``L_state``: mean squared error of the residual, in residual-scale units (scalar)."""
    target = adapter.rollforward.ominus(batch["s_future"], out.s_tilde)
    return (((target - out.s_delta) / adapter.norm.residual_scale) ** 2).mean()


def obs_loss(
    adapter: FutureRTCAdapter, out: AdapterOutput, batch: dict[str, Any], cosine: float = 0.0
) -> torch.Tensor:
    """``L_obs``: mean over cameras of the normalised latent MSE (+ cosine term) (scalar)."""
    terms = []
    for key in adapter.config.camera_keys:
        pred = adapter.normalize_latent(key, out.z_hat[key])
        true = adapter.normalize_latent(key, batch["z_future"][key])
        term = ((pred - true) ** 2).mean()
        if cosine > 0:
            sim = torch.nn.functional.cosine_similarity(
                out.z_hat[key], batch["z_future"][key], dim=-1
            )
            term = term + cosine * (1.0 - sim).mean()
        terms.append(term)
    return torch.stack(terms).mean()


def one_step_estimate(
    policy: FrozenPolicy,
    x_tau: torch.Tensor,
    tau: torch.Tensor,
    latents: dict[str, torch.Tensor],
    state: torch.Tensor,
    task: Sequence[str] | None = None,
) -> torch.Tensor:
    """``A_hat = x_tau - tau * v(x_tau, tau)``: ``[B, H, A'], [B] -> [B, H, A']``.

    ``task``: one instruction per row (None: the policy's default instruction).
    """
    if task is None:
        v = policy.velocity(x_tau, tau, latents, state)
    else:
        v = policy.velocity(x_tau, tau, latents, state, task=list(task))
    return x_tau - tau[:, None, None] * v


def policy_loss(
    policy: FrozenPolicy,
    out: AdapterOutput,
    batch: dict[str, Any],
    *,
    tau_range: tuple[float, float] = (0.1, 0.9),
    generator: torch.Generator | None = None,
    policy_target: str = "teacher",
) -> torch.Tensor:
    """``L_policy`` through the frozen policy's velocity at shared noise and ``x_tau``, against
    the teacher's estimate or (``policy_target="data"``) the recorded chunk (scalar)."""
    chunk = batch["chunk_future"]
    if chunk.shape[1] != policy.chunk_size:
        raise FrtcUserError(
            f"the sampler's chunk_size ({chunk.shape[1]}) differs from the policy's chunk size "
            f"({policy.chunk_size}); set the recipe's chunk size to {policy.chunk_size}"
        )
    target = policy.to_policy_actions(chunk)
    b = target.shape[0]
    noise = torch.randn(target.shape, generator=generator, device="cpu").to(target)
    lo, hi = tau_range
    tau = (lo + (hi - lo) * torch.rand(b, generator=generator, device="cpu")).to(target)
    x_tau = tau[:, None, None] * noise + (1 - tau[:, None, None]) * target
    keys = list(policy.cameras)
    task = batch.get("task")
    if policy_target == "data":
        reference = target
    else:
        with torch.no_grad():
            reference = one_step_estimate(
                policy, x_tau, tau, {k: batch["z_future"][k] for k in keys}, batch["s_future"],
                task,
            )  # fmt: skip
    student = one_step_estimate(
        policy, x_tau, tau, {k: out.z_hat[k] for k in keys}, out.s_hat, task
    )
    real = int(policy.action_dim)  # the flow's first A dims; the rest is LeRobot's padding
    keep = (~batch["chunk_pad"]).to(target.dtype)[..., None]  # [B, H, 1]
    sq = ((student[..., :real] - reference[..., :real]) ** 2) * keep
    return sq.sum() / (keep.sum() * real).clamp(min=1.0)


def require_readout(policy: FrozenPolicy | None) -> Any:
    """The policy's ``readout(latents) -> [B, F]``; a user error when it has none."""
    readout = getattr(policy, "readout", None)
    if readout is None:
        raise FrtcUserError(
            f"loss.readout needs a frozen policy that exposes its readout of the latents (the demo "
            f"policy does; {type(policy).__name__} does not): set loss.readout=0"
        )
    return readout


def readout_loss(
    policy: FrozenPolicy | None, out: AdapterOutput, batch: dict[str, Any]
) -> torch.Tensor:
    """``L_readout``: MSE of the policy's readout ``[B, F]`` of ``z_hat`` against that of ``z[h]``,
    over the mean per-feature variance of the true readouts in the batch (scalar)."""
    readout = require_readout(policy)
    assert policy is not None  # require_readout refuses None
    keys = list(policy.cameras)
    with torch.no_grad():
        true = readout({k: batch["z_future"][k] for k in keys}).float()
        scale = true.var(dim=0, unbiased=False).mean().clamp(min=1e-8)
    pred = readout({k: out.z_hat[k] for k in keys}).float()
    return ((pred - true) ** 2).mean() / scale


def adapter_loss(
    adapter: FutureRTCAdapter,
    out: AdapterOutput,
    batch: dict[str, Any],
    weights: LossWeights,
    policy: FrozenPolicy | None = None,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """``{"loss", "state", "obs"[, "policy"][, "readout"]}``; switched-off terms are detached.

    ``L_policy`` and ``L_readout`` are only computed when their weight is positive (they need
    ``policy``).
    """
    terms = {
        "state": state_loss(adapter, out, batch),
        "obs": obs_loss(adapter, out, batch, weights.cosine),
    }
    if weights.policy > 0:
        if policy is None:
            raise FrtcUserError(
                "L_policy needs the frozen policy: configure one or set its weight to 0"
            )
        terms["policy"] = policy_loss(
            policy, out, batch, tau_range=(weights.tau_min, weights.tau_max), generator=generator,
            policy_target=weights.policy_target,
        )  # fmt: skip
    if weights.readout > 0:
        terms["readout"] = readout_loss(policy, out, batch)
    scale = {
        "state": weights.state, "obs": weights.obs, "policy": weights.policy,
        "readout": weights.readout,
    }  # fmt: skip
    total = out.s_hat.new_zeros(())
    for name, value in terms.items():
        if scale[name] > 0 and value.requires_grad:
            total = total + scale[name] * value
        else:
            terms[name] = value.detach()
    terms["loss"] = total
    return terms
