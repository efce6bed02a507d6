"""State Correction Module: an MLP on ``(s~, d / d_max)`` predicting the residual ``s_delta``."""

from __future__ import annotations

import itertools

import torch
from torch import nn


class StateCorrection(nn.Module):
    """``(s~ normalised [B, S], d / d_max [B]) -> residual [B, S']`` in residual-scale units.

    The last layer starts at zero, so the untrained module predicts no correction.
    """

    def __init__(self, state_dim: int, tangent_dim: int, hidden: int, layers: int = 3) -> None:
        super().__init__()
        widths = [state_dim + 1] + [hidden] * max(layers - 1, 0)
        blocks: list[nn.Module] = []
        for a, b in itertools.pairwise(widths):
            blocks += [nn.Linear(a, b), nn.GELU()]
        self.body = nn.Sequential(*blocks)
        self.head = nn.Linear(widths[-1], tangent_dim)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, s_tilde: torch.Tensor, ratio: torch.Tensor) -> torch.Tensor:
        """``[B, S], [B] -> [B, S']``."""
        return self.head(self.body(torch.cat([s_tilde, ratio[:, None]], dim=-1)))
