"""Benchmark the asynchronous-execution loop of ``frtc-train validate``.

Figures are control steps per CPU second of this process, which does not depend on other load.
They use a demo-size policy and adapter: the demo recipes' widths, untrained. An untrained
policy never succeeds, so every episode runs to its time-out.

- ``sync_rollout``: the baseline, the ``sync`` mode of ``run_episode`` (what
  ``frtc-train evaluate-policy`` runs: one chunk per d + K steps, no look-ahead).
- ``<mode>``: ``run_episode`` for ``naive_async``, ``futurertc`` (adapter + oracle look-ahead
  for its errors), ``oracle`` and ``rtc`` at d = 4. Each comes with its ratio to the baseline.
- ``<mode>_side_by_side``: ``stale`` and ``futurertc`` with ``BATCH`` episodes run side by side
  (``run_side_by_side``, what ``validate --batch`` does), against the same episodes run one
  at a time in this process (``<mode>_side_by_side_vs_alone``).

Run: ``python -m benchmarks.run validation`` (``--quick`` for a small size).
"""

from __future__ import annotations

import time
from typing import Any

import torch

from benchmarks.run import is_quick
from frtc_data.encoders.demo import DemoEncoderConfig
from frtc_data.sim import SimConfig
from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter
from frtc_train.policies.demo_policy.model import DemoPolicy, DemoPolicyConfig, DemoPolicyNet
from frtc_train.runtime.futurertc import FutureRTCRuntime
from frtc_train.simeval.environment import MujocoEnvironment, episode_steps
from frtc_train.simeval.loop import LoopConfig, episode_loop, run_episode
from frtc_train.simeval.modes import MODES
from frtc_train.simeval.oracle import Oracle
from frtc_train.simeval.side_by_side import run_side_by_side

CAMERAS = ["observation.images.scene", "observation.images.wrist"]
K, D = 8, 4
BATCH = 8  # episodes side by side (validate's default is 16)


def _models() -> tuple[DemoPolicy, FutureRTCAdapter]:
    torch.manual_seed(0)
    encoder = DemoEncoderConfig(cameras=CAMERAS, image_size=[64, 64], grid=[8, 8], dim=64)
    policy = DemoPolicy(DemoPolicyNet(encoder, DemoPolicyConfig(state_dim=4, action_dim=4)))
    config = AdapterConfig(
        cameras=[CameraLayout(key=c, grid=[8, 8], dim=64) for c in CAMERAS], state_dim=4,
        action_dim=4, d_max=8, rollforward={"mode": "absolute"}, hidden=64, motion_dim=64,
        synth_dim=32, fuse_blocks=1, scm_hidden=64,
    )  # fmt: skip
    return policy, FutureRTCAdapter(config)


def _cpu_rate(run: Any, episodes: int) -> float:
    start = time.process_time()
    steps = sum(run(i) for i in range(episodes))
    return steps / (time.process_time() - start)


def main() -> dict[str, Any]:
    """Steps per CPU second of the sync baseline and of each asynchronous mode."""
    torch.set_num_threads(1)
    episodes, seconds = (1, 3.0) if is_quick() else (3, 15.0)
    policy, adapter = _models()
    figures: dict[str, Any] = {"episodes": episodes, "seconds": seconds, "K": K, "d": D}
    quiet = MujocoEnvironment(SimConfig(image_size=(96, 96), jpeg_quality=90, render=False))
    loop = LoopConfig(delay=D, execute=K, max_steps=episode_steps(seconds, quiet.fps))

    def sync(i: int) -> int:
        runtime = FutureRTCRuntime(policy, None, execute=K, delay=D, mode="stale")
        first = quiet.reset(seed=i)
        return run_episode(quiet, first, runtime, MODES["sync"], loop, noise_seed=i).steps

    figures["sync_rollout"] = _cpu_rate(sync, episodes)
    oracle = Oracle(quiet)
    for name in ("naive_async", "futurertc", "oracle", "rtc"):
        mode = MODES[name]

        def asynchronous(i: int, mode: Any = mode) -> int:
            runtime = FutureRTCRuntime(
                policy, adapter if mode.needs_adapter else None, execute=K, delay=D,
                mode=mode.runtime, rollforward=adapter.rollforward,
            )  # fmt: skip
            first = quiet.reset(seed=i)
            return run_episode(quiet, first, runtime, mode, loop, oracle=oracle).steps

        rate = _cpu_rate(asynchronous, episodes)
        figures[name] = rate
        figures[f"{name}_vs_sync"] = rate / figures["sync_rollout"]
    batch = 2 if is_quick() else BATCH
    envs = [quiet] + [
        MujocoEnvironment(SimConfig(image_size=(96, 96), jpeg_quality=90, render=False))
        for _ in range(batch - 1)
    ]
    for name in ("stale", "futurertc"):
        mode = MODES[name]
        runtime = FutureRTCRuntime(
            policy, adapter if mode.needs_adapter else None, execute=K, delay=D,
            mode=mode.runtime, rollforward=adapter.rollforward,
        )  # fmt: skip

        def alone(i: int, mode: Any = mode, runtime: Any = runtime) -> int:
            first = quiet.reset(seed=i)
            return run_episode(quiet, first, runtime, mode, loop, oracle=oracle).steps

        def together(_: int, mode: Any = mode, runtime: Any = runtime) -> int:
            loops = [
                episode_loop(env, env.reset(seed=i), runtime, mode, loop, oracle=oracle)
                for i, env in enumerate(envs)
            ]
            return sum(t.steps for t in run_side_by_side(loops, runtime))

        single = _cpu_rate(alone, batch)
        figures[f"{name}_side_by_side"] = rate = _cpu_rate(together, 1)
        figures[f"{name}_side_by_side_vs_alone"] = rate / single
    for env in envs:
        env.close()
    oracle.close()
    print(f"validation loop, steps per CPU second (K={K}, d={D}, {episodes} episodes):")
    print(f"  sync_rollout (baseline)  {figures['sync_rollout']:8.0f}")
    for name in ("naive_async", "futurertc", "oracle", "rtc"):
        print(f"  {name:<24} {figures[name]:8.0f}   x{figures[f'{name}_vs_sync']:.2f}")
    print(f"  {batch} episodes side by side, against the same run one at a time:")
    for name in ("stale", "futurertc"):
        key = f"{name}_side_by_side"
        print(f"  {name:<24} {figures[key]:8.0f}   x{figures[key + '_vs_alone']:.2f}")
    return figures


if __name__ == "__main__":
    main()
