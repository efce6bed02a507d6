"""LeRobot SmolVLA's image encoder: SmolVLM vision model + connector (pixel shuffle).

``encode`` returns per camera the tensor ``VLAFlowMatching.embed_prefix`` gets from
``embed_image`` (``[B, 64, 960]`` on an 8 x 8 grid for SmolVLM2-500M), *before* the prefix
multiplies it by ``sqrt(D)``. Frames go through SmolVLA's own ``prepare_images``
(resize with padding, [0, 1] -> [-1, 1]).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from frtc_data.cache.format import EncoderIdentity
from frtc_data.encoders.base import register_encoder
from frtc_data.encoders.lerobot_common import (
    LatentSlot,
    check_checkpoint_dir,
    drop_submodules,
    frames_to_images,
    install_latent_slot,
    load_policy_config,
    reject_options,
    resolve_device,
    resolve_dtype,
    weights_digest,
)
from frtc_data.errors import FrtcUserError, did_you_mean

POLICY_TYPE = "smolvla"
VLM_SUBDIR = "vlm"  # optional local copy of the VLM config/processor/tokenizer in a checkpoint
EMPTY_CAMERA = "empty_camera_"
# what the encoder never runs (dropped by the registered builder to save memory)
NOT_VISION = [
    "model.vlm_with_expert.vlm.model.text_model",
    "model.vlm_with_expert.vlm.lm_head",
    "model.vlm_with_expert.lm_expert",
]


def resolve_vlm(config: Any, checkpoint: Path, vlm: str | Path | None) -> str:
    """Where SmolVLA's VLM config, processor and tokenizer are read from (never the hub).

    ``vlm`` if given, else the checkpoint's ``vlm_model_name`` when that is a local folder,
    else ``<checkpoint>/vlm`` when present, else the name as saved (resolved from HF_HOME).
    """
    if vlm is not None:
        path = Path(vlm).expanduser()
        if not path.is_dir():
            raise FrtcUserError(f"VLM folder '{path}' does not exist: pass a local folder")
        return str(path.resolve())
    saved = str(config.vlm_model_name)
    if Path(saved).is_dir():
        return saved
    local = checkpoint / VLM_SUBDIR
    return str(local.resolve()) if local.is_dir() else saved


def load_smolvla_policy(
    checkpoint: Path | None,
    device: torch.device | str | None = None,
    dtype: str | None = None,
    vlm: str | Path | None = None,
) -> Any:
    """A frozen (eval, no-grad parameters) ``SmolVLAPolicy`` from a local folder.

    ``dtype="bfloat16"`` casts the VLM (vision + text model) as LeRobot does when it loads
    VLM weights; the action expert and projections stay float32.
    """
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    path = check_checkpoint_dir(checkpoint, POLICY_TYPE)
    target = resolve_device(device)
    config = load_policy_config(path, target)
    config.vlm_model_name = resolve_vlm(config, path, vlm)
    config.load_vlm_weights = False  # all weights come from the checkpoint's safetensors
    try:
        policy = SmolVLAPolicy.from_pretrained(path, config=config, strict=True)
    except OSError as err:
        raise FrtcUserError(
            f"SmolVLA's VLM '{config.vlm_model_name}' is not available offline ({err}); "
            "pass vlm=DIR (a folder with its config, processor and tokenizer)"
        ) from err
    except RuntimeError as err:
        reason = str(err).replace("\n", " ")[:300]
        raise FrtcUserError(f"checkpoint '{path}' does not match its config: {reason}") from err
    policy.model.vlm_with_expert.vlm.to(resolve_dtype(dtype))
    policy.eval().requires_grad_(False)
    return policy


def policy_cameras(config: Any) -> list[str]:
    """The policy's real camera keys in its own order (LeRobot's empty cameras excluded)."""
    return [key for key in config.image_features if EMPTY_CAMERA not in key]


class SmolVLAEncoder:
    """Frozen SmolVLA vision path of a loaded ``SmolVLAPolicy``: uint8 frames -> ``[B, T, D]``."""

    name = POLICY_TYPE

    def __init__(self, policy: Any, checkpoint: Path, dtype: str | None = None):
        self.policy = policy
        self.checkpoint = checkpoint
        self.dtype_name = dtype or "float32"
        vlm = policy.model.vlm_with_expert
        vision = vlm.config.vision_config
        side = vision.image_size // vision.patch_size // vlm.config.scale_factor
        self.grid: tuple[int, int] = (side, side)
        self.dim: int = int(vlm.config.text_config.hidden_size)
        self.cameras = policy_cameras(policy.config)
        connector_dtype = next(vlm.get_vlm_model().connector.parameters()).dtype
        self.slot: LatentSlot = install_latent_slot(vlm, connector_dtype)
        self._digest: str | None = None

    @property
    def device(self) -> torch.device:
        """Where the model's parameters live."""
        return next(self.policy.parameters()).device

    def identity(self) -> EncoderIdentity:
        """Name, vision config and the checkpoint weights' sha256."""
        if self._digest is None:
            self._digest = weights_digest(self.checkpoint)
        vlm = self.policy.model.vlm_with_expert
        config = {
            "policy_type": POLICY_TYPE,
            "vision_config": vlm.config.vision_config.to_dict(),
            "scale_factor": int(vlm.config.scale_factor),
            "resize_imgs_with_padding": list(self.policy.config.resize_imgs_with_padding),
            "dtype": self.dtype_name,
            "grid": list(self.grid),
            "dim": self.dim,
        }
        return EncoderIdentity(name=self.name, config=config, weights_sha256=self._digest)

    def check_camera(self, camera: str) -> None:
        """Raise a user error for a camera the policy does not know."""
        if camera not in self.cameras:
            raise FrtcUserError(
                f"camera '{camera}' is not an input of this SmolVLA checkpoint"
                f"{did_you_mean(camera, self.cameras)}; its cameras are {', '.join(self.cameras)}"
            )

    @torch.no_grad()
    def encode(self, frames: torch.Tensor, camera: str) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` -> float32 ``[B, T, D]`` (vision model + connector)."""
        self.check_camera(camera)
        images = frames_to_images(frames, self.device)
        prepared, _ = self.policy.prepare_images({camera: images})
        return self.slot.embed_image(prepared[0]).float()

    def to(self, device: torch.device | str) -> SmolVLAEncoder:
        """Move the model to ``device``; returns self."""
        self.policy.to(device)
        return self


@register_encoder(POLICY_TYPE)
def build_smolvla_encoder(
    checkpoint: Path | None,
    device: torch.device | str = "cpu",
    dtype: str | None = None,
    vlm: str | Path | None = None,
    **unknown: Any,
) -> SmolVLAEncoder:
    """The ``smolvla`` encoder of a local LeRobot SmolVLA checkpoint folder.

    Loads on ``device`` (CPU by default; ``.to()`` moves it), then keeps only the vision
    model and connector. Options: ``dtype`` (float32 | bfloat16), ``vlm`` (local VLM folder).
    """
    reject_options("smolvla encoder", unknown, ["device", "dtype", "vlm"])
    policy = load_smolvla_policy(checkpoint, device=device, dtype=dtype, vlm=vlm)
    drop_submodules(policy, NOT_VISION)
    assert checkpoint is not None  # checked by load_smolvla_policy
    return SmolVLAEncoder(policy, Path(checkpoint).expanduser(), dtype=dtype)
