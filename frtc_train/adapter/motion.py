"""Physical features of the committed actions and their masked temporal self-attention."""

from __future__ import annotations

import torch
from torch import nn


def physical_features(actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``u_i = [a_i, sum_{j<=i} a_j, a_i - a_{i-1}, sum_{j<=i} |a_j|, i/d]`` for each step.

    ``actions [B, d_max, A]`` (scaled), ``mask [B, d_max]`` (first d True) ->
    ``[B, d_max, 4A + 1]``, zero on padded steps; ``a_0 - a_{-1}`` is taken as 0.
    """
    m = mask[..., None].to(actions.dtype)
    a = actions * m
    previous = torch.cat([a[:, :1], a[:, :-1]], dim=1)
    delay = mask.sum(1, keepdim=True).clamp(min=1).to(actions.dtype)  # [B, 1]
    step = torch.arange(1, a.shape[1] + 1, device=a.device, dtype=a.dtype)[None, :]
    progress = (step / delay)[..., None] * m
    feats = [a, a.cumsum(1) * m, (a - previous) * m, a.abs().cumsum(1) * m, progress]
    return torch.cat(feats, dim=-1)


class MotionEncoder(nn.Module):
    """``u [B, d_max, 4A+1], mask [B, d_max], d/d_max [B] -> c_motion [B, C_m]``."""

    def __init__(self, action_dim: int, d_max: int, width: int, layers: int, heads: int) -> None:
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(4 * action_dim + 1, width), nn.LayerNorm(width))
        self.step = nn.Parameter(torch.zeros(d_max, width))
        nn.init.normal_(self.step, std=0.02)
        layer = nn.TransformerEncoderLayer(
            width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True,
            norm_first=True, activation="gelu",
        )  # fmt: skip
        self.attend = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.pool = nn.Sequential(nn.LayerNorm(2 * width + 1), nn.Linear(2 * width + 1, width))

    def forward(self, u: torch.Tensor, mask: torch.Tensor, ratio: torch.Tensor) -> torch.Tensor:
        """Masked mean and last real step of the attended sequence, plus the delay ratio."""
        x = self.embed(u) + self.step[: u.shape[1]]
        x = self.attend(x, src_key_padding_mask=~mask)
        m = mask[..., None].to(x.dtype)
        mean = (x * m).sum(1) / m.sum(1).clamp(min=1.0)
        last = x[torch.arange(x.shape[0], device=x.device), mask.sum(1).clamp(min=1) - 1]
        return self.pool(torch.cat([mean, last, ratio[:, None]], dim=-1))
