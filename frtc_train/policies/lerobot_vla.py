"""What the LeRobot ``smolvla`` and ``pi05`` frozen-policy backends share.

Both models build a prefix (image tokens, language tokens, for SmolVLA a state token),
run it once through the VLM into a key/value cache, then evaluate the action expert's
velocity with ``model.denoise_step(prefix_pad_masks, past_key_values, x_t, timestep)``.
The backends build that prefix from *supplied latents* (the encoder's
:class:`~frtc_data.encoders.lerobot_common.LatentSlot` passes them through
``embed_image``) and keep everything else LeRobot's own code: the checkpoint's
preprocessor (state normalisation, prompt tokenisation), ``embed_prefix``,
``denoise_step``, ``euler_integrate``.

Flow time as LeRobot: ``x_tau = tau * eps + (1 - tau) * A``, tau = 1 noise, tau = 0 data,
``v = eps - A``. The flow's action space ``A'`` is the checkpoint's normalised action space
zero-padded to ``max_action_dim`` (``policy_action_dim``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import torch

from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.encoders.lerobot_checkpoint import POSTPROCESSOR_FILE, PREPROCESSOR_FILE
from frtc_data.encoders.lerobot_common import (
    check_latents,
    is_per_dim_statistic,
    processor_step,
)
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import checked_steps

Latents = dict[str, torch.Tensor]
STATE_KEY = "observation.state"
ACTION_KEY = "action"
TOKENS_KEY = "observation.language.tokens"
TOKEN_MASK_KEY = "observation.language.attention_mask"


def check_statistics_widths(step: Any, widths: dict[str, int], checkpoint: Any) -> None:
    """The (un)normaliser's statistics of each feature have the width its config declares.

    A processor saved for another dataset than the config's features fails here, not with a
    shape error at the first call.
    """
    for key, width in widths.items():
        for name, value in (step.stats or {}).get(key, {}).items():
            if not is_per_dim_statistic(name):
                continue
            found = int(torch.as_tensor(value).reshape(-1).shape[0])
            if found != width:
                raise FrtcUserError(
                    f"checkpoint '{checkpoint}': the processor's '{name}' statistics of '{key}' "
                    f"have {found} values but config.json declares {width}; the processor and "
                    "the config come from different trainings: copy the whole pretrained_model "
                    "folder of one run"
                )


# the statistics each LeRobot normalisation mode reads (NormalizationMode values)
MODE_STATISTICS = {
    "MEAN_STD": ("mean", "std"),
    "MIN_MAX": ("min", "max"),
    "QUANTILES": ("q01", "q99"),
    "QUANTILE10": ("q10", "q90"),
}


def check_statistics_present(step: Any, keys: list[str], checkpoint: Any, file: str) -> None:
    """The (un)normaliser holds the statistics its mode reads for each of ``keys``.

    LeRobot raises only at the first call when a mode's statistics are incomplete, and passes
    a feature with no statistics at all through unnormalised (raw units into a policy trained
    on normalised ones): both are refused here, before anything runs.
    """
    from lerobot.configs import FeatureType

    stats = step.stats or {}
    for key in keys:
        feature = (step.features or {}).get(key)
        kind = FeatureType.ACTION if key == ACTION_KEY else getattr(feature, "type", None)
        if kind is None:
            continue  # not among the normaliser's features: LeRobot leaves it as it is
        mode = str(getattr(step.norm_map.get(kind), "value", "IDENTITY"))
        needed = MODE_STATISTICS.get(mode, ())
        missing = [name for name in needed if name not in stats.get(key, {})]
        if not missing:
            continue
        held = ", ".join(sorted(stats.get(key, {}))) or "none"
        names = " and ".join(f"'{name}'" for name in missing)
        raise FrtcUserError(
            f"checkpoint '{checkpoint}': {file} normalises '{key}' with {mode}, which needs the "
            f"{names} statistics, but its statistics of '{key}' are: {held}; "
            "copy the whole pretrained_model folder (with its *_normalizer_processor.safetensors) "
            "of the training run, or re-save the processors with the dataset's statistics"
        )


class LeRobotVLABackend(ABC):
    """A frozen LeRobot flow-matching VLA behind frtc's ``FrozenPolicy`` protocol.

    ``task`` is the language instruction used when a call names none.
    """

    def __init__(self, encoder: Any, preprocessor: Any, postprocessor: Any, task: str = ""):
        from lerobot.processor import NormalizerProcessorStep, UnnormalizerProcessorStep

        self.encoder = encoder
        self.policy = encoder.policy
        config = self.policy.config
        self.cameras: list[str] = list(encoder.cameras)
        self.chunk_size = int(config.chunk_size)
        self.action_dim = int(config.output_features[ACTION_KEY].shape[0])
        self.state_dim = int(config.input_features[STATE_KEY].shape[0])
        self.policy_action_dim = int(config.max_action_dim)  # A'
        self.task = task
        self.preprocessor = preprocessor
        self._normalizer = processor_step(preprocessor, NormalizerProcessorStep)
        self._unnormalizer = processor_step(postprocessor, UnnormalizerProcessorStep)
        widths = {STATE_KEY: self.state_dim, ACTION_KEY: self.action_dim}
        check_statistics_widths(self._normalizer, widths, encoder.checkpoint)
        check_statistics_widths(
            self._unnormalizer, {ACTION_KEY: self.action_dim}, encoder.checkpoint
        )
        check_statistics_present(
            self._normalizer, [STATE_KEY, ACTION_KEY], encoder.checkpoint, PREPROCESSOR_FILE
        )
        check_statistics_present(
            self._unnormalizer, [ACTION_KEY], encoder.checkpoint, POSTPROCESSOR_FILE
        )
        self._blank: torch.Tensor | None = None

    @property
    def frame_size(self) -> list[int]:
        """``[H, W]`` of the training frames: the first camera's feature in config.json
        (LeRobot's ``(C, H, W)``); closed-loop rendering defaults to it (``--size``)."""
        first = self.encoder.camera_map.policy_keys[0]
        shape = self.policy.config.input_features[first].shape
        return [int(shape[-2]), int(shape[-1])]

    # --- subclass hooks -------------------------------------------------------------
    @property
    @abstractmethod
    def num_steps(self) -> int:
        """The checkpoint's number of Euler steps."""

    @abstractmethod
    def blank_image(self) -> torch.Tensor:
        """The model-ready image LeRobot feeds for an empty camera ``[1, 3, h, w]``."""

    @abstractmethod
    def prefix(
        self, images: list[torch.Tensor], masks: list[torch.Tensor], batch: dict[str, Any]
    ) -> tuple[torch.Tensor, Any]:
        """Latents per camera + preprocessed batch -> ``(prefix_pad_masks [B, L], kv cache)``."""

    def blank_count(self) -> int:
        """Masked blank images after the real ones: LeRobot's pi0.5 pads every camera missing
        from the batch, its empty cameras and the cameras training never fed alike."""
        return int(self.policy.config.empty_cameras) + len(self.encoder.camera_map.unfed)

    def preprocess_state(self, state: torch.Tensor) -> torch.Tensor:
        """The raw state ``[B, S]`` as handed to the checkpoint's preprocessor (float32)."""
        return state.float()

    # --- FrozenPolicy ---------------------------------------------------------------
    def encoder_identity(self) -> EncoderIdentity:
        """Identity of the vision path (equal to the registered encoder's for this checkpoint)."""
        identity: EncoderIdentity = self.encoder.identity()
        return identity

    @property
    def device(self) -> torch.device:
        """Where the model's parameters live."""
        return next(self.policy.parameters()).device

    def encode(self, images: dict[str, torch.Tensor]) -> Latents:
        """uint8 ``[B, H, W, 3]`` per camera -> float32 latents ``[B, T, D]`` per camera."""
        return {camera: self.encoder.encode(frames, camera) for camera, frames in images.items()}

    def to_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Raw ``[B, H, A]`` -> normalised, zero-padded ``[B, H, A']``."""
        from lerobot.lerobot_types import TransitionKey

        if chunk.shape[-1] != self.action_dim:
            raise FrtcUserError(
                f"actions have {chunk.shape[-1]} dims, the policy {self.action_dim}"
            )
        normed = self._normalizer({TransitionKey.ACTION: chunk.float()})[TransitionKey.ACTION]
        pad = self.policy_action_dim - self.action_dim
        return torch.nn.functional.pad(normed, (0, pad))

    def from_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Normalised ``[B, H, A']`` -> raw ``[B, H, A]`` (padding dropped)."""
        from lerobot.lerobot_types import TransitionKey

        trimmed = chunk[..., : self.action_dim].float()
        return self._unnormalizer({TransitionKey.ACTION: trimmed})[TransitionKey.ACTION]

    def velocity(
        self,
        x_tau: torch.Tensor,
        tau: torch.Tensor,
        latents: Latents,
        state: torch.Tensor,
        *,
        task: str | Sequence[str] | None = None,
    ) -> torch.Tensor:
        """``x_tau [B, H, A'], tau [B]``, latents, raw ``state [B, S]`` -> ``v [B, H, A']``.

        Differentiable in ``latents`` (and, for SmolVLA, ``state``).
        """
        self._check_flow("x_tau", x_tau, state)
        tau = torch.as_tensor(tau, dtype=torch.float32)
        if tau.numel() not in (1, x_tau.shape[0]):
            raise FrtcUserError(
                f"tau must be one value or one per row [{x_tau.shape[0]}], got {tuple(tau.shape)}"
            )
        pad_masks, cache = self._context(latents, state, task)
        device = pad_masks.device
        tau = tau.to(device).reshape(-1).expand(x_tau.shape[0])
        return self.policy.model.denoise_step(
            prefix_pad_masks=pad_masks,
            past_key_values=cache,
            x_t=x_tau.to(device, torch.float32),
            timestep=tau,
        )

    @torch.no_grad()
    def sample(
        self,
        latents: Latents,
        state: torch.Tensor,
        noise: torch.Tensor,
        steps: int | None = None,
        *,
        task: str | Sequence[str] | None = None,
    ) -> torch.Tensor:
        """Euler-integrate ``noise [B, H, A']`` from tau 1 to 0 -> raw chunk ``[B, H, A]``.

        ``steps`` defaults to the checkpoint's own number of steps.
        """
        from lerobot.policies.common.flow_matching import euler_integrate

        count = self.num_steps if steps is None else checked_steps(steps)
        self._check_flow("noise", noise, state)
        pad_masks, cache = self._context(latents, state, task)
        x = euler_integrate(
            lambda x_t, t: self.policy.model.denoise_step(
                prefix_pad_masks=pad_masks, past_key_values=cache, x_t=x_t, timestep=t
            ),
            noise.to(pad_masks.device, torch.float32),
            count,
        )
        return self.from_policy_actions(x)

    def to(self, device: torch.device | str) -> LeRobotVLABackend:
        """Move the model and its preprocessing to ``device``; returns self."""
        from lerobot.processor import DeviceProcessorStep

        self.policy.to(device)
        for step in self.preprocessor.steps:
            if isinstance(step, DeviceProcessorStep):
                step.device = str(device)
                step.__post_init__()  # re-resolves its torch device
        self._blank = None
        return self

    # --- helpers --------------------------------------------------------------------
    def _context(
        self, latents: Latents, state: torch.Tensor, task: str | Sequence[str] | None
    ) -> tuple[torch.Tensor, Any]:
        """Check inputs, run the checkpoint's preprocessor, build the prefix cache."""
        check_latents(latents, self.cameras)
        self._check_state(state)
        batch_size = state.shape[0]
        tokens = self.encoder.grid[0] * self.encoder.grid[1]
        for camera in self.cameras:
            found = tuple(latents[camera].shape)
            if found != (batch_size, tokens, self.encoder.dim):
                raise FrtcUserError(
                    f"the latent of camera '{camera}' is {list(found)} but this checkpoint's "
                    f"encoder gives [B, {tokens}, {self.encoder.dim}] (a {self.encoder.grid[0]} x "
                    f"{self.encoder.grid[1]} grid) and the state has B = {batch_size} rows: pass "
                    "this policy's own latents (policy.encode, or a cache made with its checkpoint)"
                )
        tasks = self._tasks(task, batch_size)
        batch = self.preprocessor({STATE_KEY: self.preprocess_state(state), "task": tasks})
        images, masks = self._image_inputs(latents, batch_size)
        return self.prefix(images, masks, batch)

    def _check_state(self, state: torch.Tensor) -> None:
        """``state`` is a ``[B, S]`` tensor of this policy's width."""
        if (
            not isinstance(state, torch.Tensor)
            or state.ndim != 2
            or state.shape[1] != self.state_dim
        ):
            found = tuple(state.shape) if hasattr(state, "shape") else type(state).__name__
            raise FrtcUserError(f"state must be [B, {self.state_dim}], got {found}")

    def _check_flow(self, name: str, x: torch.Tensor, state: torch.Tensor) -> None:
        """``x`` (noise, x_tau) is ``[B, H, A']``: the state's rows, the chunk, the flow's width."""
        self._check_state(state)
        expected = (int(state.shape[0]), self.chunk_size, self.policy_action_dim)
        if tuple(x.shape) != expected:
            raise FrtcUserError(
                f"{name} must be [B, H, A'] = {list(expected)} (the state's rows, the chunk size, "
                f"the flow's padded action width policy_action_dim), got {list(x.shape)}; "
                "to_policy_actions maps a raw [B, H, A] chunk into that space"
            )

    def _tasks(self, task: str | Sequence[str] | None, batch_size: int) -> list[str]:
        """One instruction per batch row."""
        chosen = self.task if task is None else task
        if isinstance(chosen, str):
            return [chosen] * batch_size
        tasks = list(chosen)
        if len(tasks) != batch_size:
            raise FrtcUserError(f"got {len(tasks)} tasks for a batch of {batch_size}")
        bad = [i for i, one in enumerate(tasks) if not isinstance(one, str)]
        if bad:
            raise FrtcUserError(
                f"task of row {bad[0]} is {tasks[bad[0]]!r}, not a string: pass one instruction "
                "per row (an empty string for none)"
            )
        return tasks

    def _image_inputs(
        self, latents: Latents, batch_size: int
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Latents in the policy's camera order, then masked blanks where LeRobot puts them
        (its empty cameras, and cameras training never fed: :meth:`blank_count`)."""
        device = self.device
        images = [latents[camera].to(device) for camera in self.cameras]
        masks = [torch.ones(batch_size, dtype=torch.bool, device=device) for _ in images]
        for _ in range(self.blank_count()):
            if self._blank is None:
                with torch.no_grad():
                    self._blank = self.encoder.slot.embed_image(self.blank_image().to(device))
            images.append(self._blank.expand(batch_size, -1, -1))
            masks.append(torch.zeros(batch_size, dtype=torch.bool, device=device))
        return images, masks
