"""Shared pieces of the LeRobot-backed encoders and policies (``smolvla``, ``pi05``).

A LeRobot checkpoint is a local ``pretrained_model`` folder: ``config.json`` (with its
policy ``type``), ``model.safetensors`` and the processor pipelines
``policy_preprocessor.json`` / ``policy_postprocessor.json`` (+ their statistics files).
Nothing here reaches a model hub.

The latent entry point: :func:`install_latent_slot` replaces a model's ``embed_image``
(on the instance, never in the installed package) by a :class:`LatentSlot` that runs the
original vision tower, or, inside :meth:`LatentSlot.supplying`, passes the tensor it is
given straight through. Calling the policy's own prefix embedding with latents in place
of images then yields exactly the prefix the original forward pass builds from images.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, cast

import torch

from frtc_data.encoders.lerobot_cameras import NORMALIZER_STEP
from frtc_data.encoders.lerobot_checkpoint import CONFIG_FILE, WEIGHTS_FILE, preprocessor_step
from frtc_data.errors import FrtcUserError, did_you_mean, one_line

STATE_KEY = "observation.state"
ACTION_KEY = "action"
EMPTY_CAMERA = "empty_camera_"  # LeRobot's name of the masked-out camera slots

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}
DTYPE_ALIASES = {"fp32": "float32", "float": "float32", "bf16": "bfloat16"}
TOKENIZER_STEP = "tokenizer_processor"  # LeRobot's registry name of the prompt tokenizer step


def dtype_name(dtype: str | torch.dtype | None) -> str:
    """The canonical compute-dtype name (``float32`` | ``bfloat16``; ``None`` = float32).

    Also takes a ``torch.dtype`` and the short names ``fp32``, ``float``, ``bf16``.
    """
    if dtype is None:
        return "float32"
    name = str(dtype).removeprefix("torch.").lower()
    name = DTYPE_ALIASES.get(name, name)
    if name not in DTYPES:
        raise FrtcUserError(f"unsupported dtype '{dtype}': choose one of {', '.join(DTYPES)}")
    return name


def resolve_dtype(dtype: str | torch.dtype | None) -> torch.dtype:
    """Name or torch dtype (``float32`` | ``bfloat16``, ``None`` = float32) -> torch dtype."""
    return DTYPES[dtype_name(dtype)]


def load_policy_config(checkpoint: Path, device: torch.device) -> Any:
    """The checkpoint's ``PreTrainedConfig`` with ``device`` set to where it will run."""
    from draccus.utils import DraccusException
    from lerobot.configs import PreTrainedConfig

    try:
        config = PreTrainedConfig.from_pretrained(checkpoint, local_files_only=True)
    except NotImplementedError as err:  # a setting LeRobot declares but does not run
        raise FrtcUserError(
            f"{checkpoint / CONFIG_FILE}: LeRobot 0.6.1 cannot run this checkpoint "
            f"({one_line(err, 300)}); neither can frtc"
        ) from err
    except (DraccusException, ValueError, TypeError) as err:
        reason = config_error_reason(err)
        raise FrtcUserError(
            f"{checkpoint / CONFIG_FILE} is not a valid LeRobot 0.6.1 config ({reason}): the "
            "checkpoint was saved by another LeRobot version or edited; re-save it with "
            "LeRobot 0.6.1"
        ) from err
    config.device = device.type if device.index is None else str(device)
    return config


def config_error_reason(err: BaseException) -> str:
    """A config loading error on one line: draccus's decoding errors carry ``(message,
    field path)`` and print the message with a dot between every letter, so say
    ``field: message`` instead."""
    args: tuple[Any, ...] = tuple(getattr(err, "args", ()))
    if len(args) >= 2 and isinstance(args[0], str) and isinstance(args[1], tuple):
        where = ".".join(str(part) for part in args[1])
        return f"{where}: {one_line(ValueError(args[0]), 300)}" if where else args[0][:300]
    text = str(err).strip()
    return " ".join(text.splitlines()[0].split())[:300] if text else type(err).__name__


def is_per_dim_statistic(name: str) -> bool:
    """A statistic with one value per feature dim (not ``count``): mean, std, min, max, qNN."""
    return name in ("mean", "std", "min", "max") or (name[:1] == "q" and name[1:].isdigit())


def trained_state_width(checkpoint: Path) -> int | None:
    """``S`` of the state statistics the checkpoint's normaliser holds (the training dataset's
    state), or None without any."""
    from safetensors import safe_open

    step = preprocessor_step(checkpoint, NORMALIZER_STEP)
    state_file = step.get("state_file") if step else None
    if not state_file or not (checkpoint / state_file).is_file():
        return None
    with safe_open(str(checkpoint / state_file), framework="pt") as handle:
        for name in handle.keys():  # noqa: SIM118 (safe_open is not a mapping)
            key, _, statistic = name.rpartition(".")
            if key == STATE_KEY and is_per_dim_statistic(statistic):
                return int(torch.Size(handle.get_slice(name).get_shape()).numel())
    return None


def adopt_trained_state_width(config: Any, checkpoint: Path) -> None:
    """Declare the state as wide as the checkpoint's statistics say training fed it.

    ``lerobot-train --policy.path=BASE`` takes only the output features from the dataset and
    keeps the base model's ``input_features``, so a fine-tune of ``smolvla_base`` on a 7-D arm
    saves a 6-D state in config.json while its normaliser (and LeRobot's forward, which pads
    whatever it gets to ``max_state_dim``) reads 7: that width is the one the policy runs with.
    """
    from lerobot.configs import PolicyFeature

    feature = config.input_features.get(STATE_KEY)
    width = trained_state_width(checkpoint)
    if feature is None or width is None or width == int(feature.shape[0]):
        return
    print(
        f"note: {checkpoint / CONFIG_FILE} declares a {int(feature.shape[0])}-D state (a "
        f"fine-tune keeps its base model's), its training statistics a {width}-D one: frtc "
        f"reads a {width}-D state, as LeRobot does",
        file=sys.stderr,
    )
    config.input_features[STATE_KEY] = PolicyFeature(feature.type, (width,))


def check_policy_features(config: Any, label: str, *, state_padded: bool) -> None:
    """The config declares a state, an action and a camera that the model can take.

    ``state_padded``: the model pads the state to ``max_state_dim`` (SmolVLA's projection),
    so a wider one cannot run.
    """
    where = f"the {label} checkpoint's {CONFIG_FILE}"
    for key, group in ((STATE_KEY, "input_features"), (ACTION_KEY, "output_features")):
        if key not in getattr(config, group):
            raise FrtcUserError(
                f"{where} declares no '{key}' in {group}: frtc needs the state and action "
                "features the policy was trained with; re-save the checkpoint from its training run"
            )
    if not real_cameras(config):
        raise FrtcUserError(f"{where} declares no camera (no VISUAL input feature)")
    widths = [("action", ACTION_KEY, config.output_features, "max_action_dim")]
    if state_padded:
        widths.append(("state", STATE_KEY, config.input_features, "max_state_dim"))
    for what, key, group, limit in widths:
        width, most = int(group[key].shape[0]), int(getattr(config, limit))
        if width > most:
            raise FrtcUserError(
                f"{where} declares {width} {what} values but {limit} is {most}: LeRobot "
                "cannot run it; the checkpoint's config does not match its training"
            )


def real_cameras(config: Any) -> list[str]:
    """The policy's real camera keys in its own order (LeRobot's empty cameras excluded)."""
    return [key for key in config.image_features if EMPTY_CAMERA not in key]


def load_processors(
    config: Any,
    checkpoint: Path,
    device: torch.device,
    preprocessor_overrides: dict[str, Any] | None = None,
    hint: str = "",
) -> tuple[Any, Any]:
    """The checkpoint's own pre-/post-processor pipelines, preprocessing onto ``device``.

    ``hint`` ends the error message when the prompt tokenizer cannot be loaded.
    """
    from lerobot.policies.factory import make_pre_post_processors

    overrides = {"device_processor": {"device": str(device)}}
    overrides.update(preprocessor_overrides or {})
    try:
        return make_pre_post_processors(
            config,
            pretrained_path=str(checkpoint),
            preprocessor_overrides=overrides,
        )
    except (OSError, ValueError, KeyError, TypeError, RuntimeError) as err:
        raise processor_error(checkpoint, err, hint) from err


def processor_error(checkpoint: Path, err: Exception, hint: str) -> FrtcUserError:
    """One line for a processor pipeline LeRobot could not build (tokenizer: with ``hint``)."""
    text = one_line(err)
    reason = text.rpartition("Error: ")[2] if "Error: " in text else text
    reason = reason[:300]
    if f"'{TOKENIZER_STEP}'" in text:
        return FrtcUserError(
            f"cannot load the prompt tokenizer of checkpoint '{checkpoint}' offline "
            f"({reason}){hint}"
        )
    return FrtcUserError(
        f"cannot load the processors of checkpoint '{checkpoint}' ({reason}): re-save the "
        "checkpoint with LeRobot 0.6.1"
    )


def processor_step(pipeline: Any, step_type: type) -> Any:
    """The first step of ``pipeline`` that is a ``step_type``."""
    for step in pipeline.steps:
        if isinstance(step, step_type):
            return step
    raise FrtcUserError(
        f"the checkpoint's processor has no {step_type.__name__}: re-save the checkpoint "
        "with LeRobot 0.6"
    )


def weights_digest(checkpoint: Path) -> str:
    """sha256 of the checkpoint's ``model.safetensors`` (streamed, 8 MiB blocks)."""
    digest = hashlib.sha256()
    with (checkpoint / WEIGHTS_FILE).open("rb") as handle:
        for block in iter(lambda: handle.read(8 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def frames_to_images(frames: torch.Tensor, device: torch.device) -> torch.Tensor:
    """uint8 ``[B, H, W, 3]`` -> float32 ``[B, 3, H, W]`` in [0, 1] (LeRobot's image layout)."""
    if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise FrtcUserError(
            f"frames must be uint8 [B, H, W, 3], got {tuple(frames.shape)} {frames.dtype}"
        )
    return frames.to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)


class LatentSlot:
    """Stands in for a model's ``embed_image``.

    Outside :meth:`supplying` it runs the original vision tower; inside, the "image" it
    receives is already a latent ``[B, T, D]`` and is returned cast to ``dtype`` (the
    dtype the original tower would have produced).
    """

    def __init__(self, embed_image: Callable[[torch.Tensor], torch.Tensor], dtype: torch.dtype):
        self.embed_image = embed_image
        self.dtype = dtype
        self._passthrough = False

    def __call__(self, image: torch.Tensor) -> torch.Tensor:
        if self._passthrough:
            return image.to(self.dtype)
        return self.embed_image(image)

    @contextmanager
    def supplying(self) -> Iterator[None]:
        """Within this block, ``embed_image(latent)`` returns ``latent``."""
        self._passthrough = True
        try:
            yield
        finally:
            self._passthrough = False


def install_latent_slot(module: torch.nn.Module, dtype: torch.dtype) -> LatentSlot:
    """Shadow ``module.embed_image`` with a :class:`LatentSlot` (instance attribute only)."""
    current = module.__dict__.get("embed_image")
    if isinstance(current, LatentSlot):
        return current
    embed_image = cast(Callable[[torch.Tensor], torch.Tensor], module.embed_image)
    slot = LatentSlot(embed_image, dtype)
    object.__setattr__(module, "embed_image", slot)
    return slot


def check_latents(latents: dict[str, torch.Tensor], cameras: list[str]) -> None:
    """Every policy camera present, each ``[B, T, D]`` with one batch size."""
    for camera in cameras:
        if camera not in latents:
            raise FrtcUserError(
                f"no latent for camera '{camera}'{did_you_mean(camera, latents)}: "
                f"the policy needs {', '.join(cameras)}"
            )
    sizes = {latents[c].shape[0] for c in cameras}
    if len(sizes) != 1 or any(latents[c].ndim != 3 for c in cameras):
        shapes = {c: tuple(latents[c].shape) for c in cameras}
        raise FrtcUserError(f"latents must be [B, T, D] with one batch size, got {shapes}")


def drop_submodules(root: torch.nn.Module, paths: list[str]) -> None:
    """Delete the dotted submodules ``paths`` of ``root`` (frees what an encoder never runs)."""
    for path in paths:
        parent_path, _, name = path.rpartition(".")
        parent = root.get_submodule(parent_path) if parent_path else root
        if hasattr(parent, name):
            delattr(parent, name)


def reject_options(backend: str, unknown: dict[str, Any], known: list[str]) -> None:
    """User error for builder options a backend does not take."""
    if unknown:
        name = sorted(unknown)[0]
        raise FrtcUserError(
            f"the {backend} backend has no option '{name}'{did_you_mean(name, known)}; "
            f"its options are {', '.join(known)}"
        )


# --- tiny pi0.5 models (tests, demos) -------------------------------------------------
# LeRobot's pi0.5 hard-codes the Gemma widths, the 257152-token vocabulary and the SigLIP
# sizes. A tiny checkpoint records its own sizes in TINY_SPEC_FILE; only such a checkpoint
# is built through frtc_data.testing.tiny_pi05's construction hook (a real one never is).
TINY_SPEC_FILE = "frtc_tiny_model.json"


def tiny_spec(checkpoint: Path) -> dict[str, Any] | None:
    """The tiny-model spec of a checkpoint folder, or ``None`` for a real model."""
    path = checkpoint / TINY_SPEC_FILE
    return json.loads(path.read_text()) if path.is_file() else None
