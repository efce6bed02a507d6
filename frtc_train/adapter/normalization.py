"""Normalisation statistics of the adapter (from the cache), kept as buffers in its weights.

They are measured on the training episodes only: the held-out episodes never shape the
normalisation the adapter is evaluated with.

Latents are normalised per channel with the cache's mean/std; states with the state
mean/std; committed actions are divided by the action std (no shift: sums of actions stay
displacements); the State Correction residual is expressed in units of the spread of the
true correction ``s[h] (-) s~`` measured on delay tuples the caller draws from the cache
(:class:`StateTuples`; the adapter task draws them with its sampler, see
:func:`frtc_train.adapter.task.state_tuples`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError
from frtc_train.adapter.rollforward import DeltaRollForward, RollForward, build_rollforward

_MIN_STD = 1e-6


class StateTuples(NamedTuple):
    """The states and actions of delay tuples (float64), what the statistics are measured on."""

    s_g: torch.Tensor  # [B, S] state at observation time g
    s_h: torch.Tensor  # [B, S] state at execution time h
    committed: torch.Tensor  # [B, d_max, A] committed actions a[g..h-1], zero-padded
    mask: torch.Tensor  # [B, d_max] True where a committed action is real


@dataclass
class AdapterStats:
    """Numbers the :class:`Normalizer` needs (numpy float arrays)."""

    latent_mean: dict[str, np.ndarray]  # camera -> [D]
    latent_std: dict[str, np.ndarray]  # camera -> [D]
    state_mean: np.ndarray  # [S]
    state_std: np.ndarray  # [S]
    action_scale: np.ndarray  # [A]
    residual_scale: np.ndarray  # [S'] spread of s[h] (-) s~


def _moments(stats: dict[str, Any], data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, std)`` from a stats.json entry, else from ``data [n, k]``."""
    if "mean" in stats and "std" in stats:
        return np.asarray(stats["mean"], np.float64), np.asarray(stats["std"], np.float64)
    x = np.asarray(data, np.float64)
    return x.mean(0), x.std(0)


def stats_from_cache(
    cache: LatentCache,
    rollforward: RollForward,
    *,
    cameras: list[str],
    tuples: StateTuples,
    episodes: list[int] | None = None,
) -> AdapterStats:
    """Statistics of the ``episodes`` (the training split; None: all); the residual on ``tuples``.

    Over the whole cache they come from ``stats.json``. Over a subset (held-out episodes left
    out) states and actions are recomputed from their rows and latents merged exactly from the
    cache's per-episode moments; a cache written before those were kept falls back to a
    subsample of the subset's rows.
    """
    every = [e.index for e in cache.manifest.episodes]
    chosen = every if episodes is None else [int(e) for e in episodes]
    stats = cache.stats() if set(chosen) == set(every) else {}
    rows = cache.rows_of(chosen)
    state_mean, state_std = _moments(stats.get("state", {}), cache.state[rows])
    _, action_std = _moments(stats.get("action", {}), cache.action[rows])
    lat_mean, lat_std = {}, {}
    for key in cameras:
        entry = stats.get("latents", {}).get(key) or cache.latent_summary(key, chosen) or {}
        sample = np.zeros((1, 1))
        if "mean" not in entry:  # an old cache: a subsample of the chosen rows
            sample = cache.latents_as_float32(key, rows[:: max(1, rows.size // 256)])
        lat_mean[key], lat_std[key] = _moments(entry, sample.reshape(-1, sample.shape[-1]))
    s_g, s_h, acts, mask = tuples
    residual = rollforward.ominus(s_h, rollforward.roll(s_g, acts, mask)).numpy()
    return AdapterStats(
        latent_mean=lat_mean,
        latent_std=lat_std,
        state_mean=state_mean,
        state_std=state_std,
        action_scale=action_std,
        residual_scale=residual.std(0),
    )


def fit_rollforward_gain(
    cache: LatentCache, rollforward: dict[str, Any], tuples: StateTuples
) -> list[float]:
    """The least-squares ``gain`` of a ``delta`` roll-forward on delay tuples of ``cache``."""
    options = {k: v for k, v in rollforward.items() if k not in ("mode", "gain")}
    mode = build_rollforward(
        rollforward["mode"], int(cache.state.shape[1]), int(cache.action.shape[1]), **options
    )
    if not isinstance(mode, DeltaRollForward):
        raise FrtcUserError(f"rollforward {mode.name}: gain: auto is for the delta mode only")
    return mode.fit_gain(*tuples)


def _floor(std: torch.Tensor) -> torch.Tensor:
    """Replace degenerate spreads (constant dims) by 1."""
    return torch.where(std > _MIN_STD, std, torch.ones_like(std))


class Normalizer(nn.Module):
    """Buffers ``latent_mean/std [n_cam, D]``, ``state_mean/std [S]``, ``action_scale [A]``,
    ``residual_scale [S']``; identity until :meth:`load_stats`."""

    latent_mean: torch.Tensor
    latent_std: torch.Tensor
    state_mean: torch.Tensor
    state_std: torch.Tensor
    action_scale: torch.Tensor
    residual_scale: torch.Tensor

    def __init__(self, n_cameras: int, dim: int, state_dim: int, action_dim: int, tangent_dim: int):
        super().__init__()
        self.register_buffer("latent_mean", torch.zeros(n_cameras, dim))
        self.register_buffer("latent_std", torch.ones(n_cameras, dim))
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_scale", torch.ones(action_dim))
        self.register_buffer("residual_scale", torch.ones(tangent_dim))

    def load_stats(self, stats: AdapterStats, cameras: list[str]) -> None:
        """Copy ``stats`` into the buffers (cameras in config order)."""

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, np.float32))

        with torch.no_grad():
            self.latent_mean.copy_(torch.stack([t(stats.latent_mean[k]) for k in cameras]))
            self.latent_std.copy_(_floor(torch.stack([t(stats.latent_std[k]) for k in cameras])))
            self.state_mean.copy_(t(stats.state_mean))
            self.state_std.copy_(_floor(t(stats.state_std)))
            self.action_scale.copy_(_floor(t(stats.action_scale)))
            self.residual_scale.copy_(_floor(t(stats.residual_scale)))

    def latent(self, z: torch.Tensor, camera: int) -> torch.Tensor:
        """``[B, T, D]`` raw -> normalised."""
        return (z - self.latent_mean[camera]) / self.latent_std[camera]

    def state(self, s: torch.Tensor) -> torch.Tensor:
        """``[B, S]`` raw -> normalised."""
        return (s - self.state_mean) / self.state_std
