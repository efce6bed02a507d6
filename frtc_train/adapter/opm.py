"""Observation Prediction Module: motion-conditioned feature transport plus gated synthesis.

For one group of cameras sharing a grid (stacked along the batch):
``F = FiLM(LN(Linear(z_n)) + e_pos + e_cam | cond, e_cam)`` -> residual 3x3 convs ->
``(dp, alpha)``; ``z_trans = z + alpha * (W(z, p - dp) - z)``; ``(r, beta)`` from
``(F, z_trans - z, z[0])``; ``z_hat = z_trans + beta * r``. Heads start at zero
(``dp = 0``, ``r = 0``), so the untrained module returns ``z`` exactly.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from frtc_train.adapter.warp import warp


def position_features(grid: tuple[int, int], freqs: int, device: torch.device) -> torch.Tensor:
    """Fourier features of the row-major token coordinates (in [-1, 1]): ``[T, 4 * freqs]``."""
    gh, gw = grid
    ys = torch.linspace(-1.0, 1.0, gh, device=device) if gh > 1 else torch.zeros(1, device=device)
    xs = torch.linspace(-1.0, 1.0, gw, device=device) if gw > 1 else torch.zeros(1, device=device)
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    bands = math.pi * (2.0 ** torch.arange(freqs, device=device, dtype=torch.float32))
    angles = torch.cat([xx.reshape(-1, 1) * bands, yy.reshape(-1, 1) * bands], dim=-1)
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def _groups(channels: int) -> int:
    return 8 if channels % 8 == 0 else 1


class ConvBlock(nn.Module):
    """``x + Conv3x3(GELU(GroupNorm(x)))`` on ``[N, C, gh, gw]``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(_groups(channels), channels)
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv(nn.functional.gelu(self.norm(x)))


def _to_map(x: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """``[N, T, C] -> [N, C, gh, gw]``."""
    return x.transpose(1, 2).reshape(x.shape[0], x.shape[2], *grid)


def _to_tokens(x: torch.Tensor) -> torch.Tensor:
    """``[N, C, gh, gw] -> [N, T, C]``."""
    return x.flatten(2).transpose(1, 2)


class ObservationPrediction(nn.Module):
    """Predict execution-time latents of one camera group (see module doc)."""

    def __init__(
        self,
        dim: int,
        n_cameras: int,
        cond_dim: int,
        hidden: int,
        synth_dim: int,
        fuse_blocks: int,
        freqs: int = 8,
    ) -> None:
        super().__init__()
        self.freqs = freqs
        self.in_proj = nn.Sequential(nn.Linear(dim, hidden), nn.LayerNorm(hidden))
        self.pos = nn.Linear(4 * freqs, hidden)
        self.cam = nn.Embedding(n_cameras, hidden)
        self.cond = nn.Sequential(nn.Linear(cond_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden))
        self.film = nn.Linear(hidden, 2 * hidden)
        self.fuse = nn.Sequential(*[ConvBlock(hidden) for _ in range(fuse_blocks)])
        flow_out = nn.Conv2d(hidden // 2, 3, 1)
        self.flow_head = nn.Sequential(
            nn.Conv2d(hidden, hidden // 2, 3, padding=1), nn.GELU(), flow_out
        )
        self.diff_proj = nn.Linear(dim, synth_dim)
        self.init_proj = nn.Linear(dim, synth_dim)
        self.synth_conv = nn.Sequential(
            nn.Conv2d(hidden + 2 * synth_dim, hidden, 3, padding=1), nn.GELU()
        )
        self.synth_head = nn.Linear(hidden, dim + 1)
        for param in (*flow_out.parameters(), *self.synth_head.parameters()):
            nn.init.zeros_(param)

    def forward(
        self,
        z: torch.Tensor,
        z_n: torch.Tensor,
        z0_n: torch.Tensor,
        std: torch.Tensor,
        camera: torch.Tensor,
        cond: torch.Tensor,
        grid: tuple[int, int],
    ) -> dict[str, torch.Tensor]:
        """Stale ``z`` raw and normalised ``[N, T, D]``, initial ``z0_n [N, T, D]``, latent
        ``std [N, D]``, ``camera [N]`` ids, ``cond [N, cond_dim]`` (motion prior + state).

        Returns ``z_hat [N, T, D]`` (raw), ``alpha, beta [N, T]``, ``flow [N, T, 2]`` (tokens).
        """
        e_cam = self.cam(camera)  # [N, C]
        pos = self.pos(position_features(grid, self.freqs, z.device))  # [T, C]
        feat = self.in_proj(z_n) + pos[None] + e_cam[:, None]
        scale, shift = self.film(self.cond(cond) + e_cam).chunk(2, dim=-1)
        feat = feat * (1 + scale[:, None]) + shift[:, None]
        fmap = self.fuse(_to_map(feat, grid))
        head = _to_tokens(self.flow_head(fmap))  # [N, T, 3]
        flow, alpha = head[..., :2], torch.sigmoid(head[..., 2])
        z_trans = z + alpha[..., None] * (warp(z, flow, grid) - z)
        moved = (z_trans - z) / std[:, None]
        synth_in = torch.cat(
            [fmap, _to_map(self.diff_proj(moved), grid), _to_map(self.init_proj(z0_n), grid)], 1
        )
        out = self.synth_head(_to_tokens(self.synth_conv(synth_in)))  # [N, T, D + 1]
        r, beta = out[..., :-1], torch.sigmoid(out[..., -1])
        z_hat = z_trans + beta[..., None] * (r * std[:, None])
        return {"z_hat": z_hat, "alpha": alpha, "beta": beta, "flow": flow}
