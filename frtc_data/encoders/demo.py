"""``demo``: the convolutional image encoder of frtc's built-in demo flow policy.

One small conv net per camera maps uint8 RGB frames ``[B, H, W, 3]`` to a token grid
``[B, gh * gw, D]`` (row-major): frames are scaled to [0, 1], normalised with the
config's mean/std, resized (bilinear, antialiased) to ``image_size``, passed through
stride-2 3x3 convs (GroupNorm + SiLU), average-pooled to the grid and projected to ``D``
by a 1x1 conv. The policy trains this module (:class:`DemoEncoderNet` is a plain
``nn.Module``); the cache and the frozen policy use it through :class:`DemoEncoder`.

Checkpoint folder (shared by an encoder-only folder and a demo policy folder)::

    config.json         {"kind": ..., "encoder": {<DemoEncoderConfig fields>}, ...}
    model.safetensors   encoder tensors under the prefix "encoder." (+ any policy tensors)

The weights digest (``weights_sha256``) hashes the encoder tensors only (sorted names,
dtype, shape, bytes), so it is the same for an encoder folder and a policy folder that
hold the same weights.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from frtc_data.encoders.base import register_encoder
from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.encoders.pixels import check_frames
from frtc_data.errors import FrtcUserError

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
CONFIG_KEY = "encoder"  # section of config.json holding the encoder config
PREFIX = "encoder."  # prefix of the encoder tensors in model.safetensors
KIND = "frtc-demo-encoder"


@dataclass
class DemoEncoderConfig:
    """Construction config of the demo encoder (stored in checkpoints and cache manifests)."""

    cameras: list[str]  # camera keys, one conv net each
    image_size: list[int] = field(default_factory=lambda: [96, 96])  # [H, W] after resizing
    grid: list[int] = field(default_factory=lambda: [8, 8])  # [gh, gw] token grid
    dim: int = 64  # latent width D
    widths: list[int] = field(default_factory=lambda: [32, 64, 128])  # stride-2 conv widths
    mean: list[float] = field(default_factory=lambda: [0.485, 0.456, 0.406])  # RGB
    std: list[float] = field(default_factory=lambda: [0.229, 0.224, 0.225])  # RGB

    def __post_init__(self) -> None:
        if not self.cameras:
            raise FrtcUserError("demo encoder config: 'cameras' must name at least one camera")
        if len(set(self.cameras)) != len(self.cameras):
            raise FrtcUserError(f"demo encoder config: duplicate cameras in {self.cameras}")
        if (
            len(self.image_size) != 2
            or len(self.grid) != 2
            or min(*self.grid, *self.image_size) < 1
        ):
            raise FrtcUserError(
                f"demo encoder config: image_size {self.image_size} and grid {self.grid} must be "
                "two positive integers each"
            )
        if not self.widths or any(w % 8 for w in self.widths) or self.dim < 1:
            raise FrtcUserError(
                f"demo encoder config: widths {self.widths} must be multiples of 8 and dim "
                f"{self.dim} positive"
            )

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DemoEncoderConfig:
        """Build from a JSON dict, naming unknown keys."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise FrtcUserError(
                f"demo encoder config: unknown key(s) {', '.join(sorted(unknown))} "
                f"(known: {', '.join(sorted(known))})"
            )
        return cls(**data)


def _module_name(camera: str) -> str:
    """``nn.ModuleDict`` key of a camera (dots are not allowed there)."""
    return camera.replace(".", "_")


class _CameraNet(nn.Module):
    """Conv stack of one camera: ``[B, 3, H, W]`` normalised -> ``[B, D, gh, gw]``."""

    def __init__(self, config: DemoEncoderConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width_in = 3
        for width in config.widths:
            layers += [
                nn.Conv2d(width_in, width, 3, stride=2, padding=1),
                nn.GroupNorm(8, width),
                nn.SiLU(),
            ]
            width_in = width
        self.body = nn.Sequential(*layers)
        self.grid = (int(config.grid[0]), int(config.grid[1]))
        self.head = nn.Conv2d(width_in, config.dim, 1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``[B, 3, H, W]`` -> ``[B, D, gh, gw]``."""
        features = self.body(images)
        if tuple(features.shape[-2:]) != self.grid:  # pooling to the size it has is the identity
            features = F.adaptive_avg_pool2d(features, self.grid)
        return self.head(features)


class DemoEncoderNet(nn.Module):
    """Trainable per-camera conv encoders: uint8 ``[B, H, W, 3]`` -> ``[B, T, D]``."""

    mean: torch.Tensor  # [1, 3, 1, 1] buffer
    std: torch.Tensor  # [1, 3, 1, 1] buffer

    def __init__(self, config: DemoEncoderConfig) -> None:
        super().__init__()
        self.config = config
        names = [_module_name(c) for c in config.cameras]
        if len(set(names)) != len(names):
            raise FrtcUserError(f"demo encoder: camera keys {config.cameras} collide")
        self.nets = nn.ModuleDict({_module_name(c): _CameraNet(config) for c in config.cameras})
        self.register_buffer("mean", torch.tensor(config.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(config.std).view(1, 3, 1, 1), persistent=False)

    @property
    def grid(self) -> tuple[int, int]:
        """Token grid (gh, gw)."""
        return int(self.config.grid[0]), int(self.config.grid[1])

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` -> normalised float ``[B, 3, h, w]`` at ``image_size``."""
        check_frames(frames)
        images = frames.to(self.mean.device).permute(0, 3, 1, 2).float() / 255.0
        size = (int(self.config.image_size[0]), int(self.config.image_size[1]))
        if tuple(images.shape[-2:]) != size:
            images = F.interpolate(images, size=size, mode="bilinear", antialias=True)
        # contiguous NCHW: the permuted (channels-last) layout sends GroupNorm and the convs
        # down slow CPU kernels (about 25 % of a training step)
        return ((images - self.mean) / self.std).contiguous()

    def forward(self, frames: torch.Tensor, camera: str) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` of ``camera`` -> float32 latents ``[B, gh * gw, D]``."""
        name = _module_name(camera)
        if name not in self.nets:
            raise FrtcUserError(
                f"the demo encoder has no net for camera '{camera}' "
                f"(it was built for: {', '.join(self.config.cameras)})"
            )
        grid_features = self.nets[name](self.preprocess(frames))  # [B, D, gh, gw]
        return grid_features.flatten(2).transpose(1, 2).contiguous()

    def prefixed_state_dict(self) -> dict[str, torch.Tensor]:
        """Encoder tensors named ``encoder.<param>`` (how checkpoints store them)."""
        return {PREFIX + k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}

    def weights_sha256(self) -> str:
        """Digest of the encoder tensors (sorted names, dtype, shape, raw bytes)."""
        digest = hashlib.sha256()
        for key, tensor in sorted(self.prefixed_state_dict().items()):
            digest.update(f"{key}|{tensor.dtype}|{list(tensor.shape)}|".encode())
            digest.update(tensor.detach().cpu().view(torch.uint8).numpy().tobytes())
        return digest.hexdigest()


def save_demo_encoder(net: DemoEncoderNet, folder: str | Path) -> Path:
    """Write an encoder-only checkpoint folder (``config.json`` + ``model.safetensors``)."""
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    save_file(net.prefixed_state_dict(), str(root / WEIGHTS_FILE))
    config = {"kind": KIND, CONFIG_KEY: asdict(net.config)}
    (root / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
    return root


def load_demo_encoder(folder: str | Path) -> DemoEncoderNet:
    """Load the encoder from an encoder folder or a demo policy folder (same layout), or the
    run folder of a demo policy's training (its ``model/`` export)."""
    root = Path(folder)
    export = root / "model"
    if not (root / CONFIG_FILE).is_file() and (export / CONFIG_FILE).is_file():
        root = export  # frtc-train's run folder: the export inside it
    config_path, weights_path = root / CONFIG_FILE, root / WEIGHTS_FILE
    if not root.is_dir() or not config_path.is_file() or not weights_path.is_file():
        raise FrtcUserError(
            f"{root} is not a demo encoder or demo policy checkpoint (expected {CONFIG_FILE} and "
            f"{WEIGHTS_FILE} in it): pass the folder written by the demo policy training"
        )
    try:
        section = json.loads(config_path.read_text()).get(CONFIG_KEY)
    except (json.JSONDecodeError, AttributeError) as err:
        raise FrtcUserError(f"{config_path} is not valid JSON config ({err})") from err
    if not isinstance(section, dict):
        raise FrtcUserError(
            f"{config_path} has no '{CONFIG_KEY}' section: it is not a demo encoder or demo "
            "policy checkpoint"
        )
    net = DemoEncoderNet(DemoEncoderConfig.from_json(section))
    try:
        tensors = load_file(str(weights_path))
    except (SafetensorError, OSError) as err:
        raise FrtcUserError(
            f"{weights_path} cannot be read ({err}): the checkpoint is corrupt"
        ) from err
    own = {k[len(PREFIX) :]: v for k, v in tensors.items() if k.startswith(PREFIX)}
    missing = sorted(set(net.state_dict()) - set(own))
    if missing:
        raise FrtcUserError(
            f"{weights_path} lacks demo encoder weights (e.g. '{PREFIX}{missing[0]}'): it does not "
            "match its config.json"
        )
    try:
        net.load_state_dict(own, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[-1].strip()
        raise FrtcUserError(f"{weights_path} does not match its config.json: {first}") from err
    return net


class DemoEncoder:
    """The frozen view of a :class:`DemoEncoderNet` (eval mode, no gradients).

    It runs the net's own forward, so the latents (hence caches) are bit-identical to what the
    policy computes (tested). Contiguous NCHW throughout: channels-last weights were a few
    percent faster on permuted frames but 35 % slower once the net makes its input contiguous
    (decision 51).
    """

    name = "demo"

    def __init__(self, net: DemoEncoderNet) -> None:
        self._sha256 = net.weights_sha256()
        self.net = net.eval().requires_grad_(False)
        self.grid = net.grid
        self.dim = int(net.config.dim)

    def identity(self) -> EncoderIdentity:
        """Name, config and digest of the weights."""
        return EncoderIdentity(
            name=self.name, config=asdict(self.net.config), weights_sha256=self._sha256
        )

    @torch.no_grad()
    def encode(self, frames: torch.Tensor, camera: str) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` -> float32 ``[B, gh * gw, D]``."""
        return self.net(frames, camera).float()

    def to(self, device: torch.device | str) -> DemoEncoder:
        """Move the weights to ``device``."""
        self.net.to(device)
        return self


@register_encoder("demo")
def build_demo(checkpoint: Path | None = None, **options: Any) -> DemoEncoder:
    """Builder: ``checkpoint`` is a demo encoder or demo policy folder (required)."""
    if options:
        raise FrtcUserError(
            f"the demo encoder takes no options (got {', '.join(sorted(options))}): its config "
            "comes from the checkpoint"
        )
    if checkpoint is None:
        raise FrtcUserError(
            "the demo encoder needs --checkpoint DIR (a demo policy or demo encoder folder)"
        )
    return DemoEncoder(load_demo_encoder(checkpoint))
