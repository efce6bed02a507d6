"""The frozen-policy contract (DESIGN.md, "Frozen policies") and its registry.

Flow time (as LeRobot and openpi): ``x_tau = tau * eps + (1 - tau) * A``; tau = 1 is
noise, tau = 0 is data; the velocity target is ``u = eps - A``; the one-step estimate
is ``A_hat = x_tau - tau * v(x_tau, tau | context)``.

Units: ``state`` and the chunks returned by ``sample`` are in raw dataset units.
``x_tau``, ``noise`` and ``v`` live in the policy's own (normalised) action space,
the space its flow is defined in; ``to_policy_actions`` / ``from_policy_actions`` map
raw chunks into and out of it. ``A'`` may be wider than ``A`` (LeRobot pads to
``max_action_dim``): its first ``action_dim`` dims are the robot's, the rest is padding.

``task`` (velocity / sample): the language instruction, one string for the whole batch or one
per row; None uses the policy's default. Policies without language (the demo) ignore it.
A policy may also offer ``encoder_identity() -> EncoderIdentity``: which encoder produced the
latents it consumes (training and the runtime refuse latents and adapters of another one).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import torch

from frtc_data.devices import checked_device
from frtc_data.errors import FrtcUserError
from frtc_data.registry import LazyRegistry

Latents = dict[str, torch.Tensor]  # camera key -> [B, T, D]


def latent_row(latents: Latents, i: int) -> Latents:
    """Row ``i`` of batched latents: ``[1, T, D]`` per camera (a view, not a copy)."""
    return {k: v[i : i + 1] for k, v in latents.items()}


class FrozenPolicy(Protocol):
    """A frozen flow-matching action-chunk policy with an entry point for latents."""

    cameras: list[str]  # camera keys in the policy's order
    chunk_size: int  # H
    action_dim: int  # A (raw)
    state_dim: int  # S (raw)

    def encode(self, images: dict[str, torch.Tensor]) -> Latents:
        """uint8 ``[B, H, W, 3]`` per camera -> latents ``[B, T, D]`` per camera."""
        ...

    def velocity(
        self,
        x_tau: torch.Tensor,
        tau: torch.Tensor,
        latents: Latents,
        state: torch.Tensor,
        *,
        task: str | Sequence[str] | None = None,
    ) -> torch.Tensor:
        """Flow field at one tau: ``x_tau [B, H, A'], tau [B], state [B, S]`` -> ``[B, H, A']``."""
        ...

    def sample(
        self,
        latents: Latents,
        state: torch.Tensor,
        noise: torch.Tensor,
        steps: int,
        *,
        task: str | Sequence[str] | None = None,
    ) -> torch.Tensor:
        """Euler-integrate from ``noise [B, H, A']`` (tau 1 -> 0): raw chunk ``[B, H, A]``."""
        ...

    def to_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Raw chunk ``[B, H, A]`` -> the flow's action space ``[B, H, A']``."""
        ...

    def from_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_policy_actions`."""
        ...


PolicyBuilder = Callable[..., FrozenPolicy]
POLICIES: LazyRegistry[PolicyBuilder] = LazyRegistry(
    "policy backend",
    {
        "demo": "frtc_train.policies.demo_policy.model",
        "smolvla": "frtc_train.policies.smolvla",
        "pi05": "frtc_train.policies.pi05",
    },
)


def register_policy(name: str) -> Callable[[PolicyBuilder], PolicyBuilder]:
    """Decorator registering ``builder(checkpoint: Path, **options)`` under ``name``."""
    return POLICIES.register(name)


def policy_names() -> list[str]:
    """All known policy backends."""
    return POLICIES.names()


def build_policy(name: str, checkpoint: str | Path, **options: Any) -> FrozenPolicy:
    """Load the frozen policy ``name`` from a local checkpoint folder (``device=``: a device
    this machine has, checked before anything loads)."""
    if options.get("device") is not None:
        options["device"] = checked_device(options["device"])
    return POLICIES.get(name)(Path(checkpoint), **options)


def policy_device(policy: FrozenPolicy) -> torch.device:
    """Where ``policy`` computes (its ``device`` attribute; CPU when it has none)."""
    device = getattr(policy, "device", None)
    return device if isinstance(device, torch.device) else torch.device("cpu")


def noise_dim(policy: FrozenPolicy) -> int:
    """``A'``: the width of the flow noise, the policy's own action space (may differ from A)."""
    probe = policy.to_policy_actions(torch.zeros(1, policy.chunk_size, policy.action_dim))
    return int(probe.shape[-1])


def euler_steps(policy: FrozenPolicy, steps: int | None = None) -> int:
    """Integration steps of a sample: ``steps``, else the policy's ``num_steps``, else 10.

    ``steps`` must be a whole number >= 1: with none (0 or fewer) the Euler loop never runs and
    the "chunk" would be the noise itself.
    """
    if steps is None:
        return int(getattr(policy, "num_steps", None) or 10)
    return checked_steps(steps)


def checked_steps(steps: Any) -> int:
    """``steps`` as an int >= 1 (Euler steps of a sample), or a user error naming it."""
    try:
        whole = int(steps)
    except (TypeError, ValueError, OverflowError):
        whole = None
    if isinstance(steps, bool) or whole is None or whole != steps:
        raise FrtcUserError(f"Euler steps must be a whole number >= 1, got {steps!r}")
    if whole < 1:
        raise FrtcUserError(
            f"Euler steps must be >= 1, got {steps}: with none the chunk would be the noise "
            "itself (leave steps out for the policy's own number)"
        )
    return whole


def camera_aliases(policy: Any) -> dict[str, str]:
    """The checkpoint's own key -> frtc's name of each renamed camera (a LeRobot fine-tune's
    rename map, ``frtc_data.encoders.lerobot_cameras``; empty for every other policy)."""
    mapped = getattr(getattr(policy, "encoder", None), "camera_map", None)
    if mapped is None:
        return {}
    return {p: n for n, p in zip(mapped.names, mapped.policy_keys, strict=True) if p != n}
