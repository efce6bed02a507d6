"""Revealing execution-time inputs to an adapter mode: where its gap to the oracle comes from.

A diagnostic for validation, never for a robot: an oracle (the simulator run ahead through
the committed actions) knows the true latents and state at the handoff, and a
:class:`Reveal` replaces some of the adapter's predictions with them before the policy
samples. With the true state, one camera's true latent, or every camera's, the policy's
success and speed say how much of the adapter's gap to ``oracle`` that input's prediction
causes. ``matched_noise`` replaces every predicted latent with the true one plus isotropic
Gaussian noise of the prediction's own per-sample mean squared error: an error of the same
size in no particular direction. When that costs nothing while the prediction does, the
error's direction (what the policy reads), not its size, is what the adapter gets wrong.
A mixed reveal (``robot:NAME``, ``objects:NAME``) gives one camera the latent of a picture in
which only the robot (and so a camera it carries), or only the objects, are at the handoff:
which of the two motions the camera's prediction has to get right.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from frtc_train.policies.base import Latents
from frtc_train.runtime.modes import MIXED_PARTS


@dataclass
class Reveal:
    """What to put in place of the adapter's predictions for one request.

    latents: camera -> ``[1, T, D]`` true latents that replace ``z_hat`` for those cameras
    state: ``[S]`` the true state that replaces ``s_hat``, or None
    noise_seed: with ``matched_noise``, the seed of this request's noise
    matched_noise: ``latents`` (every camera) plus noise of ``z_hat``'s error size instead
    """

    latents: Latents = field(default_factory=dict)
    state: np.ndarray | None = None
    noise_seed: int = 0
    matched_noise: bool = False


def apply_reveals(
    reveals: list[Reveal], z_hat: Latents, s_hat: torch.Tensor
) -> tuple[Latents, torch.Tensor]:
    """The conditioning pair with the revealed inputs in place (one reveal per batch row).

    ``z_hat``: camera -> ``[B, T, D]``; ``s_hat``: ``[B, S]``. Every reveal of a batch
    reveals the same inputs (one validation mode per batch).
    """
    first = reveals[0]
    z_out = dict(z_hat)
    for key in first.latents:
        true = torch.cat([r.latents[key] for r in reveals]).to(z_hat[key])
        z_out[key] = _noisy(true, z_hat[key], reveals) if first.matched_noise else true
    s_out = s_hat
    if first.state is not None:
        states = np.stack([np.asarray(r.state, np.float32).reshape(-1) for r in reveals])
        s_out = torch.from_numpy(states).to(s_hat)
    return z_out, s_out


def _noisy(true: torch.Tensor, predicted: torch.Tensor, reveals: list[Reveal]) -> torch.Tensor:
    """``true`` ``[B, T, D]`` plus isotropic noise whose mean square per row is ``predicted``'s
    mean squared error against ``true`` (noise drawn from each reveal's seed)."""
    mse = (predicted.float() - true.float()).pow(2).mean(dim=(1, 2))
    noise = torch.stack([
        torch.randn(true.shape[1:], generator=torch.Generator().manual_seed(r.noise_seed))
        for r in reveals
    ]).to(true.device)  # fmt: skip
    scale = (mse / noise.pow(2).mean(dim=(1, 2)).clamp_min(1e-12)).sqrt()
    return (true.float() + scale[:, None, None] * noise).to(true.dtype)


def mixed_part(kind: str) -> tuple[str | None, str]:
    """``("robot", "camera:NAME")`` for ``"robot:NAME"`` (likewise ``"objects:NAME"``): a
    camera's latent from a picture with only that part of the scene at the handoff (the rest
    as captured); ``(None, kind)`` for every other kind."""
    part, _, name = kind.partition(":")
    return (part, f"camera:{name}") if part in MIXED_PARTS and name else (None, kind)


def revealed(kind: str, latents: Latents, state: np.ndarray, seed: int) -> Reveal:
    """The :class:`Reveal` of one request from the oracle's true ``latents`` (camera ->
    ``[1, T, D]``) and ``state`` ``[S]``: ``kind`` is ``"state"``, ``"obs"`` (every camera),
    ``"noise"`` (every camera, matched noise) or ``"camera:NAME"`` (the camera whose key is
    NAME or ends with ``.NAME``)."""
    if kind == "state":
        return Reveal(state=np.asarray(state).copy())
    if kind == "obs":
        return Reveal(latents=dict(latents))
    if kind == "noise":
        return Reveal(latents=dict(latents), noise_seed=seed, matched_noise=True)
    name = kind.removeprefix("camera:")
    keys = [k for k in latents if k == name or k.endswith("." + name)]
    if not kind.startswith("camera:") or len(keys) != 1:
        raise ValueError(f"cannot reveal '{kind}': the latents' cameras are {', '.join(latents)}")
    return Reveal(latents={keys[0]: latents[keys[0]]})
