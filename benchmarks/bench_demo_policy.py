"""Benchmark a demo-policy training step: the shipped layout and optimiser against the old ones.

The net is ``recipes/demo_policy.yaml``'s (two 64x64 cameras, 8x8 grid, H = 16, 6-D joints),
trained on random frames at batch 32 (one torchrun rank's share of the recipe's 64) on one
thread, as each of the demo's two ranks runs. Figures, all in this process:

- ``shipped_steps_per_s``: forward, backward and optimiser step as frtc runs them (contiguous
  NCHW images, fused Adam; decision 51);
- ``permuted_steps_per_s``: the same net fed the permuted ``[B, 3, H, W]`` view of the
  ``[B, H, W, 3]`` frames (channels-last strides, what it ran before) with foreach Adam;
- ``speedup``: their ratio (the target of decision 51: at least 1.3).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import yaml

from benchmarks.run import is_quick
from frtc_data.encoders.demo import DemoEncoderConfig, DemoEncoderNet
from frtc_train.policies.demo_policy.model import DemoPolicyConfig, DemoPolicyNet
from frtc_train.policies.demo_policy.task import PolicyModelConfig

ROOT = Path(__file__).resolve().parents[1]
CAMERAS = ["observation.images.scene", "observation.images.wrist"]
JOINTS = 6
BATCH = 32


def _net(seed: int) -> DemoPolicyNet:
    """The shipped recipe's demo policy net with random weights."""
    recipe = yaml.safe_load((ROOT / "recipes" / "demo_policy.yaml").read_text())
    model = PolicyModelConfig(**recipe["model"])
    encoder = DemoEncoderConfig(
        cameras=CAMERAS, image_size=list(model.image_size), grid=list(model.grid),
        dim=model.dim, widths=list(model.widths),
    )  # fmt: skip
    head = DemoPolicyConfig(
        state_dim=JOINTS, action_dim=JOINTS, chunk_size=model.chunk_size, relative=False,
        keypoints=model.keypoints, pooled=model.pooled, context=model.context,
        hidden=model.hidden, depth=model.depth, aux_dim=4,
    )  # fmt: skip
    torch.manual_seed(seed)
    return DemoPolicyNet(encoder, head)


def _permuted_preprocess(encoder: DemoEncoderNet) -> Callable[[torch.Tensor], torch.Tensor]:
    """The pre-decision-51 preprocessing: the permuted, channels-last-strided view."""

    def preprocess(frames: torch.Tensor) -> torch.Tensor:
        images = frames.permute(0, 3, 1, 2).float() / 255.0
        return (images - encoder.mean) / encoder.std

    return preprocess


def _steps_per_s(net: DemoPolicyNet, optimizer: torch.optim.Optimizer, steps: int) -> float:
    """Best of three timed runs of ``steps`` training steps on one random batch."""
    generator = torch.Generator().manual_seed(0)
    size = net.encoder.config.image_size
    frames = {
        c: torch.randint(0, 256, (BATCH, size[0], size[1], 3), generator=generator).to(torch.uint8)
        for c in CAMERAS
    }
    h, a = net.config.chunk_size, net.config.action_dim
    state, x_rel = torch.randn(BATCH, JOINTS), torch.randn(BATCH, h, a)
    tau, target = torch.rand(BATCH), torch.randn(BATCH, h, a)

    def step() -> None:
        velocity, aux = net(frames, state, x_rel, tau)
        assert aux is not None
        loss = (velocity - target).pow(2).mean() + aux.pow(2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    for _ in range(3):
        step()
    best = 0.0
    for _ in range(3):
        started = time.perf_counter()
        for _ in range(steps):
            step()
        best = max(best, steps / (time.perf_counter() - started))
    return best


def main() -> dict[str, Any]:
    """Time both variants on one thread; print and return the figures."""
    steps = 5 if is_quick() else 30
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        shipped = _net(seed=0)
        shipped_opt = torch.optim.Adam(shipped.parameters(), lr=1e-3, fused=True)
        permuted = _net(seed=0)
        permuted.encoder.preprocess = _permuted_preprocess(permuted.encoder)  # type: ignore[method-assign,assignment]
        permuted_opt = torch.optim.Adam(permuted.parameters(), lr=1e-3, foreach=True)
        new = _steps_per_s(shipped, shipped_opt, steps)
        old = _steps_per_s(permuted, permuted_opt, steps)
    finally:
        torch.set_num_threads(threads)
    figures = {
        "shipped_steps_per_s": round(new, 2),
        "permuted_steps_per_s": round(old, 2),
        "speedup": round(new / old, 3),
        "batch": BATCH,
        "threads": 1,
    }
    print(
        f"demo policy step, batch {BATCH}, 1 thread: shipped {new:.1f} steps/s, permuted "
        f"layout + foreach Adam {old:.1f} steps/s, speedup {new / old:.2f}x"
    )
    return figures


if __name__ == "__main__":
    main()
