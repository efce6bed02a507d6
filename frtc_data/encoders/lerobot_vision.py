"""What the SmolVLA and pi0.5 encoders share: a frozen LeRobot policy's vision path.

A subclass sets ``name``, ``label`` and the grid/width in ``__init__``, and implements
``_prepare`` (the policy's own image preprocessing) and ``_vision_config`` (what the cache
manifest records about the vision path).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import torch

from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.encoders.lerobot_cameras import camera_map
from frtc_data.encoders.lerobot_checkpoint import preprocessor_step
from frtc_data.encoders.lerobot_common import (
    STATE_KEY,
    LatentSlot,
    dtype_name,
    frames_to_images,
    weights_digest,
)
from frtc_data.errors import FrtcUserError, did_you_mean

NORMALIZER_STEP = "normalizer_processor"  # LeRobot's registry name of the normaliser step


def image_normalizer(checkpoint: Path) -> Any | None:
    """The checkpoint preprocessor's normaliser when it normalises camera images (a ``VISUAL``
    mode other than ``IDENTITY``), built as LeRobot's pipeline loads it; None otherwise.

    LeRobot normalises images in the preprocessor, before the policy's own image preparation;
    frtc's encoders read frames without the preprocessor, so they apply this step themselves.
    """
    from lerobot.processor import NormalizerProcessorStep
    from safetensors.torch import load_file

    step = preprocessor_step(checkpoint, NORMALIZER_STEP)
    config = dict((step or {}).get("config") or {})
    if str((config.get("norm_map") or {}).get("VISUAL", "IDENTITY")) == "IDENTITY":
        return None
    assert step is not None
    normalizer = NormalizerProcessorStep(**config)
    if step.get("state_file"):
        normalizer.load_state_dict(load_file(str(checkpoint / step["state_file"])))
    return normalizer


class LeRobotVisionEncoder(ABC):
    """Frozen vision path of a loaded LeRobot policy: uint8 frames -> ``[B, T, D]``."""

    name: str
    label: str  # how users know the policy, for messages ("SmolVLA", "pi0.5")
    grid: tuple[int, int]
    dim: int
    slot: LatentSlot

    def __init__(
        self,
        policy: Any,
        checkpoint: Path,
        cameras: list[str],
        dtype: str | None,
        rename_map: dict[str, str] | None = None,
    ):
        """``cameras``: the policy's real camera keys in its order; :attr:`cameras` becomes the
        names frtc gives them (the dataset's, through the checkpoint's rename map or the
        deployment ``rename_map`` that replaces it) of those it feeds
        (``frtc_data.encoders.lerobot_cameras``)."""
        self.policy = policy
        self.checkpoint = checkpoint
        self.camera_map = camera_map(cameras, checkpoint, rename_map)
        self.cameras = self.camera_map.names
        self.dtype_name = dtype_name(dtype)
        self.normalizer = image_normalizer(checkpoint)
        self._digest: str | None = None

    @property
    def device(self) -> torch.device:
        """Where the model's parameters live."""
        return next(self.policy.parameters()).device

    @property
    def state_width(self) -> int | None:
        """``S``: the state width the policy reads (its trained width), None without a state."""
        feature = self.policy.config.input_features.get(STATE_KEY)
        return int(feature.shape[0]) if feature is not None and feature.shape else None

    @abstractmethod
    def _vision_config(self) -> dict[str, Any]:
        """What the cache manifest records about the vision path."""

    @abstractmethod
    def _prepare(self, images: torch.Tensor, camera: str) -> torch.Tensor:
        """float ``[B, 3, H, W]`` in [0, 1] -> the policy's preprocessed image tensor."""

    def identity(self) -> EncoderIdentity:
        """Name, vision config and the checkpoint weights' sha256."""
        if self._digest is None:
            self._digest = weights_digest(self.checkpoint)
        config = {
            "policy_type": self.name,
            **self._vision_config(),
            "dtype": self.dtype_name,
            "grid": list(self.grid),
            "dim": self.dim,
            **self.camera_map.identity(),
        }
        if self.normalizer is not None:  # recorded only where images are normalised
            from lerobot.configs import FeatureType

            mode = self.normalizer.norm_map[FeatureType.VISUAL]
            config["image_normalization"] = str(mode.value)
        return EncoderIdentity(name=self.name, config=config, weights_sha256=self._digest)

    def check_camera(self, camera: str) -> None:
        """Raise a user error for a camera the policy does not know."""
        if camera not in self.cameras:
            names = " ".join(self.cameras)
            mapped = self.camera_map
            if camera in mapped.unfed:
                raise FrtcUserError(
                    f"camera '{camera}' of this {self.label} checkpoint was never fed in its "
                    "training (its statistics hold no such camera; LeRobot filled it as a "
                    f"missing camera), so frtc does not feed it either: encode its cameras "
                    f"{', '.join(self.cameras)} (cache-latents --cameras {names})"
                )
            if camera in mapped.policy_keys:
                source = "the rename_map option" if mapped.given else "its preprocessor's map"
                raise FrtcUserError(
                    f"this {self.label} checkpoint reads its camera '{camera}' from the dataset's "
                    f"'{mapped.names[mapped.policy_keys.index(camera)]}' ({source}): give the "
                    f"dataset's name (cache-latents --cameras {names})"
                )
            raise FrtcUserError(
                f"camera '{camera}' is not an input of this {self.label} checkpoint"
                f"{did_you_mean(camera, self.cameras)}; its cameras are {', '.join(self.cameras)}: "
                f"encode only those (cache-latents --cameras {names}), or use a checkpoint "
                "trained on this camera"
            )

    @torch.no_grad()
    def encode(self, frames: torch.Tensor, camera: str) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` -> float32 ``[B, T, D]``."""
        self.check_camera(camera)
        key = self.camera_map.policy_key(camera)
        images = self._normalize(frames_to_images(frames, self.device), key)
        prepared = self._prepare(images, key)
        return self.slot.embed_image(prepared).float()

    def _normalize(self, images: torch.Tensor, key: str) -> torch.Tensor:
        """float ``[B, 3, H, W]`` in [0, 1] of policy camera ``key`` -> what the checkpoint's
        preprocessor hands the policy (normalised where its normaliser holds statistics for
        ``key``, LeRobot's own step; unchanged otherwise)."""
        if self.normalizer is None:
            return images
        from lerobot.lerobot_types import TransitionKey

        observation = {TransitionKey.OBSERVATION: {key: images}}
        return self.normalizer(observation)[TransitionKey.OBSERVATION][key]

    def to(self, device: torch.device | str) -> LeRobotVisionEncoder:
        """Move the model to ``device``; returns self."""
        self.policy.to(device)
        return self
