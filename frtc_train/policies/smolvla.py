"""The ``smolvla`` frozen policy: LeRobot 0.6.1 SmolVLA with a latent entry point.

Latents are what ``embed_image`` returns (vision model + connector, before the prefix's
``sqrt(D)`` scaling; see :mod:`frtc_data.encoders.smolvla`). The raw state goes through
the checkpoint's preprocessor (normalisation), SmolVLA's ``prepare_state`` (padding) and
its own state projection inside ``embed_prefix``; the instruction through its tokenizer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from frtc_data.encoders.lerobot_cameras import camera_map, checked_rename_map, rename_override
from frtc_data.encoders.lerobot_common import (
    load_processors,
    real_cameras,
    reject_options,
    resolve_dtype,
)
from frtc_data.encoders.smolvla import (
    VLM_FIX,
    SmolVLAEncoder,
    load_smolvla_config,
    load_smolvla_weights,
)
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import register_policy
from frtc_train.policies.lerobot_vla import TOKEN_MASK_KEY, TOKENS_KEY, LeRobotVLABackend


class SmolVLABackend(LeRobotVLABackend):
    """SmolVLA behind the ``FrozenPolicy`` protocol (see :class:`LeRobotVLABackend`)."""

    @property
    def num_steps(self) -> int:
        """The checkpoint's number of Euler steps."""
        return int(self.policy.config.num_steps)

    def blank_count(self) -> int:
        """LeRobot's SmolVLA pads at most ``empty_cameras`` of the cameras missing from the
        batch (its empty cameras are among them), so a camera training never fed adds none."""
        return int(self.policy.config.empty_cameras)

    def blank_image(self) -> torch.Tensor:
        """SmolVLA's empty camera: -1 everywhere at ``resize_imgs_with_padding`` (w, h)."""
        width, height = self.policy.config.resize_imgs_with_padding
        return -torch.ones(1, 3, height, width)

    def prefix(
        self, images: list[torch.Tensor], masks: list[torch.Tensor], batch: dict[str, Any]
    ) -> tuple[torch.Tensor, Any]:
        """``embed_prefix`` on supplied latents, then the VLM's key/value prefill."""
        from lerobot.policies.common.vla_utils import make_att_2d_masks

        model = self.policy.model
        state = self.policy.prepare_state(batch)
        with self.encoder.slot.supplying():
            embs, pad_masks, att_masks = model.embed_prefix(
                images, masks, batch[TOKENS_KEY], batch[TOKEN_MASK_KEY], state=state
            )
        att_2d = make_att_2d_masks(pad_masks, att_masks)
        position_ids = torch.cumsum(pad_masks, dim=1) - 1
        _, cache = model.vlm_with_expert.forward(
            attention_mask=att_2d,
            position_ids=position_ids,
            past_key_values=None,
            inputs_embeds=[embs, None],
            use_cache=self.policy.config.use_cache,
        )
        return pad_masks, cache


@register_policy("smolvla")
def build_smolvla_policy(
    checkpoint: Path,
    device: torch.device | str | None = None,
    dtype: str | None = None,
    vlm: str | Path | None = None,
    task: str = "",
    rename_map: Any = None,
    **unknown: Any,
) -> SmolVLABackend:
    """Load a local SmolVLA checkpoint folder as a frozen policy.

    ``vlm``: local folder with the VLM's config/processor/tokenizer when the checkpoint's
    ``vlm_model_name`` is a hub id; ``task``: default instruction; ``rename_map``: dataset
    camera key -> checkpoint camera key, replacing the checkpoint's own map as LeRobot's
    ``--rename_map`` does (``frtc_data.encoders.lerobot_cameras``).
    """
    reject_options("smolvla policy", unknown, ["device", "dtype", "vlm", "task", "rename_map"])
    resolve_dtype(dtype)  # a bad dtype is refused before anything loads
    rename = None if rename_map is None else checked_rename_map(rename_map)
    path, config = load_smolvla_config(checkpoint, device, vlm)
    camera_map(real_cameras(config), path, rename)  # a bad rename_map fails before the weights
    if config.adapt_to_pi_aloha:
        raise FrtcUserError(
            "SmolVLA checkpoints with adapt_to_pi_aloha=true are not supported by frtc: "
            "its Aloha action remapping has no raw-unit inverse here"
        )
    # LeRobot 0.6.1 samples without the prefix when use_cache=false (its expert then gets no
    # VLM keys and fails with an AttributeError); the key/value cache is the same computation
    # (training's joint prefix + suffix pass), so the frozen policy always uses it.
    config.use_cache = True
    policy = load_smolvla_weights(path, config, dtype)
    overrides = {"tokenizer_processor": {"tokenizer_name": config.vlm_model_name}}
    overrides.update(rename_override(path, rename))
    model_device = next(policy.parameters()).device
    pre, post = load_processors(config, path, model_device, overrides, hint=f"; {VLM_FIX}")
    encoder = SmolVLAEncoder(policy, path, dtype=dtype, rename_map=rename)
    return SmolVLABackend(encoder, pre, post, task=task)
