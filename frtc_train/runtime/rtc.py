"""Real-time chunking (Black et al., 2025): guided inpainting of the committed prefix.

While chunk ``c`` is computed from the observation at step ``g``, the robot keeps executing
the previous chunk. RTC samples the new chunk (index 0 = step ``g``) so that it agrees with
what the robot will do anyway: the ``d`` committed actions get weight 1, the rest of the
previous chunk that overlaps gets exponentially decaying weights, later steps weight 0. At
every Euler step the velocity is corrected by the gradient of the weighted inpainting error
of the one-step estimate (a pseudo-inverse guidance step), with the guidance weight clipped
at ``beta``.

Flow time as LeRobot/openpi (DESIGN.md): ``x_tau = tau * eps + (1 - tau) * A`` (tau = 1 noise),
``A_hat = x_tau - tau * v`` and Euler steps ``x <- x - dt * v``. In the paper's time
``t = 1 - tau`` the guidance weight is ``min(beta, (1 - t) / (t * r^2))`` with
``r^2 = (1 - t)^2 / (t^2 + (1 - t)^2)``.
"""

from __future__ import annotations

import math

import torch

from frtc_train.policies.base import FrozenPolicy, Latents
from frtc_train.recipe.validate_section import RTC_BETA


def prefix_weights(horizon: int, committed: int, overlap: int) -> torch.Tensor:
    """Inpainting weights ``[H]``: 1 on the ``committed`` prefix, decaying to ``overlap``, then 0.

    ``overlap`` (>= committed) is how many leading steps the previous plan still covers.
    """
    overlap = min(max(overlap, committed), horizon)
    weights = torch.zeros(horizon)
    weights[:committed] = 1.0
    span = overlap - committed + 1
    for i in range(committed, overlap):
        c = (overlap - i) / span
        weights[i] = c * (math.exp(c) - 1.0) / (math.e - 1.0)
    return weights


def guidance_weight(tau: float, beta: float) -> float:
    """The clipped guidance weight at flow time ``tau`` (ours: 1 = noise)."""
    if not 0.0 < tau < 1.0:
        return beta
    return min(beta, ((1.0 - tau) ** 2 + tau**2) / ((1.0 - tau) * tau))


def rtc_sample(
    policy: FrozenPolicy,
    latents: Latents,
    state: torch.Tensor,
    noise: torch.Tensor,
    steps: int,
    target: torch.Tensor,
    weights: torch.Tensor,
    beta: float = RTC_BETA,
    *,
    task: str | None = None,
) -> torch.Tensor:
    """Guided Euler sampling: raw chunk ``[B, H, A]``.

    ``noise [B, H, A']`` and ``target [B, H, A']`` live in the policy's flow space (``target``
    holds the previous plan aligned to this chunk's index 0); ``weights [H]`` from
    :func:`prefix_weights`. With all weights 0 this equals ``policy.sample`` (same Euler grid).
    ``task``: the instruction passed to every ``velocity`` call (None: the policy's default).
    """
    extra = {} if task is None else {"task": task}
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    x = noise.float()
    w = weights.to(x.device, torch.float32)[None, :, None]
    y = target.to(x.device, torch.float32)
    dt = 1.0 / steps
    for i in range(steps):
        tau_value = 1.0 - i * dt
        tau = torch.full((x.shape[0],), tau_value, device=x.device)
        with torch.enable_grad():
            x_in = x.detach().requires_grad_(True)
            v = policy.velocity(x_in, tau, latents, state, **extra)
            a_hat = x_in - tau_value * v
            error = 0.5 * (w * (y - a_hat) ** 2).sum()
            (grad,) = torch.autograd.grad(error, x_in)
        v = v.detach() + guidance_weight(tau_value, beta) * grad
        x = x - dt * v
    return policy.from_policy_actions(x.detach())
