"""``pixels``: the weight-free reference encoder (DESIGN.md, "Encoders").

A frame is resized with area interpolation to ``(gh * p, gw * p)`` pixels, values are
scaled to [0, 1] and the image is cut into ``p x p`` patches. Token ``t = gy * gw + gx``
(row-major grid) holds patch ``(gy, gx)``; inside a token, element
``(py * p + px) * 3 + c`` is channel ``c`` (R, G, B) of pixel ``(py, px)`` of the patch,
i.e. the patch flattened as a height x width x channel array. ``D = 3 * p * p``.

Area interpolation is :func:`torch.nn.functional.interpolate` with ``mode="area"``
(adaptive average pooling): each output pixel is the mean of the input pixels it covers,
exactly the block mean when the input size is a multiple of the output size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from frtc_data.encoders.base import register_encoder
from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.errors import FrtcUserError


class PixelsEncoder:
    """Area-resized RGB patches as latents ``[B, gh * gw, 3 * p * p]``."""

    name = "pixels"

    def __init__(self, grid: tuple[int, int] = (8, 8), patch: int = 4) -> None:
        gh, gw = int(grid[0]), int(grid[1])
        if gh < 1 or gw < 1 or int(patch) < 1:
            raise FrtcUserError(
                f"pixels encoder: grid {grid} and patch {patch} must be positive integers"
            )
        self.grid = (gh, gw)
        self.patch = int(patch)
        self.dim = 3 * self.patch * self.patch
        self.device = torch.device("cpu")

    def identity(self) -> EncoderIdentity:
        """Name and config; no weights (empty digest)."""
        return EncoderIdentity(
            name=self.name,
            config={"grid": list(self.grid), "patch": self.patch},
            weights_sha256="",
        )

    @torch.no_grad()
    def encode(self, frames: torch.Tensor, camera: str) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` -> float32 ``[B, gh * gw, 3 * p * p]`` in [0, 1]."""
        del camera  # the same transform for every camera
        check_frames(frames)
        gh, gw, p = self.grid[0], self.grid[1], self.patch
        images = frames.to(self.device).float().permute(0, 3, 1, 2)  # [B, 3, H, W]
        small = F.interpolate(images, size=(gh * p, gw * p), mode="area") / 255.0
        b = small.shape[0]
        # [B, 3, gh, p, gw, p] -> [B, gh, gw, p(y), p(x), 3] -> [B, T, p*p*3]
        patches = small.reshape(b, 3, gh, p, gw, p).permute(0, 2, 4, 3, 5, 1)
        return patches.reshape(b, gh * gw, self.dim).contiguous()

    def to(self, device: torch.device | str) -> PixelsEncoder:
        """Compute on ``device``."""
        self.device = torch.device(device)
        return self


def check_frames(frames: torch.Tensor) -> None:
    """Raise a clear error unless ``frames`` is uint8 ``[B, H, W, 3]``."""
    if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise FrtcUserError(
            f"encoder input must be uint8 [B, H, W, 3] RGB frames, got {frames.dtype} "
            f"{list(frames.shape)}"
        )


@register_encoder("pixels")
def build_pixels(checkpoint: Path | None = None, **options: Any) -> PixelsEncoder:
    """Builder: options ``grid`` (int or [gh, gw], default 8) and ``patch`` (default 4)."""
    if checkpoint is not None:
        raise FrtcUserError("the pixels encoder has no weights: drop --checkpoint")
    unknown = set(options) - {"grid", "patch"}
    if unknown:
        raise FrtcUserError(
            f"pixels encoder: unknown option(s) {', '.join(sorted(unknown))} "
            "(it takes grid=GH[,GW] and patch=P)"
        )
    grid = options.get("grid", 8)
    grid_pair = (grid, grid) if isinstance(grid, int) else tuple(grid)
    if len(grid_pair) != 2:
        raise FrtcUserError(f"pixels encoder: grid must be one or two integers, got {grid}")
    return PixelsEncoder(
        grid=(int(grid_pair[0]), int(grid_pair[1])), patch=int(options.get("patch", 4))
    )
