"""Benchmark the DelaySampler against a raw memmap gather and a per-item decode+encode path.

Caches are synthetic (``tests/fixtures/latent_cache_factory.py``, ``values="tiled"``), written to a
temp folder: one camera at SmolVLA's latent shape (64 tokens x 960, bfloat16), episodes of
50 frames, 2,000 frames (``--quick``: 400); batch 128, d_max 20, chunk 50 (the paper's
settings). Figures, all measured in this process:

- ``gather_ratio``: the bytes/s of ``sampler.batch`` (index drawing, gathers, bfloat16
  decode to float32, torch tensors) over a bare numpy fancy-index gather of the very same
  rows from the same memmaps (target >= 0.5); also for ``latent_output="native"``.
- ``per_item_speedup``: tuples/s of the sampler on a ``pixels`` cache (8 x 8 x 48) over
  the per-item path producing the same tuples: three in-memory 480x640 JPEGs decoded with
  OpenCV and encoded with the ``pixels`` encoder per item (target >= 100x). This baseline
  is generous: it skips video seeks and uses the cheapest encoder.
- ``scaling``: the sampler on a 10x larger cache: tuples/s relative to the base cache and
  the growth of anonymous resident memory (``RssAnon``; memmapped file pages are the page
  cache, not the process's memory) over 3 x 30 batches; and, after evicting the cache's
  files from the page cache (``posix_fadvise(DONTNEED)``), cold tuples/s against a cold raw
  gather of as many rows drawn alike (the disk's random-read limit).
"""

from __future__ import annotations

import gc
import importlib.util
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from benchmarks.run import is_quick
from frtc_data.cache.format import LatentCache
from frtc_data.sampler import DelaySampler

BATCH, D_MAX, CHUNK, EP_LEN = 128, 20, 50, 50
SMOLVLA = {"observation.images.front": ((8, 8), 960, "bfloat16")}
PIXELS = {"observation.images.front": ((8, 8), 48, "float16")}


def _factory() -> Any:
    """``tests/fixtures/latent_cache_factory.py`` loaded from its file."""
    path = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "latent_cache_factory.py"
    spec = importlib.util.spec_from_file_location("frtc_latent_cache_factory", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cache(root: Path, frames: int, cameras: dict) -> LatentCache:
    lengths = [EP_LEN] * (frames // EP_LEN)
    _factory().write_latent_cache(
        root, lengths, cameras=cameras, state_dim=14, action_dim=14, values="tiled"
    )
    cache = LatentCache(root)
    for lat in cache.latents.values():  # warm the page cache: both paths read warm pages
        for lo in range(0, lat.shape[0], 1024):
            np.asarray(lat[lo : lo + 1024]).sum()
    return cache


def _rss_anon_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1])
    return 0


def _raw_gather(cache: LatentCache, idx: Any) -> int:
    """The same rows by bare numpy fancy indexing; returns the bytes read."""
    rows = np.concatenate([idx.stale_row, idx.future_row, idx.init_row])
    total = 0
    for lat in cache.latents.values():
        total += lat[rows].nbytes
    total += cache.state[rows[: 2 * rows.size // 3]].nbytes
    total += cache.action[idx.committed_rows].nbytes + cache.action[idx.chunk_rows].nbytes
    return total


def _best(fn: Any, repeats: int = 3) -> float:
    """Best wall time of ``fn()`` over ``repeats`` runs (the machine is shared)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def gather_ratio(cache: LatentCache, batches: int) -> dict[str, float]:
    """Sampler bytes/s over raw-gather bytes/s on identical rows."""
    out: dict[str, float] = {}
    for mode in ("float32", "native"):
        sampler = DelaySampler(cache, d_max=D_MAX, chunk_size=CHUNK, latent_output=mode)
        index = [sampler.indices(BATCH, s) for s in range(batches)]
        nbytes = sum(_raw_gather(cache, i) for i in index)
        raw = _best(lambda index=index: [_raw_gather(cache, i) for i in index])

        def full(sampler: DelaySampler = sampler) -> None:
            sampler.set_epoch(0)
            for _ in range(batches):
                sampler.batch(BATCH)

        t = _best(full)
        out[f"raw_gbps_{mode}"] = nbytes / raw / 1e9
        out[f"sampler_gbps_{mode}"] = nbytes / t / 1e9
        out[f"gather_ratio_{mode}"] = raw / t
        out[f"tuples_per_s_{mode}"] = batches * BATCH / t
    return out


def _jpegs(n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(n):
        small = rng.integers(0, 255, size=(30, 40, 3), dtype=np.uint8)
        image = cv2.resize(small, (640, 480), interpolation=cv2.INTER_CUBIC)
        frames.append(cv2.imencode(".jpg", image)[1].tobytes())
    return frames


def per_item_tuples_per_s(cache: LatentCache, items: int) -> float:
    """Tuples/s of decode-3-JPEGs + pixels-encode + state/action reads, one item at a time."""
    from frtc_data.encoders.base import build_encoder

    encoder = build_encoder("pixels")
    jpegs = _jpegs(64)
    sampler = DelaySampler(cache, d_max=D_MAX, chunk_size=CHUNK)
    idx = sampler.indices(items, 0)
    start = time.perf_counter()
    for b in range(items):
        rows = (idx.stale_row[b], idx.future_row[b], idx.init_row[b])
        frames = [cv2.imdecode(np.frombuffer(jpegs[r % 64], np.uint8), cv2.IMREAD_COLOR)
                  for r in rows]  # fmt: skip
        rgb = torch.from_numpy(np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames]))
        encoder.encode(rgb, "observation.images.front")
        np.asarray(cache.state[[rows[0], rows[1]]])
        np.asarray(cache.action[idx.committed_rows[b]])
        np.asarray(cache.action[idx.chunk_rows[b]])
    return items / (time.perf_counter() - start)


def scaling(small: LatentCache, large: LatentCache, batches: int) -> dict[str, float]:
    """Tuples/s and anonymous-RSS growth on the base and the 10x cache."""
    out: dict[str, float] = {}
    for name, cache in (("base", small), ("large", large)):
        sampler = DelaySampler(cache, d_max=D_MAX, chunk_size=CHUNK, seed=1)
        sampler.batch(BATCH)
        before = _rss_anon_kib()

        def run(sampler: DelaySampler = sampler) -> None:
            for _ in range(batches):
                sampler.batch(BATCH)

        out[f"{name}_tuples_per_s"] = batches * BATCH / _best(run)
        out[f"{name}_rss_anon_growth_mib"] = (_rss_anon_kib() - before) / 1024
        out[f"{name}_cache_gib"] = sum(p.stat().st_size for p in cache.root.rglob("*.npy")) / 2**30
    out["large_over_base_tuples"] = out["large_tuples_per_s"] / out["base_tuples_per_s"]
    return out


def _evict(root: Path) -> None:
    """Drop the cache's files from the page cache (fsync first: dirty pages stay cached)."""
    for path in root.rglob("*.npy"):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def cold(root: Path, batches: int) -> dict[str, float]:
    """Sampler vs raw gather, each from a freshly evicted page cache and on its own rows.

    Different rows (other seeds) for the two runs, raw first: a disk cache below the VM
    then cannot favour the sampler.
    """
    gc.collect()
    _evict(root)
    cache = LatentCache(root)
    other = DelaySampler(cache, d_max=D_MAX, chunk_size=CHUNK, seed=3)
    index = [other.indices(BATCH, s) for s in range(batches)]
    start = time.perf_counter()
    nbytes = sum(_raw_gather(cache, i) for i in index)
    t_raw = time.perf_counter() - start
    del cache, other
    gc.collect()
    _evict(root)
    sampler = DelaySampler(LatentCache(root), d_max=D_MAX, chunk_size=CHUNK, seed=2)
    start = time.perf_counter()
    for _ in range(batches):
        sampler.batch(BATCH)
    t_sampler = time.perf_counter() - start
    return {
        "cold_sampler_tuples_per_s": batches * BATCH / t_sampler,
        "cold_raw_gather_mbps": nbytes / t_raw / 1e6,
        "cold_over_raw": t_raw / t_sampler,
    }


def main() -> dict[str, Any]:
    """Run all three measurements; print and return the figures."""
    frames = 400 if is_quick() else 2000
    batches = 5 if is_quick() else 20
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="frtc-bench-sampler-") as tmp:
        base = _cache(Path(tmp) / "smolvla", frames, SMOLVLA)
        gather = gather_ratio(base, batches)
        pixels = _cache(Path(tmp) / "pixels", frames, PIXELS)
        pix_rate = gather_ratio(pixels, batches)["tuples_per_s_float32"]
        item_rate = per_item_tuples_per_s(pixels, 100 if is_quick() else 300)
        large = _cache(Path(tmp) / "large", frames * 10, SMOLVLA)
        scale = scaling(base, large, 30 if not is_quick() else 5)
        root = large.root
        del large
        scale.update(cold(root, 10 if not is_quick() else 3))
    result: dict[str, Any] = {
        **gather,
        "pixels_sampler_tuples_per_s": pix_rate,
        "per_item_tuples_per_s": item_rate,
        "per_item_speedup": pix_rate / item_rate,
        "smolvla_sampler_over_per_item_pixels": gather["tuples_per_s_float32"] / item_rate,
        **scale,
        "frames": frames,
        "batch": BATCH,
    }
    print(f"sampler (SmolVLA-shape bf16 cache, {frames} frames, batch {BATCH}, d_max {D_MAX}):")
    for mode in ("float32", "native"):
        print(
            f"  {mode:>7}: {result[f'sampler_gbps_{mode}']:.2f} GB/s vs raw gather "
            f"{result[f'raw_gbps_{mode}']:.2f} GB/s -> ratio {result[f'gather_ratio_{mode}']:.2f} "
            f"(target >= 0.5), {result[f'tuples_per_s_{mode}']:.0f} tuples/s"
        )
    print(
        f"  per-item JPEG decode + pixels encode: {item_rate:.0f} tuples/s; sampler on the same "
        f"pixels latents {pix_rate:.0f} tuples/s -> {result['per_item_speedup']:.0f}x "
        "(target >= 100x)"
    )
    print(
        f"  10x cache ({scale['large_cache_gib']:.2f} GiB): {scale['large_tuples_per_s']:.0f} "
        f"tuples/s ({scale['large_over_base_tuples']:.2f}x base); RssAnon growth "
        f"{scale['base_rss_anon_growth_mib']:.1f} MiB base, "
        f"{scale['large_rss_anon_growth_mib']:.1f} MiB large"
    )
    print(
        f"  10x cache, cold page cache: {scale['cold_sampler_tuples_per_s']:.0f} tuples/s, "
        f"{scale['cold_over_raw']:.2f}x a cold raw gather of as many rows "
        f"({scale['cold_raw_gather_mbps']:.0f} MB/s: the disk's random-read rate here)"
    )
    return result


if __name__ == "__main__":
    main()
