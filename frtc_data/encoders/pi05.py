"""LeRobot pi0.5's image encoder: SigLIP vision tower + multi-modal projector.

``encode`` returns per camera what ``PaliGemmaWithExpertModel.embed_image`` gives the
prefix (``[B, 256, 2048]`` on a 16 x 16 grid for the real model; pi0.5 applies no further
scaling to image tokens). Frames go through pi0.5's own ``_preprocess_images`` (resize
with padding to ``image_resolution``, [0, 1] -> [-1, 1]).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from frtc_data.devices import checked_device
from frtc_data.encoders.base import register_encoder
from frtc_data.encoders.lerobot_cameras import camera_map, checked_rename_map
from frtc_data.encoders.lerobot_checkpoint import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    resolve_checkpoint_dir,
)
from frtc_data.encoders.lerobot_common import (
    adopt_trained_state_width,
    check_policy_features,
    drop_submodules,
    install_latent_slot,
    load_policy_config,
    real_cameras,
    reject_options,
    resolve_dtype,
    tiny_spec,
)
from frtc_data.encoders.lerobot_vision import LeRobotVisionEncoder
from frtc_data.errors import FrtcUserError, one_line

POLICY_TYPE = "pi05"
# what the encoder never runs (dropped by the registered builder to save memory)
NOT_VISION = [
    "model.paligemma_with_expert.paligemma.model.language_model",
    "model.paligemma_with_expert.paligemma.lm_head",
    "model.paligemma_with_expert.gemma_expert",
]


def load_pi05_config(
    checkpoint: Path | None, device: torch.device | str | None = None, dtype: str | None = None
) -> tuple[Path, Any]:
    """``(pretrained_model folder, PI05Config)`` of a checked local checkpoint."""
    import lerobot.policies.pi05.configuration_pi05  # noqa: F401 (registers the type)

    path = resolve_checkpoint_dir(checkpoint, POLICY_TYPE)
    compute_dtype = resolve_dtype(dtype)
    config = load_policy_config(path, checked_device(device))
    adopt_trained_state_width(config, path)
    check_policy_features(config, "pi0.5", state_padded=False)
    height, width = (int(side) for side in config.image_resolution)
    if height != width:
        raise FrtcUserError(
            f"{path / CONFIG_FILE} sets image_resolution {[height, width]}, but pi0.5's PaliGemma "
            "takes square images only (LeRobot cannot build this policy either): re-save the "
            "checkpoint with a square image_resolution such as [224, 224]"
        )
    config.dtype = "bfloat16" if compute_dtype == torch.bfloat16 else "float32"
    # compile_model=true (a training speed-up) compiles sample_actions / forward, which frtc never
    # calls, and sets torch's float32 matmul precision to "high" for the whole process (TF32 on
    # GPUs, under the adapter's training too): frtc builds the model uncompiled.
    config.compile_model = False
    return path, config


def load_pi05_weights(path: Path, config: Any) -> Any:
    """A frozen ``PI05Policy`` of ``config`` from ``path``, loaded strictly (every key must match).

    ``config.dtype == "bfloat16"`` builds it with pi0.5's own mixed precision (vision path,
    norms float32; the rest bfloat16).
    """
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy
    from safetensors.torch import load_file

    target = torch.device(config.device)
    spec = tiny_spec(path)
    if spec is None:
        policy = PI05Policy(config)  # LeRobot's own construction, nothing substituted
    else:  # a tiny test checkpoint: LeRobot's code at the sizes the folder records
        from frtc_data.testing.tiny_pi05 import pi05_construction

        with pi05_construction(spec):
            policy = PI05Policy(config)
    saved = load_file(str(path / WEIGHTS_FILE), device=str(target))
    fixed = policy._fix_pytorch_state_dict_keys(saved, config)
    state = {key if key.startswith("model.") else f"model.{key}": v for key, v in fixed.items()}
    try:
        missing, unexpected = policy.load_state_dict(state, strict=False)
    except RuntimeError as err:  # tensors of another shape than the config's
        reason = one_line(err, 300)
        raise FrtcUserError(
            f"checkpoint '{path}' does not match its pi0.5 config: {reason}"
        ) from err
    if missing or unexpected:
        raise FrtcUserError(
            f"checkpoint '{path}' does not match its pi0.5 config: {len(missing)} missing "
            f"keys (e.g. {missing[:2]}), {len(unexpected)} unexpected (e.g. {unexpected[:2]})"
        )
    policy.to(target).eval().requires_grad_(False)
    return policy


def load_pi05_policy(
    checkpoint: Path | None,
    device: torch.device | str | None = None,
    dtype: str | None = None,
) -> Any:
    """A frozen ``PI05Policy`` from a local folder (see :func:`load_pi05_weights`)."""
    path, config = load_pi05_config(checkpoint, device, dtype)
    return load_pi05_weights(path, config)


class Pi05Encoder(LeRobotVisionEncoder):
    """Frozen pi0.5 vision path of a loaded ``PI05Policy``: uint8 frames -> ``[B, T, D]``."""

    name = POLICY_TYPE
    label = "pi0.5"

    def __init__(
        self,
        policy: Any,
        checkpoint: Path,
        dtype: str | None = None,
        rename_map: dict[str, str] | None = None,
    ):
        super().__init__(policy, checkpoint, real_cameras(policy.config), dtype, rename_map)
        vision = policy.model.paligemma_with_expert.paligemma.config.vision_config
        side = vision.image_size // vision.patch_size
        self.grid = (side, side)
        self.dim = int(vision.projection_dim)
        # embed_image returns the dtype of its (float32) input images
        self.slot = install_latent_slot(policy.model.paligemma_with_expert, torch.float32)

    def _vision_config(self) -> dict[str, Any]:
        vision = self.policy.model.paligemma_with_expert.paligemma.config.vision_config
        return {
            "vision_config": vision.to_dict(),
            "image_resolution": list(self.policy.config.image_resolution),
        }

    def _prepare(self, images: torch.Tensor, camera: str) -> torch.Tensor:
        """pi0.5's ``_preprocess_images``: resize with padding, [0, 1] -> [-1, 1]."""
        prepared, _ = self.policy._preprocess_images({camera: images})
        return prepared[0]


@register_encoder(POLICY_TYPE)
def build_pi05_encoder(
    checkpoint: Path | None,
    device: torch.device | str = "cpu",
    dtype: str | None = None,
    rename_map: Any = None,
    **unknown: Any,
) -> Pi05Encoder:
    """The ``pi05`` encoder of a local LeRobot pi0.5 checkpoint folder.

    Loads on ``device`` (CPU by default; ``.to()`` moves it), then keeps only SigLIP and
    the projector. Options: ``dtype`` (float32 | bfloat16; the vision path stays float32),
    ``rename_map`` (dataset camera key -> checkpoint camera key, replacing the checkpoint's own
    map as LeRobot's ``--rename_map`` does; ``frtc_data.encoders.lerobot_cameras``).
    """
    reject_options("pi05 encoder", unknown, ["device", "dtype", "rename_map"])
    rename = None if rename_map is None else checked_rename_map(rename_map)
    path, config = load_pi05_config(checkpoint, device, dtype)
    camera_map(real_cameras(config), path, rename)  # a bad rename_map fails before the weights
    policy = load_pi05_weights(path, config)
    drop_submodules(policy, NOT_VISION)
    return Pi05Encoder(policy, path, dtype=dtype, rename_map=rename)
