"""Benchmark ``frtc-data cache-latents`` against encoder-only passes and the naive loop.

Dataset: the test factory's synthetic LeRobot v3 dataset (``tests/fixtures/dataset_factory.py``,
written by LeRobot's own writer, h264 video): two 96x96 cameras at 10 fps, 12 episodes of
60 frames (``--quick``: 4 x 30). For each encoder (``demo`` with its default config and
random weights, ``pixels``) one process measures, on the same frames:

- ``cache``: :func:`frtc_data.cache.build.build_cache` (what the verb runs): camera
  frames/s of its decode + encode + write loop, and of the whole call (setup included);
- ``encoder_only``: the same batches (per episode, ``--batch-size`` 64) already decoded
  in memory, through ``encoder.encode`` alone, with the process's torch threads.
  ``cache / encoder_only`` is the figure of merit (target >= 0.9: decoding hidden behind
  compute);
- ``encoder_only_cache_threads``: the same, with the thread count the cache loop gives a
  CPU encoder (one core left to decoding, :func:`frtc_data.cache.pipeline.core_budget`).
  On a shared machine fewer threads can be faster (intra-op threads wait for each other),
  so this is the like-for-like reference: ``cache_vs_encoder_only_cache_threads``;
- ``decode_only``: sequential decoding alone (the other bound of the pipeline;
  ``cache_vs_slower_stage`` compares with the slower of the two stages: for ``pixels`` the
  encoder is nearly free and decoding is the limit);
- ``encoder_share_of_cache_cpu``: the encoder-only pass's process CPU time over the cache
  loop's (all threads): the part of the loop's work that is encoding, independent of the
  machine's load. On a CPU-only machine whose cores the encoder already fills, this bounds
  ``cache / encoder_only``; with the encoder on a GPU, decoding overlaps for real;
- ``naive``: random ``LeRobotDataset`` items decoded and encoded one at a time (a sample
  of items), the loop a user would otherwise write. ``cache / naive`` is the speed-up.

Encoder-only (both thread counts) and cache passes alternate five times; frames/s are the
best pass and the ratios are medians of the five adjacent-pass ratios (robust to a shared
machine's load, reported as ``load_average_1min``). Run:
``python -m benchmarks.run cache`` (``--quick`` to try a change).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.run import is_quick

CAMERAS = {"front": (96, 96), "wrist": (96, 96)}
BATCH = 64
NAIVE_ITEMS = 120
REPEATS = 5


def _factory() -> Any:
    """The test-suite dataset factory, loaded from its file."""
    path = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "dataset_factory.py"
    spec = importlib.util.spec_from_file_location("frtc_dataset_factory", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _decode_all(source: Any) -> tuple[dict[str, list[torch.Tensor]], float]:
    """Per camera, one uint8 tensor per episode; and the seconds it took."""
    from frtc_data.video import VideoDecoders

    decoders = VideoDecoders()
    started = time.perf_counter()
    frames: dict[str, list[torch.Tensor]] = {k: [] for k in source.camera_keys}
    for episode in source.episodes:
        for key in source.camera_keys:
            span = episode.videos[key]
            decoded = decoders.episode(key, span.path, span.from_ts, episode.length, source.fps)
            frames[key].append(torch.from_numpy(np.stack(list(decoded))))
    seconds = time.perf_counter() - started
    decoders.close()
    return frames, seconds


def _encoder_only(encoder: Any, frames: dict[str, list[torch.Tensor]]) -> tuple[float, float]:
    """(wall, process CPU) seconds to encode every frame in the cache's batches."""
    started, cpu = time.perf_counter(), time.process_time()
    for key, episodes in frames.items():
        for episode in episodes:
            for first in range(0, len(episode), BATCH):
                encoder.encode(episode[first : first + BATCH], key)
    return time.perf_counter() - started, time.process_time() - cpu


def _naive(dataset: Path, encoder: Any, items: int) -> tuple[float, int]:
    """(seconds, camera frames) for random LeRobotDataset items encoded one by one."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("frtc/bench", root=dataset, video_backend="pyav", return_uint8=True)
    keys = ds.meta.video_keys
    order = np.random.default_rng(0).permutation(len(ds))[:items]
    started = time.perf_counter()
    for index in order:
        item = ds[int(index)]
        for key in keys:
            encoder.encode(item[key].permute(1, 2, 0)[None], key)
    return time.perf_counter() - started, len(order) * len(keys)


def _encoder(name: str, workdir: Path, cameras: list[str]) -> tuple[Any, Path | None]:
    from frtc_data.encoders.base import build_encoder
    from frtc_data.encoders.demo import DemoEncoderConfig, DemoEncoderNet, save_demo_encoder

    if name == "pixels":
        return build_encoder("pixels"), None
    torch.manual_seed(0)
    checkpoint = save_demo_encoder(
        DemoEncoderNet(DemoEncoderConfig(cameras=cameras)), workdir / "enc"
    )
    return build_encoder("demo", checkpoint), checkpoint


def _cache_threads() -> int:
    """Torch threads of a CPU encoder inside the cache loop."""
    from frtc_data.cache.pipeline import core_budget

    with core_budget(torch.device("cpu")):
        return torch.get_num_threads()


def _bench_encoder(name: str, dataset: Path, workdir: Path, source: Any) -> dict[str, Any]:
    from frtc_data.cache.build import CacheRequest, build_cache

    encoder, checkpoint = _encoder(name, workdir, source.camera_keys)
    frames, decode_s = _decode_all(source)
    total = sum(len(e) for eps in frames.values() for e in eps)
    threads, cache_threads = torch.get_num_threads(), _cache_threads()
    loop_fps, run_fps = 0.0, 0.0
    best: dict[str, float] = {"default": 0.0, "cache": 0.0}
    ratios: dict[str, list[float]] = {"default": [], "cache": []}
    cpu_ratios: dict[str, list[float]] = {"default": [], "cache": []}
    for repeat in range(REPEATS):
        passes = {}
        for label, count in (("default", threads), ("cache", cache_threads)):
            torch.set_num_threads(count)
            passes[label] = _encoder_only(encoder, frames)
        torch.set_num_threads(threads)
        out = workdir / f"cache-{name}-{repeat}"
        request = CacheRequest(
            dataset,
            name,
            out,
            checkpoint=checkpoint,
            batch_size=BATCH,
            device="cpu",
            progress=False,
        )
        report = build_cache(request)
        assert report.frames_encoded == total
        for label, (wall, cpu) in passes.items():
            # adjacent passes: about the same machine load
            ratios[label].append(report.frames_per_second * wall / total)
            cpu_ratios[label].append(cpu / report.encode_cpu_seconds)
            best[label] = max(best[label], total / wall)
        loop_fps = max(loop_fps, report.frames_per_second)
        run_fps = max(run_fps, total / report.seconds)
    naive_s, naive_frames = _naive(dataset, encoder, NAIVE_ITEMS)
    naive_fps = naive_frames / naive_s
    median = {k: round(float(np.median(v)), 3) for k, v in ratios.items()}
    cpu_median = {k: round(float(np.median(v)), 3) for k, v in cpu_ratios.items()}
    return {
        "camera_frames": total,
        "cache_encoder_threads": cache_threads,
        "cache_fps": round(loop_fps, 1),
        "cache_run_fps": round(run_fps, 1),
        "encoder_only_fps": round(best["default"], 1),
        "encoder_only_cache_threads_fps": round(best["cache"], 1),
        "decode_only_fps": round(total / decode_s, 1),
        "naive_fps": round(naive_fps, 1),
        "cache_vs_encoder_only": median["default"],
        "cache_vs_encoder_only_cache_threads": median["cache"],
        # share of the cache loop's CPU time that is encoder work (less machine-load bound)
        "encoder_share_of_cache_cpu": cpu_median["default"],
        "encoder_share_of_cache_cpu_cache_threads": cpu_median["cache"],
        "cache_vs_naive": round(loop_fps / naive_fps, 1),
        # the slower stage bounds an overlapped pipeline: min(encoder-only, decode-only)
        "cache_vs_slower_stage": round(loop_fps / min(best["default"], total / decode_s), 3),
    }


def main() -> dict[str, Any]:
    """Run the benchmark, print a summary and return the figures."""
    from frtc_data.cache.source import DatasetSource

    episodes, length = (4, 30) if is_quick() else (12, 60)
    figures: dict[str, Any] = {
        "episodes": episodes,
        "frames_per_episode": length,
        "cameras": len(CAMERAS),
        "frame_size": "96x96",
        "batch_size": BATCH,
        "torch_threads": torch.get_num_threads(),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
    with tempfile.TemporaryDirectory(prefix="frtc-bench-cache-") as tmp:
        workdir = Path(tmp)
        dataset = _factory().make_lerobot_dataset(
            workdir / "ds", episode_lengths=[length] * episodes, cameras=CAMERAS, fps=10
        )
        source = DatasetSource(dataset)
        results = {
            name: _bench_encoder(name, dataset, workdir, source) for name in ("demo", "pixels")
        }
        for name, result in results.items():
            for key, value in result.items():
                figures[f"{name}.{key}"] = value
    print(
        f"cache-latents on {episodes}x{length} frames x {len(CAMERAS)} cameras (96x96), "
        f"batch {BATCH}, {figures['torch_threads']} torch threads, 1-min load average "
        f"{figures['load_average_1min']} at the start"
    )
    for name, r in results.items():
        print(
            f"  {name:<7} cache {r['cache_fps']:>8.1f} frames/s | encoder-only "
            f"{r['encoder_only_fps']:>8.1f} ({r['encoder_only_cache_threads_fps']:.1f} at "
            f"{r['cache_encoder_threads']} thread(s)) | decode-only {r['decode_only_fps']:>8.1f} | "
            f"naive {r['naive_fps']:>7.1f} | cache/encoder-only {r['cache_vs_encoder_only']:.2f} "
            f"({r['cache_vs_encoder_only_cache_threads']:.2f} at the cache's threads) | "
            f"cache/naive {r['cache_vs_naive']:.1f}x"
        )
    return figures


if __name__ == "__main__":
    main()
