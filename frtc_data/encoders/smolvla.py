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

from frtc_data.devices import checked_device
from frtc_data.encoders.base import register_encoder
from frtc_data.encoders.lerobot_cameras import camera_map, checked_rename_map
from frtc_data.encoders.lerobot_checkpoint import check_tokenizer_dir, resolve_checkpoint_dir
from frtc_data.encoders.lerobot_common import (
    adopt_trained_state_width,
    check_policy_features,
    drop_submodules,
    install_latent_slot,
    load_policy_config,
    real_cameras,
    reject_options,
    resolve_dtype,
)
from frtc_data.encoders.lerobot_vision import LeRobotVisionEncoder
from frtc_data.errors import FrtcUserError, one_line

POLICY_TYPE = "smolvla"
VLM_SUBDIR = "vlm"  # optional local copy of the VLM config/processor/tokenizer in a checkpoint
VLM_FIX = (
    "pass vlm=DIR, a folder with SmolVLA's VLM config.json, processor and tokenizer (e.g. "
    "save_pretrained of the vlm_model_name the checkpoint names)"
)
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
    A local folder must hold a config and a tokenizer.
    """
    if vlm is not None:
        path = Path(vlm).expanduser()
    elif Path(str(config.vlm_model_name)).is_dir():
        path = Path(str(config.vlm_model_name))
    elif (checkpoint / VLM_SUBDIR).is_dir():
        path = checkpoint / VLM_SUBDIR
    else:
        return str(config.vlm_model_name)
    check_tokenizer_dir(path, "VLM", VLM_FIX)
    if not (path / "config.json").is_file():
        raise FrtcUserError(f"VLM folder '{path}' has no config.json: {VLM_FIX}")
    return str(path.resolve())


def latent_grid(config: Any, vlm_config: Any) -> tuple[int, int]:
    """``(gh, gw)``: the latent grid of an image at ``resize_imgs_with_padding`` (w, h).

    LeRobot feeds the vision model images at that size, not at the VLM's own ``image_size``
    (its position embeddings take any size); the connector's pixel shuffle then needs a
    square patch grid that ``scale_factor`` divides.
    """
    width, height = (int(side) for side in config.resize_imgs_with_padding)
    patch, scale = int(vlm_config.vision_config.patch_size), int(vlm_config.scale_factor)
    rows, cols = height // patch, width // patch
    if rows != cols or rows == 0 or rows % scale:
        raise FrtcUserError(
            f"SmolVLA's resize_imgs_with_padding {[width, height]} gives a {rows} x {cols} grid of "
            f"{patch}-pixel patches, but its VLM's connector (scale_factor {scale}) needs a square "
            f"grid whose side {scale} divides: LeRobot cannot run this checkpoint either; use a "
            f"square size that is a multiple of {patch * scale} pixels (the VLM's own image_size "
            f"is {vlm_config.vision_config.image_size})"
        )
    return rows // scale, cols // scale


def load_smolvla_config(
    checkpoint: Path | None, device: torch.device | str | None = None, vlm: str | Path | None = None
) -> tuple[Path, Any]:
    """``(pretrained_model folder, SmolVLAConfig)`` of a checked local checkpoint.

    The config reads its VLM from a local folder (:func:`resolve_vlm`) and loads no VLM
    weights of its own: every weight comes from the checkpoint's safetensors.
    """
    import lerobot.policies.smolvla.configuration_smolvla  # noqa: F401 (registers the type)

    path = resolve_checkpoint_dir(checkpoint, POLICY_TYPE)
    config = load_policy_config(path, checked_device(device))
    adopt_trained_state_width(config, path)
    check_policy_features(config, "SmolVLA", state_padded=True)
    config.vlm_model_name = resolve_vlm(config, path, vlm)
    config.load_vlm_weights = False
    return path, config


def load_smolvla_weights(path: Path, config: Any, dtype: str | None = None) -> Any:
    """A frozen (eval, no-grad parameters) ``SmolVLAPolicy`` of ``config`` from ``path``.

    ``dtype="bfloat16"`` casts the VLM (vision + text model) as LeRobot does when it loads
    VLM weights; the action expert and projections stay float32.
    """
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    compute_dtype = resolve_dtype(dtype)
    try:
        policy = SmolVLAPolicy.from_pretrained(path, config=config, strict=True)
    except (OSError, ValueError) as err:
        reason = one_line(err, 300)
        raise FrtcUserError(
            f"SmolVLA's VLM '{config.vlm_model_name}' is not available offline ({reason}); "
            f"{VLM_FIX}"
        ) from err
    except RuntimeError as err:
        if "state_dict" not in str(err):
            raise
        reason = one_line(err, 300)
        raise FrtcUserError(f"checkpoint '{path}' does not match its config: {reason}") from err
    policy.model.vlm_with_expert.vlm.to(compute_dtype)
    policy.eval().requires_grad_(False)
    return policy


def load_smolvla_policy(
    checkpoint: Path | None,
    device: torch.device | str | None = None,
    dtype: str | None = None,
    vlm: str | Path | None = None,
) -> Any:
    """A frozen ``SmolVLAPolicy`` from a local folder (see :func:`load_smolvla_weights`)."""
    path, config = load_smolvla_config(checkpoint, device, vlm)
    return load_smolvla_weights(path, config, dtype)


class SmolVLAEncoder(LeRobotVisionEncoder):
    """Frozen SmolVLA vision path of a loaded ``SmolVLAPolicy``: uint8 frames -> ``[B, T, D]``."""

    name = POLICY_TYPE
    label = "SmolVLA"

    def __init__(
        self,
        policy: Any,
        checkpoint: Path,
        dtype: str | None = None,
        rename_map: dict[str, str] | None = None,
    ):
        super().__init__(policy, checkpoint, real_cameras(policy.config), dtype, rename_map)
        vlm = policy.model.vlm_with_expert
        self.grid = latent_grid(policy.config, vlm.config)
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
    rename_map: Any = None,
    **unknown: Any,
) -> SmolVLAEncoder:
    """The ``smolvla`` encoder of a local LeRobot SmolVLA checkpoint folder.

    Loads on ``device`` (CPU by default; ``.to()`` moves it), then keeps only the vision
    model and connector. Options: ``dtype`` (float32 | bfloat16), ``vlm`` (local VLM folder),
    ``rename_map`` (dataset camera key -> checkpoint camera key, replacing the checkpoint's own
    map as LeRobot's ``--rename_map`` does; ``frtc_data.encoders.lerobot_cameras``).
    """
    reject_options("smolvla encoder", unknown, ["device", "dtype", "vlm", "rename_map"])
    resolve_dtype(dtype)  # a bad dtype is refused before anything loads
    rename = None if rename_map is None else checked_rename_map(rename_map)
    path, config = load_smolvla_config(checkpoint, device, vlm)
    camera_map(real_cameras(config), path, rename)  # a bad rename_map fails before the weights
    policy = load_smolvla_weights(path, config, dtype)
    drop_submodules(policy, NOT_VISION)
    return SmolVLAEncoder(policy, path, dtype=dtype, rename_map=rename)
