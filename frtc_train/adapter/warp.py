"""Bilinear feature transport on a token grid: ``W(z, p - dp)``.

Written as four gathers (not ``grid_sample``) so that a zero flow returns ``z`` bit-exactly
and a flow is in token units. Coordinates outside the grid are clamped to its border.
"""

from __future__ import annotations

import torch


def _axis(pos: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lower index, upper index and weight of the upper one for positions on one axis."""
    pos = torch.nan_to_num(pos, nan=0.0).clamp(0.0, float(size - 1))  # a NaN flow: no crash
    low = pos.floor().clamp(max=max(size - 2, 0))
    frac = (pos - low) if size > 1 else torch.zeros_like(pos)
    low_i = low.long()
    return low_i, (low_i + 1).clamp(max=size - 1), frac


def warp(z: torch.Tensor, flow: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Sample ``z [N, T, C]`` at ``p - flow`` (``flow [N, T, 2]``: dx, dy in tokens): ``[N, T, C]``.

    Content at token ``p - flow`` moves to ``p``: a flow of (+1, 0) shifts the image right.
    """
    gh, gw = grid
    n, t, c = z.shape
    flow = flow.float()  # positions in float32 even under autocast
    ys, xs = torch.meshgrid(
        torch.arange(gh, device=z.device, dtype=flow.dtype),
        torch.arange(gw, device=z.device, dtype=flow.dtype),
        indexing="ij",
    )
    x0, x1, fx = _axis(xs.reshape(1, t) - flow[..., 0], gw)
    y0, y1, fy = _axis(ys.reshape(1, t) - flow[..., 1], gh)

    def take(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return torch.gather(z, 1, (y * gw + x)[..., None].expand(n, t, c))

    fx, fy = fx[..., None].to(z.dtype), fy[..., None].to(z.dtype)
    top = (1 - fx) * take(y0, x0) + fx * take(y0, x1)  # (1-f)a + fb: exact at f in {0, 1}
    bottom = (1 - fx) * take(y1, x0) + fx * take(y1, x1)
    return (1 - fy) * top + fy * bottom
