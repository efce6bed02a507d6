"""``FutureRTCAdapter``: State Correction + Observation Prediction, saved as JSON + safetensors.

Inputs and outputs are in raw dataset units (DESIGN.md "Units"); normalisation statistics
are buffers inside the weights. An untrained adapter is the identity:
``z_hat = z_stale`` and ``s_hat = s~`` (the roll-forward).
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from frtc_data.cache.format import LatentCache
from frtc_data.devices import checked_device
from frtc_data.errors import FrtcUserError
from frtc_train.adapter.config import AdapterConfig
from frtc_train.adapter.motion import MotionEncoder, physical_features
from frtc_train.adapter.normalization import (
    AdapterStats,
    Normalizer,
    StateTuples,
    fit_rollforward_gain,
    stats_from_cache,
)
from frtc_train.adapter.opm import ObservationPrediction
from frtc_train.adapter.rollforward import committed_action
from frtc_train.adapter.scm import StateCorrection, context_width

Mask = torch.Tensor  # bool [B, d_max]: True for the d committed actions

Latents = dict[str, torch.Tensor]
CONFIG_FILE = "adapter_config.json"
WEIGHTS_FILE = "adapter.safetensors"
FORMAT = "frtc-adapter"
FORMAT_VERSION = 1


@dataclass
class AdapterOutput:
    """What the adapter predicts for a batch of ``B`` (raw units).

    z_hat: camera -> [B, T, D];  s_hat, s_tilde: [B, S];  s_delta: [B, S'] (tangent)
    alpha, beta: camera -> [B, T] transport / synthesis gates;  flow: camera -> [B, T, 2]
    """

    z_hat: Latents
    s_hat: torch.Tensor
    s_tilde: torch.Tensor
    s_delta: torch.Tensor
    alpha: Latents
    beta: Latents
    flow: Latents


class FutureRTCAdapter(nn.Module):
    """The FutureRTC adapter for one policy's cameras, state and action layout."""

    def __init__(self, config: AdapterConfig, stats: AdapterStats | None = None) -> None:
        super().__init__()
        self.config = config
        self.rollforward = config.build_rollforward()
        c = config
        tangent = self.rollforward.tangent_dim
        self.norm = Normalizer(len(c.cameras), c.dim, c.state_dim, c.action_dim, tangent)
        if stats is not None:
            self.norm.load_stats(stats, c.camera_keys)
        context = context_width(c.state_dim, tangent, c.action_dim) if c.scm_context else 0
        self.scm = (
            StateCorrection(c.state_dim, tangent, c.scm_hidden, c.scm_layers, context)
            if c.scm
            else None
        )
        self.motion: MotionEncoder | None = None
        self.opm: ObservationPrediction | None = None
        if c.opm:
            self.motion = MotionEncoder(
                c.action_dim, c.d_max, c.motion_dim, c.motion_layers, c.motion_heads
            )
            self.opm = ObservationPrediction(
                c.dim, len(c.cameras), c.motion_dim + c.state_dim, c.hidden, c.synth_dim,
                c.fuse_blocks,
            )  # fmt: skip

    @classmethod
    def for_cache(
        cls,
        cache: LatentCache,
        *,
        d_max: int,
        rollforward: dict[str, Any],
        tuples: StateTuples,
        cameras: list[str] | None = None,
        episodes: list[int] | None = None,
        **options: Any,
    ) -> FutureRTCAdapter:
        """A fresh adapter shaped after ``cache`` with its normalisation statistics.

        ``tuples`` are delay tuples of the training ``episodes`` (``adapter.task.state_tuples``).
        The statistics come from those episodes only and the residual spread from ``tuples``;
        ``rollforward: {mode: delta, gain: auto}`` fits the gain on them first.
        """
        if rollforward.get("gain") == "auto":
            rollforward = {**rollforward, "gain": fit_rollforward_gain(cache, rollforward, tuples)}
        config = AdapterConfig.for_cache(
            cache, d_max=d_max, rollforward=rollforward, cameras=cameras, **options
        )
        stats = stats_from_cache(
            cache, config.build_rollforward(), cameras=config.camera_keys, tuples=tuples,
            episodes=episodes,
        )  # fmt: skip
        return cls(config, stats)

    def normalize_latent(self, key: str, z: torch.Tensor) -> torch.Tensor:
        """Raw ``[B, T, D]`` latent of camera ``key`` -> the normalised space of L_obs."""
        return self.norm.latent(z, self.config.camera_keys.index(key))

    def correct_state(
        self, s_stale: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor, ratio: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(s~, s_delta, s_hat)`` for ``[B, S]`` stale states and committed actions.

        Rotation maths always runs in float32, also under autocast.
        """
        exact = torch.autocast(s_stale.device.type, enabled=False)
        with exact:
            s_tilde = self.rollforward.roll(s_stale.float(), actions.float(), mask)
        if self.scm is None:
            zero = s_tilde.new_zeros(s_tilde.shape[0], self.rollforward.tangent_dim)
            return s_tilde, zero, s_tilde
        context = self._scm_context(s_stale, s_tilde, actions, mask) if self.scm.context else None
        s_delta = self.scm(self.norm.state(s_tilde), ratio, context).float()
        s_delta = s_delta * self.norm.residual_scale
        with exact:
            return s_tilde, s_delta, self.rollforward.oplus(s_tilde, s_delta)

    def _scm_context(
        self, s_stale: torch.Tensor, s_tilde: torch.Tensor, actions: torch.Tensor, mask: Mask
    ) -> torch.Tensor:
        """``[norm s[g], (s~ (-) s[g]) / residual scale, (a[h-1] - a[h-2]) / action scale, flag]``
        ``[B, S + S' + A + 1]`` (the increment and flag are zero when ``d = 1``)."""
        s_stale = s_stale.float()
        moved = self.rollforward.ominus(s_tilde, s_stale) / self.norm.residual_scale
        last = committed_action(actions, mask).float()
        before = committed_action(actions, mask, back=1).float()
        has = (mask.long().sum(1) >= 2).float()[:, None]
        step = (last - before) * has / self.norm.action_scale
        return torch.cat([self.norm.state(s_stale), moved, step, has], dim=-1)

    def _predict_latents(
        self, z_stale: Latents, z_init: Latents, cond: torch.Tensor
    ) -> tuple[Latents, Latents, Latents, Latents]:
        """Run the OPM per group of cameras sharing a grid (stacked along the batch)."""
        assert self.opm is not None
        groups: dict[tuple[int, int], list[int]] = defaultdict(list)
        for i, layout in enumerate(self.config.cameras):
            groups[(layout.grid[0], layout.grid[1])].append(i)
        out: dict[str, Latents] = {"z_hat": {}, "alpha": {}, "beta": {}, "flow": {}}
        b = cond.shape[0]
        for grid, ids in groups.items():
            keys = [self.config.cameras[i].key for i in ids]
            z = torch.cat([z_stale[k] for k in keys])
            z_n = torch.cat(
                [self.norm.latent(z_stale[k], i) for k, i in zip(keys, ids, strict=True)]
            )
            z0_n = torch.cat(
                [self.norm.latent(z_init[k], i) for k, i in zip(keys, ids, strict=True)]
            )
            cam = torch.tensor(ids, device=z.device).repeat_interleave(b)
            std = self.norm.latent_std[cam]
            res = self.opm(z, z_n, z0_n, std, cam, cond.repeat(len(ids), 1), grid)
            for name, value in res.items():
                for n, k in enumerate(keys):
                    out[name][k] = value[n * b : (n + 1) * b]
        return out["z_hat"], out["alpha"], out["beta"], out["flow"]

    def forward(
        self,
        z_stale: Latents,
        z_init: Latents,
        s_stale: torch.Tensor,
        actions: torch.Tensor,
        mask: torch.Tensor,
        delay: torch.Tensor,
    ) -> AdapterOutput:
        """Latents per camera ``[B, T, D]``, ``s_stale [B, S]``, committed ``actions
        [B, d_max, A]`` with ``mask [B, d_max]``, ``delay [B]`` -> :class:`AdapterOutput`."""
        self._check_inputs(z_stale, z_init, s_stale, actions, mask, delay)
        actions, mask = self._pad_committed(actions.float(), mask)  # float64 / half: float32
        keys = self.config.camera_keys
        z_stale = {k: z_stale[k].float() for k in keys}  # half-precision batches upcast here
        z_init = {k: z_init[k].float() for k in keys}
        ratio = delay.float() / self.config.d_max
        s_tilde, s_delta, s_hat = self.correct_state(s_stale, actions, mask, ratio)
        # [B] rows with nothing committed are already at execution time (no host sync here)
        now = ~mask.any(1)
        s_hat = torch.where(now[:, None], s_stale.to(s_hat.dtype), s_hat)
        s_delta = torch.where(now[:, None], torch.zeros_like(s_delta), s_delta)
        if self.opm is None or self.motion is None:
            z_hat = {k: z_stale[k] for k in keys}
            gates = {k: z_stale[k].new_zeros(z_stale[k].shape[:2]) for k in keys}
            flows = {k: z_stale[k].new_zeros(*z_stale[k].shape[:2], 2) for k in keys}
            return AdapterOutput(z_hat, s_hat, s_tilde, s_delta, gates, dict(gates), flows)
        u = physical_features(actions / self.norm.action_scale, mask)
        motion = self.motion(u, mask, ratio)
        cond = torch.cat([motion, self.norm.state(s_hat)], dim=-1)
        z_hat, alpha, beta, flow = self._predict_latents(z_stale, z_init, cond)
        z_hat = {k: torch.where(now[:, None, None], z_stale[k], v) for k, v in z_hat.items()}
        return AdapterOutput(z_hat, s_hat, s_tilde, s_delta, alpha, beta, flow)

    def _check_inputs(
        self, z_stale: Latents, z_init: Latents, s_stale: torch.Tensor, actions: torch.Tensor,
        mask: torch.Tensor, delay: torch.Tensor,
    ) -> None:  # fmt: skip
        """Refuse inputs laid out for another policy, naming the input and both shapes."""
        c = self.config
        b = s_stale.shape[0]
        weights = self.norm.state_std.dtype
        if weights != torch.float32:
            raise FrtcUserError(
                f"the adapter's weights are {weights}; it computes in float32 (rotations, "
                "statistics): call adapter.float(), and torch.autocast for mixed precision"
            )
        if s_stale.ndim != 2 or s_stale.shape[1] != c.state_dim:
            raise FrtcUserError(
                f"adapter input: s_stale has shape {list(s_stale.shape)} but the adapter was "
                f"trained on {c.state_dim}-value states ([B, {c.state_dim}])"
            )
        if actions.ndim != 3 or actions.shape[0] != b or actions.shape[2] != c.action_dim:
            raise FrtcUserError(
                f"adapter input: actions have shape {list(actions.shape)} but the adapter expects "
                f"[{b}, d, {c.action_dim}] ({c.action_dim}-value actions)"
            )
        if tuple(mask.shape) != tuple(actions.shape[:2]):
            raise FrtcUserError(
                f"adapter input: mask has shape {list(mask.shape)}, not the actions' "
                f"{list(actions.shape[:2])}"
            )
        if mask.dtype != torch.bool:
            raise FrtcUserError(
                f"adapter input: mask is {mask.dtype}, not torch.bool; pass mask.bool() (True for "
                "the d committed actions, first)"
            )
        if tuple(delay.shape) != (b,):
            raise FrtcUserError(
                f"adapter input: delay has shape {list(delay.shape)}, not [{b}] (one delay d per "
                "row)"
            )
        for name, latents in (("z_stale", z_stale), ("z_init", z_init)):
            for cam in c.cameras:
                if cam.key not in latents:
                    raise FrtcUserError(
                        f"adapter input: {name} has no latents of camera '{cam.key}' (it has "
                        f"{', '.join(latents) or 'none'}); encode every camera the adapter predicts"
                    )
                shape = list(latents[cam.key].shape)
                if shape != [b, cam.tokens, cam.dim]:
                    raise FrtcUserError(
                        f"adapter input: {name} of camera '{cam.key}' has shape {shape} but the "
                        f"adapter was trained on [{b}, {cam.tokens}, {cam.dim}] latents (a "
                        f"{cam.grid[0]}x{cam.grid[1]} grid of width {cam.dim}); give it latents "
                        "of the encoder it was trained on"
                    )

    def predict(self, batch: dict[str, Any]) -> AdapterOutput:
        """Run on a :class:`frtc_data.sampler.DelaySampler` batch."""
        return self(
            batch["z_stale"], batch["z_init"], batch["s_stale"], batch["actions_committed"],
            batch["committed_mask"], batch["delay"],
        )  # fmt: skip

    def _pad_committed(
        self, actions: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pad committed actions to ``d_max`` columns; refuse longer delays."""
        d_max, have = self.config.d_max, actions.shape[1]
        if have > d_max and bool(mask[:, d_max:].any()):
            longest = int(mask.long().sum(1).max())
            raise FrtcUserError(
                f"a delay of {longest} committed actions is above the adapter's d_max ({d_max}); "
                "pass at most d_max or train the adapter with a larger d_max"
            )
        if have >= d_max:
            return actions[:, :d_max], mask[:, :d_max]
        extra = d_max - have
        actions = torch.cat(
            [actions, actions.new_zeros(actions.shape[0], extra, actions.shape[2])], 1
        )
        return actions, torch.cat([mask, mask.new_zeros(mask.shape[0], extra)], 1)

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``adapter_config.json`` + ``adapter.safetensors`` atomically; return the folder."""
        folder = Path(directory)
        if folder.exists() and not folder.is_dir():
            raise FrtcUserError(
                f"{folder} is a file, not a folder; pass the folder to write "
                f"{CONFIG_FILE} and {WEIGHTS_FILE} into"
            )
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": FORMAT_VERSION, "config": self.config.to_json()}
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        tmp_weights = folder / (WEIGHTS_FILE + ".tmp")
        save_file(tensors, str(tmp_weights), metadata={"format": FORMAT})
        tmp_weights.chmod(0o644)  # safetensors creates owner-only files; exports are shared
        tmp_config = folder / (CONFIG_FILE + ".tmp")
        tmp_config.write_text(json.dumps(meta, indent=2) + "\n")
        tmp_weights.replace(folder / WEIGHTS_FILE)
        tmp_config.replace(folder / CONFIG_FILE)
        return folder

    @staticmethod
    def load_config(directory: str | Path) -> AdapterConfig:
        """The :class:`AdapterConfig` of an exported adapter folder (no weights read)."""
        folder = Path(directory)
        config_path, weights_path = folder / CONFIG_FILE, folder / WEIGHTS_FILE
        if not config_path.is_file() or not weights_path.is_file():
            inner = folder / "model"
            hint = (
                f"; a training run keeps it in {inner}"
                if (inner / CONFIG_FILE).is_file()
                else "; point at the folder frtc-train exported"
            )
            raise FrtcUserError(
                f"{folder} is not an adapter folder (needs {CONFIG_FILE} and {WEIGHTS_FILE}){hint}"
            )
        try:
            meta = json.loads(config_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise FrtcUserError(
                f"{config_path} is corrupt ({err}); export the adapter again"
            ) from err
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise FrtcUserError(
                f"{config_path} is not an {FORMAT} config; point at the folder frtc-train exported"
            )
        version = meta.get("version")
        if isinstance(version, int) and not isinstance(version, bool) and version > FORMAT_VERSION:
            raise FrtcUserError(
                f"{config_path} is {FORMAT} version {version}, written by a newer frtc (this one "
                f"reads version {FORMAT_VERSION}); upgrade frtc to load it"
            )
        if version != FORMAT_VERSION:
            raise FrtcUserError(
                f"{config_path} has {FORMAT} version {version!r}, not {FORMAT_VERSION}; export "
                "the adapter again"
            )
        if not isinstance(meta.get("config"), dict):
            raise FrtcUserError(f"{config_path} has no 'config' map; export the adapter again")
        try:
            return AdapterConfig.from_json(meta["config"])
        except FrtcUserError as err:
            raise FrtcUserError(f"{config_path}: {err}") from err

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, map_location: str | torch.device = "cpu"
    ) -> FutureRTCAdapter:
        """Load an adapter written by :meth:`save_pretrained` (no pickle involved), in eval mode
        as transformers' ``from_pretrained`` does (``.train()`` to fine-tune it)."""
        folder = Path(directory)
        weights_path = folder / WEIGHTS_FILE
        device = checked_device(map_location)
        adapter = cls(cls.load_config(folder))
        try:
            weights = load_file(str(weights_path), device="cpu")
        except (SafetensorError, OSError) as err:
            raise FrtcUserError(f"{weights_path} cannot be read ({err}); export it again") from err
        expected = {k: tuple(v.shape) for k, v in adapter.state_dict().items()}
        got = {k: tuple(v.shape) for k, v in weights.items()}
        if expected != got:
            wrong = sorted(k for k in expected.keys() | got.keys() if expected.get(k) != got.get(k))
            raise FrtcUserError(
                f"{weights_path} does not match its config ({len(wrong)} tensors missing or of "
                f"another shape, e.g. {wrong[:3]}); export the adapter again"
            )
        broken = [k for k, v in weights.items() if v.is_floating_point() and not v.isfinite().all()]
        if broken:
            raise FrtcUserError(
                f"{weights_path} holds non-finite values (NaN or inf) in {len(broken)} tensors, "
                f"e.g. {broken[:3]}: its training run diverged; export a checkpoint from before "
                "it diverged or retrain with a lower learning rate"
            )
        adapter.load_state_dict(weights)
        return adapter.to(device).eval()
