"""Tiny, randomly initialised LeRobot SmolVLA / pi0.5 checkpoints, built offline.

They exercise the real LeRobot code (models, processors, ``from_pretrained``) in
milliseconds on a CPU. Each builder writes a complete ``pretrained_model`` folder:

SmolVLA: ``config.json`` whose ``vlm_model_name`` is ``<folder>/vlm`` (a tiny
``SmolVLMConfig``: Llama text model, SmolVLM vision model with ``image_size`` equal to
``resize_imgs_with_padding``, processor and byte-level tokenizer), weights, processors.

pi0.5: weights, processors whose prompt tokenizer is ``<folder>/tokenizer`` (byte level),
and ``frtc_tiny_model.json`` with the Gemma / SigLIP sizes that LeRobot hard-codes for
the real model (read back by :func:`frtc_data.testing.tiny_pi05.pi05_construction`).

Weights are LeRobot's initialisation plus Gaussian noise (std ``jitter``) so that no
zero-initialised gate hides a path from a test.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from frtc_data.encoders.lerobot_common import TINY_SPEC_FILE
from frtc_data.testing.tiny_pi05 import pi05_construction

STATE_KEY = "observation.state"
ACTION_KEY = "action"
DEFAULT_CAMERAS = ("observation.images.front", "observation.images.wrist")
SMOLVLM_SPECIALS = {
    "fake_image_token": "<fake_token_around_image>",
    "image_token": "<image>",
    "global_image_token": "<global-img>",
    "end_of_utterance_token": "<end_of_utterance>",
    "video_token": "<video>",
}
IMAGE_SIZE = 32  # square model input of both tiny vision towers


def byte_tokenizer(specials: Sequence[str], **named: str) -> Any:
    """A byte-level BPE tokenizer without merges (never yields an unknown token).

    ``specials`` come first (id 0 is the pad token); ``named`` become named special tokens
    (``pad_token``, ``eos_token``, or transformers' ``extra_special_tokens``).
    """
    from tokenizers import Tokenizer, decoders, models
    from tokenizers.pre_tokenizers import ByteLevel
    from transformers import PreTrainedTokenizerFast

    vocab = {token: i for i, token in enumerate(specials)}
    for char in sorted(ByteLevel.alphabet()):
        vocab[char] = len(vocab)
    core = Tokenizer(models.BPE(vocab=vocab, merges=[]))
    core.pre_tokenizer = ByteLevel(add_prefix_space=False)
    core.decoder = decoders.ByteLevel()
    base = {k: named.pop(k) for k in ("pad_token", "eos_token", "bos_token") if k in named}
    extra = {"extra_special_tokens": named} if named else {}
    return PreTrainedTokenizerFast(tokenizer_object=core, **base, **extra)


def random_stats(state_dim: int, action_dim: int, seed: int) -> dict[str, dict[str, torch.Tensor]]:
    """Dataset statistics for every LeRobot normalisation mode (mean/std, min/max, q01/q99)."""
    gen = torch.Generator().manual_seed(seed)
    stats = {}
    for key, dim in ((STATE_KEY, state_dim), (ACTION_KEY, action_dim)):
        centre = torch.randn(dim, generator=gen)
        spread = torch.rand(dim, generator=gen) + 0.5
        stats[key] = {
            "mean": centre,
            "std": spread,
            "min": centre - 2 * spread,
            "max": centre + 2 * spread,
            "q01": centre - 1.5 * spread,
            "q99": centre + 1.5 * spread,
        }
    return stats


def features(cameras: Sequence[str], image_shape: tuple[int, int, int], s: int, a: int) -> dict:
    """LeRobot ``input_features`` / ``output_features`` for the tiny policies."""
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {STATE_KEY: PolicyFeature(FeatureType.STATE, (s,))}
    inputs.update({cam: PolicyFeature(FeatureType.VISUAL, image_shape) for cam in cameras})
    return {
        "input_features": inputs,
        "output_features": {ACTION_KEY: PolicyFeature(FeatureType.ACTION, (a,))},
    }


def jitter_(module: torch.nn.Module, std: float, seed: int) -> None:
    """Add Gaussian noise to every parameter in place (deterministic in ``seed``)."""
    if std == 0:
        return
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in module.parameters():
            noise = torch.randn(param.shape, generator=gen) * std
            param.add_(noise.to(param.dtype))


def fine_tune_stats(
    stats: dict[str, dict[str, torch.Tensor]], dataset_cameras: Sequence[str]
) -> dict[str, dict[str, torch.Tensor]]:
    """``stats`` plus image statistics under the training dataset's own camera keys, as a
    LeRobot fine-tune's normaliser keeps them (``dataset.meta.stats``, not renamed)."""
    image = {
        "mean": torch.full((3, 1, 1), 0.45), "std": torch.full((3, 1, 1), 0.25),
        "min": torch.zeros(3, 1, 1), "max": torch.ones(3, 1, 1),
        "q01": torch.full((3, 1, 1), 0.02), "q99": torch.full((3, 1, 1), 0.98),
    }  # fmt: skip
    return {**stats, **{camera: dict(image) for camera in dataset_cameras}}


def set_rename_map(pre: Any, rename_map: dict[str, str] | None) -> None:
    """Give ``pre``'s rename step ``rename_map`` (dataset key -> policy key), as
    ``lerobot-train --rename_map`` saves it with a fine-tune."""
    from lerobot.processor import RenameObservationsProcessorStep

    for step in pre.steps:
        if isinstance(step, RenameObservationsProcessorStep) and rename_map:
            step.rename_map = dict(rename_map)


def save_checkpoint(policy: Any, pre: Any, post: Any, folder: Path) -> Path:
    """Write a LeRobot ``pretrained_model`` folder (policy + both processors)."""
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


# SmolVLM sizes: "tiny" for tests; "smolvlm2-500m" has SmolVLM2-500M's shapes (random
# weights, ~0.4 B parameters) for benchmarks: 512 px input, latents 64 x 960.
SMOLVLM_SHAPES: dict[str, dict[str, Any]] = {
    "tiny": {
        "text": {
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 2,
            "num_attention_heads": 4,
            "num_key_value_heads": 2,
            "head_dim": 8,
        },
        "vision": {
            "hidden_size": 16,
            "intermediate_size": 32,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "image_size": IMAGE_SIZE,
            "patch_size": 4,
        },
        "scale_factor": 2,
    },
    "smolvlm2-500m": {
        "text": {
            "hidden_size": 960,
            "intermediate_size": 2560,
            "num_hidden_layers": 16,
            "num_attention_heads": 15,
            "num_key_value_heads": 5,
            "head_dim": 64,
        },
        "vision": {
            "hidden_size": 768,
            "intermediate_size": 3072,
            "num_hidden_layers": 12,
            "num_attention_heads": 12,
            "image_size": 512,
            "patch_size": 16,
        },
        "scale_factor": 4,
    },
}


def write_tiny_smolvlm(folder: Path, shape: str = "tiny", text_layers: int | None = None) -> int:
    """A SmolVLM config, processor and tokenizer of ``shape`` in ``folder``; returns its
    input image size. ``text_layers`` overrides the shape's text depth (benchmarks)."""
    from transformers import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor
    from transformers.models.smolvlm.video_processing_smolvlm import SmolVLMVideoProcessor

    sizes = SMOLVLM_SHAPES[shape]
    if text_layers is not None:
        sizes = {**sizes, "text": {**sizes["text"], "num_hidden_layers": int(text_layers)}}
    specials = ["<pad>", "<|endoftext|>", *SMOLVLM_SPECIALS.values()]
    tokenizer = byte_tokenizer(
        specials, pad_token="<pad>", eos_token="<|endoftext|>", **SMOLVLM_SPECIALS
    )
    text = {
        "model_type": "llama",
        **sizes["text"],
        "vocab_size": len(tokenizer),
        "pad_token_id": 0,
        "max_position_embeddings": 2048,
    }
    vision, scale = sizes["vision"], sizes["scale_factor"]
    image_token = tokenizer.convert_tokens_to_ids(SMOLVLM_SPECIALS["image_token"])
    fields: dict[str, Any] = {
        "text_config": text,
        "vision_config": vision,
        "scale_factor": scale,
        "image_token_id": image_token,
        "pad_token_id": 0,
    }
    SmolVLMConfig(**fields).save_pretrained(folder)
    image_size = int(vision["image_size"])
    size = {"longest_edge": image_size}
    processor = SmolVLMProcessor(
        image_processor=SmolVLMImageProcessor(
            do_image_splitting=False, max_image_size=size, size=size
        ),
        tokenizer=tokenizer,
        video_processor=SmolVLMVideoProcessor(),
        image_seq_len=(image_size // vision["patch_size"] // scale) ** 2,
    )
    processor.save_pretrained(folder)
    return image_size


def build_tiny_smolvla(
    folder: Path,
    *,
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    image_shape: tuple[int, int, int] = (3, 24, 40),
    state_dim: int = 6,
    action_dim: int = 5,
    chunk_size: int = 8,
    num_steps: int = 4,
    seed: int = 0,
    jitter: float = 0.05,
    vlm_shape: str = "tiny",
    text_layers: int | None = None,
    tokenizer_max_length: int = 24,
    rename_map: dict[str, str] | None = None,
    dataset_cameras: Sequence[str] = (),
) -> Path:
    """Write a random SmolVLA checkpoint folder; return it.

    ``vlm_shape="tiny"``: grid 4 x 4, D = 32; ``"smolvlm2-500m"``: grid 8 x 8, D = 960.
    ``text_layers`` cuts the VLM (and so the action expert) to that depth (benchmarks).
    ``max_state_dim`` / ``max_action_dim`` are 8, so raw states and actions are padded.
    ``rename_map`` and ``dataset_cameras`` make it a fine-tune (:func:`fine_tune_stats`,
    :func:`set_rename_map`).
    """
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

    folder = Path(folder)
    vlm = folder / "vlm"
    vlm.mkdir(parents=True, exist_ok=True)
    image_size = write_tiny_smolvlm(vlm, vlm_shape, text_layers)
    config = SmolVLAConfig(
        vlm_model_name=str(vlm.resolve()),
        load_vlm_weights=False,
        resize_imgs_with_padding=(image_size, image_size),
        chunk_size=chunk_size,
        n_action_steps=chunk_size,
        max_state_dim=8,
        max_action_dim=8,
        tokenizer_max_length=tokenizer_max_length,
        num_steps=num_steps,
        device="cpu",
        **features(cameras, image_shape, state_dim, action_dim),
    )
    torch.manual_seed(seed)
    policy = SmolVLAPolicy(config)
    jitter_(policy, jitter, seed)
    stats = fine_tune_stats(random_stats(state_dim, action_dim, seed), dataset_cameras)
    pre, post = make_smolvla_pre_post_processors(config, stats)
    set_rename_map(pre, rename_map)
    return save_checkpoint(policy, pre, post, folder)


def _gemma(width: int) -> dict[str, int]:
    """A 2-layer Gemma of ``width`` with 8 heads of 4 (one key/value head)."""
    return {
        "width": width,
        "depth": 2,
        "mlp_dim": 2 * width,
        "num_heads": 8,
        "num_kv_heads": 1,
        "head_dim": 4,
    }


def pi05_tiny_spec(vocab_size: int) -> dict[str, Any]:
    """Sizes of the tiny pi0.5 (8 heads: LeRobot's attention reshape requires them)."""
    return {
        "kind": "pi05",
        "vocab_size": vocab_size,
        "vision": {
            "hidden_size": 16,
            "intermediate_size": 32,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "patch_size": 8,
        },
        "gemma": {"gemma_2b": _gemma(32), "gemma_300m": _gemma(16)},
    }


def _with_tokenizer(factory: Callable[..., Any], tokenizer_dir: Path) -> Callable[..., Any]:
    """``TokenizerProcessorStep`` factory that reads the prompt tokenizer from a folder."""

    def make(**kwargs: Any) -> Any:
        kwargs["tokenizer_name"] = str(tokenizer_dir.resolve())
        return factory(**kwargs)

    return make


def build_tiny_pi05(
    folder: Path,
    *,
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    image_shape: tuple[int, int, int] = (3, 24, 40),
    state_dim: int = 6,
    action_dim: int = 5,
    chunk_size: int = 8,
    num_steps: int = 4,
    seed: int = 0,
    jitter: float = 0.05,
    spec: dict[str, Any] | None = None,
    image_size: int = IMAGE_SIZE,
    tokenizer_max_length: int = 96,
    rename_map: dict[str, str] | None = None,
    dataset_cameras: Sequence[str] = (),
) -> Path:
    """Write a tiny random pi0.5 checkpoint folder (grid 4 x 4, D = 32); return it.

    ``spec`` (default :func:`pi05_tiny_spec`; its ``vocab_size`` is set here), ``image_size``
    and ``tokenizer_max_length`` set other sizes (benchmarks). ``rename_map`` and
    ``dataset_cameras`` make it a fine-tune (:func:`fine_tune_stats`, :func:`set_rename_map`).
    """
    from lerobot.policies.pi05 import processor_pi05
    from lerobot.policies.pi05.configuration_pi05 import PI05Config
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    folder = Path(folder)
    tokenizer_dir = folder / "tokenizer"
    tokenizer_dir.mkdir(parents=True, exist_ok=True)
    tokenizer = byte_tokenizer(
        ["<pad>", "<eos>", "<bos>"], pad_token="<pad>", eos_token="<eos>", bos_token="<bos>"
    )
    tokenizer.save_pretrained(tokenizer_dir)
    spec = {**spec, "vocab_size": len(tokenizer)} if spec else pi05_tiny_spec(len(tokenizer))
    config = PI05Config(
        image_resolution=(image_size, image_size),
        chunk_size=chunk_size,
        n_action_steps=chunk_size,
        max_state_dim=8,
        max_action_dim=8,
        tokenizer_max_length=tokenizer_max_length,
        num_inference_steps=num_steps,
        device="cpu",
        **features(cameras, image_shape, state_dim, action_dim),
    )
    torch.manual_seed(seed)
    with pi05_construction(spec):
        policy = PI05Policy(config)
    jitter_(policy, jitter, seed)
    original = processor_pi05.TokenizerProcessorStep
    processor_pi05.TokenizerProcessorStep = _with_tokenizer(original, tokenizer_dir)
    try:
        pre, post = processor_pi05.make_pi05_pre_post_processors(
            config, fine_tune_stats(random_stats(state_dim, action_dim, seed), dataset_cameras)
        )
    finally:
        processor_pi05.TokenizerProcessorStep = original
    set_rename_map(pre, rename_map)
    save_checkpoint(policy, pre, post, folder)
    (folder / TINY_SPEC_FILE).write_text(json.dumps(spec, indent=2))
    return folder


def tiny_vla_adapter(state_dim: int = 6, action_dim: int = 5) -> Any:
    """A randomly initialised FutureRTC adapter for a tiny VLA built with the default cameras
    (4 x 4 latent grid, D = 32): absolute roll-forward of the first ``action_dim`` state dims."""
    from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter

    config = AdapterConfig(
        cameras=[CameraLayout(key=c, grid=[4, 4], dim=32) for c in DEFAULT_CAMERAS],
        state_dim=state_dim, action_dim=action_dim, d_max=4, hidden=16, motion_dim=16,
        motion_layers=1, motion_heads=2, synth_dim=8, fuse_blocks=1, scm_hidden=16,
        rollforward={"mode": "absolute", "state_dims": list(range(action_dim))},
    )  # fmt: skip
    return FutureRTCAdapter(config)
