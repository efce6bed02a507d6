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

from frtc_data.encoders.base import register_encoder
from frtc_data.encoders.lerobot_common import (
    check_checkpoint_dir,
    drop_submodules,
    install_latent_slot,
    load_policy_config,
    reject_options,
    resolve_device,
    resolve_dtype,
)
from frtc_data.encoders.lerobot_vision import LeRobotVisionEncoder
from frtc_data.errors import FrtcUserError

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


class SmolVLAEncoder(LeRobotVisionEncoder):
    """Frozen SmolVLA vision path of a loaded ``SmolVLAPolicy``: uint8 frames -> ``[B, T, D]``."""

    name = POLICY_TYPE
    label = "SmolVLA"

    def __init__(self, policy: Any, checkpoint: Path, dtype: str | None = None):
        super().__init__(policy, checkpoint, policy_cameras(policy.config), dtype)
        vlm = policy.model.vlm_with_expert
        vision = vlm.config.vision_config
        side = vision.image_size // vision.patch_size // vlm.config.scale_factor
        self.grid = (side, side)
        self.dim = int(vlm.config.text_config.hidden_size)
        connector_dtype = next(vlm.get_vlm_model().connector.parameters()).dtype
        self.slot = install_latent_slot(vlm, connector_dtype)

    def _vision_config(self) -> dict[str, Any]:
        vlm = self.policy.model.vlm_with_expert
        return {
            "vision_config": vlm.config.vision_config.to_dict(),
            "scale_factor": int(vlm.config.scale_factor),
            "resize_imgs_with_padding": list(self.policy.config.resize_imgs_with_padding),
        }

    def _prepare(self, images: torch.Tensor, camera: str) -> torch.Tensor:
        """SmolVLA's ``prepare_images``: resize with padding, [0, 1] -> [-1, 1]."""
        prepared, _ = self.policy.prepare_images({camera: images})
        return prepared[0]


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
