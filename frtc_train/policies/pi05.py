"""The ``pi05`` frozen policy: LeRobot 0.6.1 pi0.5 with a latent entry point.

Latents are what ``PaliGemmaWithExpertModel.embed_image`` returns (SigLIP + projector;
see :mod:`frtc_data.encoders.pi05`). pi0.5 has no state token: the checkpoint's
preprocessor normalises the raw state, discretises it into 256 bins and writes it into
the prompt (``"Task: ..., State: 149 119 ...;\\nAction: "``). Every call re-runs that
preprocessor, so a corrected state is re-tokenised. The state therefore carries no
gradient; latents do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from frtc_data.encoders.lerobot_cameras import camera_map, checked_rename_map, rename_override
from frtc_data.encoders.lerobot_checkpoint import check_tokenizer_dir, processor_setting
from frtc_data.encoders.lerobot_common import (
    TOKENIZER_STEP,
    load_processors,
    real_cameras,
    reject_options,
)
from frtc_data.encoders.pi05 import Pi05Encoder, load_pi05_config, load_pi05_weights
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import register_policy
from frtc_train.policies.lerobot_vla import TOKEN_MASK_KEY, TOKENS_KEY, LeRobotVLABackend

TOKENIZER_SUBDIR = "tokenizer"  # optional local copy of the prompt tokenizer in a checkpoint
TOKENIZER_FIX = (
    "pass tokenizer=DIR (a local copy of the prompt tokenizer, PaliGemma's for real checkpoints)"
)


class Pi05Backend(LeRobotVLABackend):
    """pi0.5 behind the ``FrozenPolicy`` protocol (see :class:`LeRobotVLABackend`)."""

    @property
    def num_steps(self) -> int:
        """The checkpoint's number of Euler steps."""
        return int(self.policy.config.num_inference_steps)

    def preprocess_state(self, state: torch.Tensor) -> torch.Tensor:
        """The state, detached: pi0.5 reads it as text (256-bin tokens in the prompt).

        LeRobot's pi0.5 preprocessor deep-copies the state and converts it to numpy to
        tokenise it, which a tensor that requires gradients (the adapter's corrected ``s_hat``
        under ``L_policy``) refuses. No gradient could flow through discretised tokens
        anyway, so ``velocity`` is differentiable in the latents only.
        """
        return state.detach().float()

    def blank_image(self) -> torch.Tensor:
        """pi0.5's empty camera: -1 everywhere at ``image_resolution``."""
        height, width = self.policy.config.image_resolution
        return -torch.ones(1, 3, height, width)

    def prefix(
        self, images: list[torch.Tensor], masks: list[torch.Tensor], batch: dict[str, Any]
    ) -> tuple[torch.Tensor, Any]:
        """``embed_prefix`` on supplied latents + the prompt, then the key/value prefill."""
        from lerobot.policies.common.vla_utils import make_att_2d_masks, prepare_attention_masks_4d

        model = self.policy.model
        with self.encoder.slot.supplying():
            embs, pad_masks, att_masks = model.embed_prefix(
                images, masks, batch[TOKENS_KEY], batch[TOKEN_MASK_KEY]
            )
        att_4d = prepare_attention_masks_4d(make_att_2d_masks(pad_masks, att_masks))
        position_ids = torch.cumsum(pad_masks, dim=1) - 1
        language_model = model.paligemma_with_expert.paligemma.model.language_model
        language_model.config._attn_implementation = "eager"  # as pi0.5's sample_actions
        _, cache = model.paligemma_with_expert.forward(
            attention_mask=att_4d,
            position_ids=position_ids,
            past_key_values=None,
            inputs_embeds=[embs, None],
            use_cache=True,
        )
        return pad_masks, cache


@register_policy("pi05")
def build_pi05_policy(
    checkpoint: Path,
    device: torch.device | str | None = None,
    dtype: str | None = None,
    tokenizer: str | Path | None = None,
    task: str = "",
    rename_map: Any = None,
    **unknown: Any,
) -> Pi05Backend:
    """Load a local pi0.5 checkpoint folder as a frozen policy.

    ``tokenizer``: local folder of the prompt tokenizer (PaliGemma's) when the one the
    checkpoint names is not in HF_HOME; ``task``: default instruction; ``rename_map``: dataset
    camera key -> checkpoint camera key, replacing the checkpoint's own map as LeRobot's
    ``--rename_map`` does (``frtc_data.encoders.lerobot_cameras``).
    """
    known = ["device", "dtype", "tokenizer", "task", "rename_map"]
    reject_options("pi05 policy", unknown, known)
    rename = None if rename_map is None else checked_rename_map(rename_map)
    path, config = load_pi05_config(checkpoint, device, dtype)
    camera_map(real_cameras(config), path, rename)  # a bad rename_map fails before the weights
    if config.use_relative_actions:
        raise FrtcUserError(
            "pi0.5 checkpoints with use_relative_actions=true are not supported by frtc yet: "
            "their action space depends on the state at inference time"
        )
    folder = prompt_tokenizer(path, tokenizer)
    overrides = {TOKENIZER_STEP: {"tokenizer_name": folder}} if folder else {}
    overrides.update(rename_override(path, rename))
    policy = load_pi05_weights(path, config)
    model_device = next(policy.parameters()).device
    pre, post = load_processors(config, path, model_device, overrides, hint=f"; {TOKENIZER_FIX}")
    encoder = Pi05Encoder(policy, path, dtype=dtype, rename_map=rename)
    return Pi05Backend(encoder, pre, post, task=task)


def prompt_tokenizer(checkpoint: Path, tokenizer: str | Path | None) -> str | None:
    """A local prompt-tokenizer folder to use instead of the one the preprocessor names.

    ``tokenizer`` if given; else ``<checkpoint>/tokenizer`` when the saved name is not a local
    folder (a moved checkpoint that carries its tokenizer); else None (the saved name, which
    transformers resolves from HF_HOME).
    """
    if tokenizer is not None:
        folder = Path(tokenizer).expanduser()
    else:
        saved = processor_setting(checkpoint, TOKENIZER_STEP, "tokenizer_name")
        bundled = checkpoint / TOKENIZER_SUBDIR
        if (saved and Path(str(saved)).is_dir()) or not bundled.is_dir():
            return None
        folder = bundled
    check_tokenizer_dir(folder, "prompt tokenizer", TOKENIZER_FIX)
    return str(folder.resolve())
