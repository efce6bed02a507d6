"""The tiny-model construction hook of LeRobot pi0.5 (tests and demos only).

LeRobot 0.6.1's pi0.5 hard-codes the Gemma widths, the 257152-token vocabulary and the
SigLIP sizes, so a small random pi0.5 cannot be built from its config alone. Inside
:func:`pi05_construction` the config getter and the two model constructors of LeRobot's
``modeling_pi05`` module are substituted (and restored on exit) so that the same LeRobot
code builds the model at a tiny checkpoint's recorded sizes
(:data:`frtc_data.encoders.lerobot_common.TINY_SPEC_FILE`). The production loader
(:func:`frtc_data.encoders.pi05.load_pi05_policy`) imports this module only for a folder
that carries that file; a real checkpoint is built by LeRobot's code untouched.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


@contextmanager
def pi05_construction(spec: dict[str, Any] | None) -> Iterator[None]:
    """Build LeRobot pi0.5 models at ``spec``'s sizes inside this block (no-op for ``None``)."""
    if spec is None:
        yield
        return
    from lerobot.policies.pi05 import modeling_pi05 as mod

    saved = (
        mod.get_gemma_config,
        mod.PaliGemmaForConditionalGenerationWithPiGemma,
        mod.PiGemmaForCausalLM,
    )
    vlm_cls, expert_cls = saved[1], saved[2]
    vocab, vision = int(spec["vocab_size"]), spec["vision"]

    def gemma_config(variant: str) -> Any:
        return mod.GemmaConfig(**spec["gemma"][variant])

    def build_vlm(config: Any) -> Any:
        config.text_config.vocab_size = vocab
        config._vocab_size = vocab
        config.image_token_index = vocab - 1
        for key, value in vision.items():
            setattr(config.vision_config, key, value)
        config.vision_config.projection_dim = config.text_config.hidden_size
        config.projection_dim = config.text_config.hidden_size
        return vlm_cls(config=config)

    def build_expert(config: Any) -> Any:
        config.vocab_size = vocab
        return expert_cls(config=config)

    mod.get_gemma_config = gemma_config
    mod.PaliGemmaForConditionalGenerationWithPiGemma = build_vlm
    mod.PiGemmaForCausalLM = build_expert
    try:
        yield
    finally:
        (
            mod.get_gemma_config,
            mod.PaliGemmaForConditionalGenerationWithPiGemma,
            mod.PiGemmaForCausalLM,
        ) = saved
