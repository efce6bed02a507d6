"""Build tiny latent caches in the ``frtc_data.cache.format`` layout (for tests and benchmarks).

``values="index"`` makes every number tell where it came from (exact-index tests):
    latents[cam][row, t, :] = [row, t, camera number, 0, ...]
    state[row] = [row, 100 * episode, frame, 0, ...]; action[row] = [row + 0.5, frame, 0, ...]
``values="random"`` fills latents, states and actions with seeded normal noise;
``values="tiled"`` repeats one random block of 4096 latent rows (fast, for benchmarks).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from frtc_data.cache.format import (
    TASK_INDEX,
    CacheManifest,
    CameraSpec,
    EpisodeSpan,
    float32_to_bfloat16_bits,
    latent_path,
    storage_dtype,
    write_manifest,
)
from frtc_data.encoders.identity import EncoderIdentity

DEFAULT_CAMERAS = {"observation.images.front": ((2, 3), 4, "float16")}


def _stats(x: np.ndarray) -> dict[str, list[float]]:
    flat = x.reshape(-1, x.shape[-1]).astype(np.float64)
    return {
        "mean": flat.mean(0).tolist(),
        "std": flat.std(0).tolist(),
        "min": flat.min(0).tolist(),
        "max": flat.max(0).tolist(),
    }


def _encode(values: np.ndarray, dtype: str) -> np.ndarray:
    return float32_to_bfloat16_bits(values) if dtype == "bfloat16" else values.astype(np.float16)


def write_latent_cache(
    root: Path,
    lengths: Sequence[int],
    *,
    cameras: dict[str, tuple[tuple[int, int], int, str]] | None = None,
    state_dim: int = 3,
    action_dim: int = 2,
    values: str = "index",
    seed: int = 0,
    episode_ids: Sequence[int] | None = None,
    encoder: EncoderIdentity | None = None,
    tasks: Sequence[str] | None = None,
) -> Path:
    """Write a complete cache of episodes with ``lengths`` frames under ``root``; return it.

    ``encoder``: the identity recorded in the manifest (default: a ``pixels`` one);
    ``tasks``: one instruction per episode (default: a cache without tasks, as written before
    tasks were recorded).
    """
    cameras = DEFAULT_CAMERAS if cameras is None else cameras
    root = Path(root)
    (root / "latents").mkdir(parents=True, exist_ok=True)
    ids = list(range(len(lengths))) if episode_ids is None else list(episode_ids)
    episode = np.concatenate(
        [np.full(n, e, dtype=np.int64) for e, n in zip(ids, lengths, strict=True)]
    )
    frame = np.concatenate([np.arange(n, dtype=np.int64) for n in lengths])
    n_rows = int(sum(lengths))
    rows = np.arange(n_rows, dtype=np.float32)
    rng = np.random.default_rng(seed)
    if values == "index":
        state = np.zeros((n_rows, state_dim), np.float32)
        state[:, 0], state[:, 1], state[:, 2] = rows, 100.0 * episode, frame
        action = np.zeros((n_rows, action_dim), np.float32)
        action[:, 0], action[:, 1] = rows + 0.5, frame
    else:
        state = rng.normal(size=(n_rows, state_dim)).astype(np.float32)
        action = rng.normal(size=(n_rows, action_dim)).astype(np.float32)
    specs, latent_stats = [], {}
    for number, (key, (grid, dim, dtype)) in enumerate(cameras.items()):
        tokens = grid[0] * grid[1]
        path = latent_path(root, key)
        out = np.lib.format.open_memmap(
            path, mode="w+", dtype=storage_dtype(dtype), shape=(n_rows, tokens, dim)
        )
        for lo in range(0, n_rows, 4096):  # chunked: large synthetic caches stay in bounds
            hi = min(n_rows, lo + 4096)
            if values == "index":
                block = np.zeros((hi - lo, tokens, dim), np.float32)
                block[:, :, 0] = rows[lo:hi, None]
                block[:, :, 1] = np.arange(tokens)[None, :]
                block[:, :, 2 % dim] = number if dim > 2 else block[:, :, 2 % dim]
            elif values == "tiled":  # fast for large benchmark caches: one random block repeated
                if lo == 0:
                    tile = rng.normal(size=(min(n_rows, 4096), tokens, dim)).astype(np.float32)
                block = tile[: hi - lo]
            else:
                block = rng.normal(size=(hi - lo, tokens, dim)).astype(np.float32)
            out[lo:hi] = _encode(block, dtype)
        out.flush()
        stored = np.asarray(out[:: max(1, n_rows // 512)])
        if dtype == "bfloat16":
            sample = (stored.astype(np.uint32) << 16).view(np.float32)
        else:
            sample = stored.astype(np.float32)
        latent_stats[key] = _stats(sample)
        specs.append(CameraSpec(key=key, grid=list(grid), dim=dim, dtype=dtype))
        del out
    np.save(root / "state.npy", state)
    np.save(root / "action.npy", action)
    np.save(root / "episode_index.npy", episode)
    np.save(root / "frame_index.npy", frame)
    task_list: list[str] = []
    if tasks is not None:
        task_list = list(dict.fromkeys(tasks))
        per_episode = [task_list.index(t) for t in tasks]
        task_index = np.concatenate(
            [np.full(n, i, np.int64) for i, n in zip(per_episode, lengths, strict=True)]
        )
        np.save(root / TASK_INDEX, task_index)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(int)
    manifest = CacheManifest(
        encoder=encoder or EncoderIdentity(name="pixels", config={}, weights_sha256=""),
        dataset_fingerprint="test",
        fps=10.0,
        cameras=specs,
        episodes=[
            EpisodeSpan(index=e, start=int(s), length=int(n))
            for e, s, n in zip(ids, starts, lengths, strict=True)
        ],
        complete_episodes=ids,
        state_dim=state_dim,
        action_dim=action_dim,
        tasks=task_list,
    )
    write_manifest(root, manifest)
    stats = {"state": _stats(state), "action": _stats(action), "latents": latent_stats}
    (root / "stats.json").write_text(json.dumps(stats))
    return root
