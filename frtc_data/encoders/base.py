"""The frozen-encoder contract and its registry.

An encoder maps uint8 frames ``[B, H, W, 3]`` (RGB) of one camera to latents
``[B, T, D]`` on a row-major ``gh x gw`` grid (``T = gh * gw``): exactly the tensor the
policy consumes at the point where frtc swaps in a predicted latent.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.registry import LazyRegistry

if TYPE_CHECKING:  # torch is imported by the encoders themselves: every verb's --help lists
    import torch  # the encoder names, and importing torch there cost every verb 2-3 s


class FrozenEncoder(Protocol):
    """A frozen vision encoder (no gradients, eval mode)."""

    name: str
    grid: tuple[int, int]  # (gh, gw)
    dim: int  # D

    def identity(self) -> EncoderIdentity:
        """Name, JSON config and weights digest (recorded in cache manifests)."""
        ...

    def encode(self, frames: torch.Tensor, camera: str) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` frames of ``camera`` -> float32 latents ``[B, T, D]``."""
        ...

    def to(self, device: torch.device | str) -> FrozenEncoder:
        """Move to ``device``; returns self."""
        ...


EncoderBuilder = Callable[..., FrozenEncoder]
# modules that register encoders when imported (kept lazy: heavy backends import LeRobot)
ENCODERS: LazyRegistry[EncoderBuilder] = LazyRegistry(
    "encoder",
    {
        "pixels": "frtc_data.encoders.pixels",
        "demo": "frtc_data.encoders.demo",
        "smolvla": "frtc_data.encoders.smolvla",
        "pi05": "frtc_data.encoders.pi05",
    },
)


def register_encoder(name: str) -> Callable[[EncoderBuilder], EncoderBuilder]:
    """Decorator registering ``builder(checkpoint: Path | None, **options)`` under ``name``."""
    return ENCODERS.register(name)


def encoder_names() -> list[str]:
    """All known encoder names."""
    return ENCODERS.names()


def build_encoder(name: str, checkpoint: str | Path | None = None, **options: Any) -> FrozenEncoder:
    """Build the encoder registered as ``name`` (importing its module on first use)."""
    ckpt = Path(checkpoint) if checkpoint is not None else None
    return ENCODERS.get(name)(ckpt, **options)
