"""Tiny real models for the validation tests: an untrained demo policy and an identity adapter.

The policy is frtc's own demo flow policy at a toy size (milliseconds per chunk on a CPU) with
small flow statistics, so its actions stay near the current joints; the adapter is untrained,
which makes it the identity (``z_hat = z_stale``, ``s_hat`` = the absolute roll-forward).
"""

from __future__ import annotations

from pathlib import Path

import torch

from frtc_data.encoders.demo import DemoEncoderConfig
from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter
from frtc_train.policies.demo_policy.model import (
    DemoPolicy,
    DemoPolicyConfig,
    DemoPolicyNet,
    save_demo_policy,
)

CAMERAS = ["observation.images.scene", "observation.images.wrist"]
FRAME = [32, 32]
GRID = [4, 4]
DIM = 16


def tiny_policy_net(
    chunk_size: int = 12, seed: int = 0, cameras: list[str] | None = None
) -> DemoPolicyNet:
    """An untrained toy demo policy over the sim's 4 joints (actions near the current joints)."""
    torch.manual_seed(seed)
    keys = cameras or CAMERAS
    encoder = DemoEncoderConfig(cameras=keys, image_size=FRAME, grid=GRID, dim=DIM, widths=[8])
    config = DemoPolicyConfig(
        state_dim=4, action_dim=4, chunk_size=chunk_size, keypoints=4, pooled=4, context=16,
        hidden=32, depth=1, time_dim=8, num_steps=3, frame_size=FRAME,
    )  # fmt: skip
    net = DemoPolicyNet(encoder, config)
    stats = net.stats()
    stats["flow_std"] = torch.full_like(stats["flow_std"], 0.02)
    net.set_stats(stats)
    return net


def tiny_policy(chunk_size: int = 12) -> DemoPolicy:
    """The frozen toy policy."""
    return DemoPolicy(tiny_policy_net(chunk_size))


def identity_adapter(d_max: int = 8) -> FutureRTCAdapter:
    """An untrained (identity) adapter for the toy policy's cameras."""
    config = AdapterConfig(
        cameras=[CameraLayout(key=c, grid=GRID, dim=DIM) for c in CAMERAS], state_dim=4,
        action_dim=4, d_max=d_max, rollforward={"mode": "absolute"}, hidden=16, motion_dim=16,
        motion_layers=1, motion_heads=2, synth_dim=8, fuse_blocks=1, scm_hidden=16, scm_layers=2,
    )  # fmt: skip
    return FutureRTCAdapter(config)


def write_models(root: Path, chunk_size: int = 12, d_max: int = 8) -> tuple[Path, Path]:
    """Save the toy policy and adapter under ``root``: ``(policy_dir, adapter_dir)``."""
    policy_dir = save_demo_policy(tiny_policy_net(chunk_size), root / "policy")
    adapter_dir = identity_adapter(d_max).save_pretrained(root / "run" / "model")
    return policy_dir, adapter_dir


class RecordingPolicy:
    """A frozen policy that forwards to another and records every chunk it returns.

    ``chunks`` holds raw ``[H, A]`` chunks (from ``sample`` and from RTC's guided sampler,
    which ends in ``from_policy_actions``); ``states`` the state each ``sample`` was given.
    """

    def __init__(self, inner: DemoPolicy) -> None:
        self.inner = inner
        self.cameras = inner.cameras
        self.chunk_size, self.action_dim, self.state_dim = (
            inner.chunk_size, inner.action_dim, inner.state_dim,
        )  # fmt: skip
        self.num_steps = inner.num_steps
        self.device = inner.device
        self.chunks: list[torch.Tensor] = []
        self.states: list[torch.Tensor] = []
        self.tasks: list[object] = []  # the task= of every sample / velocity call

    def encode(self, images: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.inner.encode(images)

    def velocity(self, x_tau, tau, latents, state, *, task=None):  # type: ignore[no-untyped-def]
        self.tasks.append(task)
        return self.inner.velocity(x_tau, tau, latents, state)

    def sample(self, latents, state, noise, steps=None, *, task=None):  # type: ignore[no-untyped-def]
        self.tasks.append(task)
        chunk = self.inner.sample(latents, state, noise, steps)
        self.states.append(state[0].clone())
        self.chunks.append(chunk[0].clone())
        return chunk

    def to_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        return self.inner.to_policy_actions(chunk)

    def from_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        out = self.inner.from_policy_actions(chunk)
        self.chunks.append(out[0].clone())
        return out
