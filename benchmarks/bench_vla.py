"""Benchmark the latent entry point of the LeRobot SmolVLA backend.

Model: a random SmolVLA checkpoint with SmolVLM2-500M's shapes (512 px input, latents
64 x 960, 16 VLM layers; built offline by ``frtc_train.testing.tiny_vla``) when CUDA is
present, else (and with ``--quick``) the tiny test model. Two cameras of 480 x 640 frames,
batch 8. Figures, all measured in this process:

- ``encode_ratio``: frames/s of ``SmolVLAEncoder.encode`` (uint8 frames -> latents) over
  LeRobot's own ``prepare_images`` + ``embed_image`` on the same, already float, frames
  (target ~1: the wrapper adds only the uint8 conversion).
- ``sample_speedup``: chunks/s of ``sample`` on precomputed latents over LeRobot's
  ``predict_action_chunk`` on the images (> 1: the vision tower is skipped).
- ``velocity_per_s``: ``velocity`` calls/s (one prefix + one expert pass, batch 8), the
  cost of one side of the adapter's policy loss.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from benchmarks.run import is_quick
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla

BATCH, FRAME_HW = 8, (480, 640)


def _rate(fn: Callable[[], Any], device: torch.device, seconds: float) -> float:
    """Calls per second of ``fn`` after one warm-up call (CUDA synchronised)."""
    fn()
    calls, started = 0, time.perf_counter()
    while calls < 3 or time.perf_counter() - started < seconds:
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        calls += 1
    return calls / (time.perf_counter() - started)


def _measure(folder: Path, device: torch.device, dtype: str, seconds: float) -> dict[str, Any]:
    """All figures for one checkpoint folder."""
    backend = build_policy("smolvla", folder, device=device, dtype=dtype, task="pick")
    policy = backend.policy
    gen = torch.Generator().manual_seed(0)
    frames = {
        cam: torch.randint(0, 256, (BATCH, *FRAME_HW, 3), dtype=torch.uint8, generator=gen)
        for cam in DEFAULT_CAMERAS
    }
    images = {cam: f.to(device).permute(0, 3, 1, 2).float() / 255 for cam, f in frames.items()}
    cam = DEFAULT_CAMERAS[0]
    slot = backend.encoder.slot

    def lerobot_encode() -> torch.Tensor:
        with torch.no_grad():
            return slot.embed_image(policy.prepare_images({cam: images[cam]})[0][0])

    encode = _rate(lambda: backend.encoder.encode(frames[cam], cam), device, seconds)
    baseline = _rate(lerobot_encode, device, seconds)
    latents = backend.encode(frames)
    state = torch.randn(BATCH, backend.state_dim, generator=gen)
    noise = torch.randn(BATCH, backend.chunk_size, backend.policy_action_dim, generator=gen)
    batch = {**images, "observation.state": state, "task": ["pick"] * BATCH}

    def lerobot_chunk() -> torch.Tensor:
        return policy.predict_action_chunk(backend.preprocessor(dict(batch)), noise=noise)

    sample = _rate(lambda: backend.sample(latents, state, noise), device, seconds)
    original = _rate(lerobot_chunk, device, seconds)
    tau = torch.full((BATCH,), 0.5)
    velocity = _rate(lambda: backend.velocity(noise, tau, latents, state), device, seconds)
    return {
        "latent_shape": list(latents[cam].shape[1:]),
        "encode_frames_per_s": encode * BATCH,
        "encode_ratio": encode / baseline,
        "sample_chunks_per_s": sample * BATCH,
        "sample_speedup": sample / original,
        "velocity_per_s": velocity,
    }


def main() -> dict[str, Any]:
    """Run the benchmark, print a summary, return the figures."""
    cuda = torch.cuda.is_available() and not is_quick()
    shape = "smolvlm2-500m" if cuda else "tiny"
    device = torch.device("cuda" if cuda else "cpu")
    dtype = "bfloat16" if cuda else "float32"
    with tempfile.TemporaryDirectory(prefix="frtc-bench-vla-") as tmp:
        folder = build_tiny_smolvla(
            Path(tmp) / "smolvla", cameras=DEFAULT_CAMERAS, vlm_shape=shape, jitter=0.0
        )
        figures = _measure(folder, device, dtype, seconds=2.0 if cuda else 1.0)
    figures.update({"model": shape, "device": str(device), "dtype": dtype, "batch": BATCH})
    print(
        f"smolvla ({shape}, {device}, {dtype}, batch {BATCH}): latents {figures['latent_shape']}\n"
        f"  encode   {figures['encode_frames_per_s']:.1f} frames/s = "
        f"{figures['encode_ratio']:.2f} x LeRobot's embed_image path (target ~1)\n"
        f"  sample   {figures['sample_chunks_per_s']:.1f} chunks/s = "
        f"{figures['sample_speedup']:.2f} x predict_action_chunk on images\n"
        f"  velocity {figures['velocity_per_s']:.1f} calls/s"
    )
    return figures


if __name__ == "__main__":
    main()
