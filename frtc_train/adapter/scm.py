"""State Correction Module: an MLP on ``(s~, d / d_max)`` predicting the residual ``s_delta``.

With ``context`` (``adapter.scm_context: true``) it also sees what the paper's module does not:
the stale state ``s[g]``, the roll-forward's displacement ``s~ (-) s[g]`` and the last command
increment ``a[h-1] - a[h-2]`` (with a flag, zero when ``d = 1``). A follower that lags its
commands (a leader-follower teleop rig, a soft position servo) ends the delay somewhere behind
``s~`` by an amount set by how fast it was commanded to move, which ``(s~, d)`` alone cannot
tell (docs/decisions.md, "State correction context").
"""

from __future__ import annotations

import itertools

import torch
from torch import nn


def context_width(state_dim: int, tangent_dim: int, action_dim: int) -> int:
    """Width of the optional context: ``s[g] [S], s~ (-) s[g] [S'], increment [A], flag [1]``."""
    return state_dim + tangent_dim + action_dim + 1


class StateCorrection(nn.Module):
    """``(s~ normalised [B, S], d / d_max [B][, context [B, X]]) -> residual [B, S']`` in
    residual-scale units.

    The last layer starts at zero, so the untrained module predicts no correction.
    """

    def __init__(
        self, state_dim: int, tangent_dim: int, hidden: int, layers: int = 3, context: int = 0
    ) -> None:
        super().__init__()
        self.context = int(context)
        widths = [state_dim + 1 + self.context] + [hidden] * max(layers - 1, 0)
        blocks: list[nn.Module] = []
        for a, b in itertools.pairwise(widths):
            blocks += [nn.Linear(a, b), nn.GELU()]
        self.body = nn.Sequential(*blocks)
        self.head = nn.Linear(widths[-1], tangent_dim)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(
        self, s_tilde: torch.Tensor, ratio: torch.Tensor, context: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``[B, S], [B][, [B, X]] -> [B, S']``."""
        parts = [s_tilde, ratio[:, None]]
        if self.context:
            if context is None:
                raise ValueError("this State Correction Module was built with a context input")
            parts.append(context)
        return self.head(self.body(torch.cat(parts, dim=-1)))
