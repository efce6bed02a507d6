"""Delay-augmented training tuples from a latent cache (DESIGN.md, "Conventions", "Sampler").

For every tuple: ``d ~ U[1, d_max]``, then a handoff ``h ~ U[d, L-1]`` drawn uniformly among
all (episode, h) pairs valid for that ``d`` (so an episode is chosen in proportion to its
valid handoffs, and episodes with ``L <= d`` are skipped for that ``d``). The stale step is
``g = h - d``; the committed actions are ``a[g..h-1]``; the future chunk is ``a[h..h+H-1]``,
padded past the episode end with the episode's last action and flagged in ``chunk_pad``.

Batch ``b`` of epoch ``e`` on rank ``r`` is a pure function of ``(seed, e, r, b)``; ranks draw
from disjoint shards (handoffs with ``h % world_size == rank``). All gathers are vectorised
numpy fancy indexing on the memmaps; bfloat16 latents are decoded.
"""

from __future__ import annotations

import operator
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from frtc_data.cache.format import LatentCache, completed_episodes
from frtc_data.encoders.identity import EncoderIdentity, identity_differences
from frtc_data.errors import FrtcUserError, did_you_mean

LATENT_OUTPUTS = ("float32", "native")
CAMERA_PREFIX = "observation.images."  # ``front`` names ``observation.images.front``


@dataclass
class TupleIndex:
    """Row indices of one batch (all numpy int64 / bool, rows of the cache arrays).

    episode: [B] dataset episode index;  delay: [B] d;  handoff: [B] h within its episode
    stale_row, future_row, init_row: [B];  committed_rows, committed_mask: [B, d_max]
    chunk_rows, chunk_pad: [B, H]
    """

    episode: np.ndarray
    delay: np.ndarray
    handoff: np.ndarray
    stale_row: np.ndarray
    future_row: np.ndarray
    init_row: np.ndarray
    committed_rows: np.ndarray
    committed_mask: np.ndarray
    chunk_rows: np.ndarray
    chunk_pad: np.ndarray


class BufferPool:
    """Output arrays reused once nothing refers to them any more.

    A fresh 100 MB batch costs more in page faults than the gather itself; an array whose
    only owner is the pool (no tensor or view of it is alive) is handed out again.
    """

    def __init__(self, per_shape: int = 3) -> None:
        self.per_shape = per_shape
        self._arrays: dict[tuple[Any, ...], list[np.ndarray]] = {}

    def get(self, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        """An uninitialised array of ``shape``/``dtype`` that no live tensor shares."""
        pool = self._arrays.setdefault((shape, dtype.str), [])
        for arr in pool:
            if sys.getrefcount(arr) <= 3:  # the pool's list, ``arr`` and the call itself
                return arr
        arr = np.empty(shape, dtype)
        if len(pool) < self.per_shape:
            pool.append(arr)
        return arr


def decode_rows(
    memmap: np.ndarray,
    rows: np.ndarray,
    dest: np.ndarray,
    *,
    bf16: bool,
    scratch: dict[tuple[Any, ...], np.ndarray],
    block: int = 4,
) -> None:
    """``dest[i] = float32(memmap[rows[i]])`` in cache-sized blocks (gather + decode fused).

    ``memmap`` holds float16 or bfloat16 bits (uint16); ``dest`` is float32 ``[n, T, D]``.
    """
    key = (block, *memmap.shape[1:], memmap.dtype.str)
    if key not in scratch:
        scratch[key] = np.empty((block, *memmap.shape[1:]), memmap.dtype)
    buf = scratch[key]
    for lo in range(0, rows.size, block):
        part = rows[lo : lo + block]
        tmp = buf[: part.size]
        np.take(memmap, part, axis=0, out=tmp, mode="clip")  # "clip": unbuffered
        src = (
            torch.from_numpy(tmp.view(np.int16)).view(torch.bfloat16)
            if bf16
            else torch.from_numpy(tmp)
        )
        torch.from_numpy(dest[lo : lo + part.size]).copy_(src)  # vectorised upcast


def _integer(name: str, value: Any, low: int) -> int:
    """``value`` as an int ``>= low``; ``ValueError`` naming it otherwise (1.5, "2", True)."""
    number: int | None = None
    if isinstance(value, (float, np.floating)):
        number = int(value) if float(value).is_integer() else None
    elif not isinstance(value, (bool, np.bool_)):
        try:
            number = operator.index(value)  # int, numpy and 0-d torch integers
        except TypeError:
            number = None
    if number is None or number < low:
        kind = "a positive integer" if low == 1 else f"an integer >= {low}"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return number


def _positive(name: str, value: Any) -> int:
    return _integer(name, value, 1)


def _camera_keys(cache: LatentCache, cameras: Sequence[str] | str | None) -> list[str]:
    """The cache's camera keys for ``cameras`` (keys or short names such as ``front``)."""
    if cameras is None:
        return cache.cameras
    names = [cameras] if isinstance(cameras, str) else list(cameras)
    if not names:
        raise ValueError(
            f"cameras is empty: name at least one of {', '.join(cache.cameras)} (or pass None "
            "for all)"
        )
    short = {key.removeprefix(CAMERA_PREFIX): key for key in cache.cameras}
    keys = []
    for name in names:
        # a cache key is itself, even where it is another camera's short name too (a dataset
        # with cameras ``front`` and ``observation.images.front``)
        key = name if name in cache.cameras or not isinstance(name, str) else short.get(name, name)
        if key not in cache.cameras:
            hint = did_you_mean(str(name), [*cache.cameras, *short])
            raise FrtcUserError(
                f"camera {name!r} is not in the latent cache {cache.root}{hint}; it has: "
                f"{', '.join(cache.cameras)}"
            )
        if key not in keys:
            keys.append(key)
    return keys


class DelaySampler:
    """Draw batches of delay-augmented tuples from a :class:`LatentCache`.

    ``batch(B)`` returns a dict of torch tensors:
        z_stale, z_future, z_init: dict camera -> [B, T, D] (float32, or the stored dtype
            as torch float16/bfloat16 with ``latent_output="native"``)
        s_stale, s_future: [B, S] float32
        actions_committed: [B, d_max, A] float32 (zeros where not committed)
        committed_mask: [B, d_max] bool (first ``d`` True)
        delay: [B] int64;  chunk_future: [B, H, A] float32;  chunk_pad: [B, H] bool
        episode_index: [B] int64 (dataset episode);  frame_index: [B] int64 (h in its episode)
        task: B strings, the language instruction of each tuple (of its handoff frame ``h``;
            ``""`` for a cache written without tasks)
    """

    def __init__(
        self,
        cache: LatentCache | str | Path,
        *,
        d_max: int,
        chunk_size: int,
        episodes: Sequence[int] | None = None,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        cameras: Sequence[str] | str | None = None,
        latent_output: str = "float32",
    ) -> None:
        self.cache = cache if isinstance(cache, LatentCache) else LatentCache(cache)
        self.d_max = _positive("d_max", d_max)
        self.chunk_size = _positive("chunk_size", chunk_size)
        self.world_size = _positive("world_size", world_size)
        bad_rank = ValueError(f"rank must be in [0, {self.world_size}) (an integer), got {rank!r}")
        try:
            rank = _integer("rank", rank, 0)
        except ValueError:
            raise bad_rank from None
        if rank >= self.world_size:
            raise bad_rank
        if latent_output not in LATENT_OUTPUTS:
            raise ValueError(
                f"latent_output must be one of {LATENT_OUTPUTS}, got {latent_output!r}"
            )
        self.seed = _integer("seed", seed, 0)
        self.rank, self.latent_output = int(rank), latent_output
        self.cameras = _camera_keys(self.cache, cameras)
        self._set_episodes(episodes)
        self._build_tables()
        self._pool = BufferPool()
        self._scratch: dict[tuple[Any, ...], np.ndarray] = {}
        self.epoch = 0
        self.step = 0

    def _set_episodes(self, episodes: Sequence[int] | None) -> None:
        spans = {e.index: e for e in self.cache.manifest.episodes}
        if not spans:
            raise FrtcUserError(
                f"the latent cache {self.cache.root} has no episodes: build it from a dataset "
                "with episodes"
            )
        if isinstance(episodes, (int, np.integer, str)) or (
            episodes is not None and not hasattr(episodes, "__iter__")
        ):
            raise ValueError(f"episodes must be a list of episode indices, got {episodes!r}")
        chosen = (
            sorted(spans) if episodes is None else [_integer("episode", e, 0) for e in episodes]
        )
        missing = [e for e in chosen if e not in spans]
        if missing:
            raise FrtcUserError(
                f"episode {missing[0]} is not in the latent cache {self.cache.root} (it has "
                f"{len(spans)} episodes, indices {min(spans)}..{max(spans)}); fix the split"
            )
        if len(set(chosen)) != len(chosen) or not chosen:
            raise FrtcUserError(f"the episode list must be non-empty and unique, got {chosen[:10]}")
        if not self.cache.manifest.is_complete:  # opened with require_complete=False
            done = completed_episodes(self.cache.root)
            unwritten = [e for e in chosen if e not in done]
            if unwritten:
                raise FrtcUserError(
                    f"{len(unwritten)} of the chosen episodes of latent cache {self.cache.root} "
                    f"are not written yet, e.g. {unwritten[:5]} (their latents are not there): "
                    "finish the cache with 'frtc-data cache-latents', or pass episodes= of "
                    "written ones only"
                )
        self.episodes = chosen
        self._ep_index = np.array(chosen, dtype=np.int64)
        self._ep_start = np.array([spans[e].start for e in chosen], dtype=np.int64)
        self._ep_len = np.array([spans[e].length for e in chosen], dtype=np.int64)

    def _build_tables(self) -> None:
        """Per delay ``d`` and episode: first handoff of this rank and its handoff count."""
        d = np.arange(1, self.d_max + 1, dtype=np.int64)[:, None]  # [d_max, 1]
        w, r = self.world_size, self.rank
        first = d + np.mod(r - d, w)  # smallest h >= d with h % w == r
        last = self._ep_len[None, :] - 1
        count = np.where(first <= last, (last - first) // w + 1, 0)  # [d_max, E]
        self._first, self._count = np.broadcast_to(first, count.shape).copy(), count
        self.handoffs_per_delay = count.sum(1)  # [d_max]
        if (self.handoffs_per_delay == 0).any():
            raise FrtcUserError(self._too_short(int(np.argmax(self.handoffs_per_delay == 0)) + 1))
        cum = np.cumsum(count, axis=1)
        self._big = int(cum[:, -1].max()) + 1
        self._cum_flat = (cum + self._big * np.arange(self.d_max)[:, None]).ravel()
        self._cum = cum

    def _too_short(self, bad: int) -> str:
        """Why no handoff has delay ``bad`` (the smallest such delay) and what to change: the
        episodes, ``d_max``, or the number of processes sharding them."""
        w, r, n = self.world_size, self.rank, self._ep_len.size
        longest = int(self._ep_len.max())
        which = "the only chosen episode" if n == 1 else f"the longest of the {n} chosen episodes"
        frames = f"{longest} frame{'s' if longest != 1 else ''}"
        chosen = f"{which} of latent cache {self.cache.root} has {frames}"
        if longest <= 1:  # not even d = 1 fits, whatever d_max or the number of processes
            return (
                f"no episode is long enough for a delay: {chosen}, and a delay d needs an "
                f"episode of more than d frames (d_max {self.d_max}: at least {self.d_max + 1}); "
                "choose other episodes or add longer episodes"
            )
        lower = f"use d_max <= {bad - 1} (data.d_max in a recipe)"
        if bad >= longest:  # too long a delay for one process too
            return (
                f"d_max {self.d_max} is too large for these episodes: {chosen}, and a delay d "
                f"needs more than d frames; {lower} or add longer episodes"
            )
        # only sharding leaves this rank without delay ``bad``
        problem = (
            f"rank {r} of {w} processes has no handoff at all"
            if bad == 1
            else f"d_max {self.d_max} is too large for these episodes on {w} processes: rank {r} "
            f"has no handoff with delay {bad}"
        )
        return (
            f"{problem} (each rank draws only handoffs h with h % {w} == its rank, and "
            f"{chosen}); run on fewer processes, "
            + (f"{lower}, " if bad > 1 else "")
            + "or add longer episodes"
        )

    def set_epoch(self, epoch: int) -> None:
        """Start epoch ``epoch`` at its first batch."""
        self.epoch, self.step = _integer("epoch", epoch, 0), 0

    def indices(self, batch_size: int, step: int, epoch: int | None = None) -> TupleIndex:
        """Row indices of batch ``step`` of ``epoch`` (default: the current one); pure."""
        batch_size = _positive("batch_size", batch_size)
        ep = self.epoch if epoch is None else _integer("epoch", epoch, 0)
        step = _integer("step", step, 0)
        rng = np.random.default_rng([self.seed, ep, self.rank, step])
        delay = rng.integers(1, self.d_max + 1, size=batch_size)
        k = rng.integers(0, self.handoffs_per_delay[delay - 1])
        flat = np.searchsorted(self._cum_flat, k + self._big * (delay - 1), side="right")
        e = flat - (delay - 1) * self._ep_len.size
        before = self._cum[delay - 1, e] - self._count[delay - 1, e]
        h = self._first[delay - 1, e] + (k - before) * self.world_size
        start, length = self._ep_start[e], self._ep_len[e]
        g = h - delay
        steps = np.arange(self.d_max)
        mask = steps[None, :] < delay[:, None]
        committed = start[:, None] + np.where(mask, g[:, None] + steps, g[:, None])
        t = h[:, None] + np.arange(self.chunk_size)[None, :]
        pad = t > (length - 1)[:, None]
        chunk = start[:, None] + np.minimum(t, (length - 1)[:, None])
        return TupleIndex(
            episode=self._ep_index[e], delay=delay, handoff=h, stale_row=start + g,
            future_row=start + h, init_row=start, committed_rows=committed,
            committed_mask=mask, chunk_rows=chunk, chunk_pad=pad,
        )  # fmt: skip

    def _latents(self, key: str, rows: np.ndarray) -> torch.Tensor:
        """Gather ``rows`` of one camera: ``[n] -> [n, T, D]`` torch (see class doc)."""
        memmap = self.cache.latents[key]
        bf16 = self.cache.camera(key).dtype == "bfloat16"
        if self.latent_output == "native":
            raw = self._pool.get((rows.size, *memmap.shape[1:]), memmap.dtype)
            np.take(memmap, rows, axis=0, out=raw, mode="clip")
            out = torch.from_numpy(raw.view(np.int16) if bf16 else raw)
            return out.view(torch.bfloat16) if bf16 else out
        dest = self._pool.get((rows.size, *memmap.shape[1:]), np.dtype(np.float32))
        decode_rows(memmap, rows, dest, bf16=bf16, scratch=self._scratch)
        return torch.from_numpy(dest)

    def gather(self, index: TupleIndex) -> dict[str, Any]:
        """Read the rows of ``index`` from the memmaps into a batch dict (see class doc)."""
        n = index.stale_row.size
        rows = np.concatenate([index.stale_row, index.future_row, index.init_row])
        z_stale, z_future, z_init = {}, {}, {}
        for key in self.cameras:
            lat = self._latents(key, rows)
            z_stale[key], z_future[key], z_init[key] = lat[:n], lat[n : 2 * n], lat[2 * n :]
        state = torch.from_numpy(np.asarray(self.cache.state[rows[: 2 * n]], dtype=np.float32))
        committed = np.asarray(self.cache.action[index.committed_rows], dtype=np.float32)
        committed *= index.committed_mask[..., None]
        chunk = np.asarray(self.cache.action[index.chunk_rows], dtype=np.float32)
        return {
            "z_stale": z_stale,
            "z_future": z_future,
            "z_init": z_init,
            "s_stale": state[:n],
            "s_future": state[n:],
            "actions_committed": torch.from_numpy(committed),
            "committed_mask": torch.from_numpy(index.committed_mask),
            "delay": torch.from_numpy(index.delay.astype(np.int64)),
            "chunk_future": torch.from_numpy(chunk),
            "chunk_pad": torch.from_numpy(index.chunk_pad),
            "episode_index": torch.from_numpy(index.episode.astype(np.int64)),
            "frame_index": torch.from_numpy(index.handoff.astype(np.int64)),
            "task": self.cache.task_of(index.future_row),
        }

    def draw(self, batch_size: int, step: int, epoch: int | None = None) -> dict[str, Any]:
        """Batch ``step`` of ``epoch`` without moving the sampler's position."""
        return self.gather(self.indices(batch_size, step, epoch))

    def batch(self, batch_size: int) -> dict[str, Any]:
        """The next batch of the current epoch."""
        out = self.draw(batch_size, self.step)
        self.step += 1
        return out

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the reusable buffers (the cache pickles as its folder)."""
        state = dict(self.__dict__)
        state["_pool"], state["_scratch"] = BufferPool(), {}
        return state

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the exact same stream."""
        return {
            "seed": self.seed,
            "epoch": self.epoch,
            "step": self.step,
            "rank": self.rank,
            "world_size": self.world_size,
            "d_max": self.d_max,
            "chunk_size": self.chunk_size,
            "episodes": list(self.episodes),
            "cache": cache_identity(self.cache),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`; the stream layout must match."""
        for key in ("seed", "rank", "world_size", "d_max", "chunk_size", "episodes"):
            mine = self.state_dict()[key]
            if state.get(key) != mine:
                raise ValueError(
                    f"sampler state has {key}={state.get(key)!r} but this sampler has {mine!r}"
                )
        saved = state.get("cache")  # None: a state written before the cache was recorded
        if saved is not None:
            differs = cache_differences(saved, cache_identity(self.cache))
            if differs:
                raise ValueError(
                    f"sampler state was drawn from another latent cache than "
                    f"{self.cache.root} (they differ in {', '.join(differs)}): the weights "
                    "were learnt on that cache's latents and statistics"
                )
        self.epoch = _integer("sampler state epoch", state.get("epoch"), 0)
        self.step = _integer("sampler state step", state.get("step"), 0)


def cache_identity(cache: LatentCache) -> dict[str, Any]:
    """What a sampler's tuples are drawn from, wherever the cache folder lives: the dataset
    fingerprint, the state and action features and the encoder identity (JSON-able)."""
    manifest = cache.manifest
    return {
        "dataset_fingerprint": manifest.dataset_fingerprint,
        "state_key": manifest.state_key,
        "action_key": manifest.action_key,
        "encoder": manifest.encoder.to_json(),
    }


def cache_differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What makes two :func:`cache_identity` values different caches (empty when the same
    data and an interchangeable encoder: the compute dtype does not count)."""
    out = [
        label
        for key, label in (
            ("dataset_fingerprint", "dataset"), ("state_key", "state key"),
            ("action_key", "action key"),
        )
        if a.get(key) != b.get(key)
    ]  # fmt: skip
    encoders = [EncoderIdentity.from_json(x["encoder"]) for x in (a, b)]
    out += [f"encoder {d}" for d in identity_differences(*encoders)]
    return out
