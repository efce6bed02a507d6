"""Benchmark the simulated rig: recording and replay throughput, and how delay-sensitive it is.

Figures (control steps per second; one control step = 1/30 s of simulated time):

Rates are per wall second and, for the single-process figures, per CPU second of this process
(all its threads), which is the per-core figure and does not depend on what else runs.

- ``physics``: the baseline, ``SimEnv.step`` with no cameras, no operator, no writing.
- ``record``: ``record_episode`` end to end, one process: scripted operator at 100 Hz, both
  cameras rendered at 96x96 and JPEG-encoded, every message written to MCAP (target >= 150/s
  per core). ``record_2_workers``: ``record_run(workers=2)`` wall clock, process start included.
- ``replay`` / ``replay_2_workers``: ``replay_dataset`` on the converted recordings.
- ``delay``: the operator acting on observations 0.1-0.3 s old (success, time to success), and
  how much the robot changes the world between a stale frame and the execution frame
  ``d`` steps later (joint, puck and pixel change), which is what an adapter must predict.

Run: ``python -m benchmarks.run sim`` (``--quick`` for a small size).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.run import is_quick
from frtc_data.cli.main import main as frtc_data
from frtc_data.sim import EpisodeSeeds, ScriptedTeleop, SimConfig, SimEnv, teleop_rollout
from frtc_data.sim.record import episode_path, record_episode, record_run
from frtc_data.sim.replay import replay_dataset


class _Clock:
    """Wall time and this process's CPU time (all threads) since construction."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def rates(self, steps: int) -> tuple[float, float]:
        """``steps`` per wall second and per CPU second (the latter ignores other load)."""
        wall, cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu
        return steps / wall, steps / cpu


def _physics_rate(steps: int) -> tuple[float, float]:
    actions = np.array([[-0.6, 1.6, 0.0, 0.4], [-0.9, 1.9, 0.03, -0.3]])
    with SimEnv(SimConfig(render=False)) as env:
        env.reset(seed=0)
        clock = _Clock()
        for k in range(steps):
            env.step(actions[(k // 15) % 2])
        return clock.rates(steps)


def _record_rate(out: Path, episodes: int) -> tuple[float, float, int]:
    config, steps = SimConfig(), 0
    clock = _Clock()
    for i in range(episodes):
        steps += record_episode(episode_path(out, "mcap", i), "mcap", 0, i, config).frames - 1
    return (*clock.rates(steps), steps)


def _record_parallel_rate(out: Path, episodes: int) -> float:
    start = time.perf_counter()
    records = record_run(out, episodes, workers=2, progress=False)
    return sum(r.frames - 1 for r in records) / (time.perf_counter() - start)


def _replay_rates(recordings: Path, dataset: Path) -> tuple[float, float]:
    inputs = [str(p) for p in sorted(recordings.glob("episode_*"))]
    argv = ["convert", *inputs, "--preset", "frtc-sim", "--output", str(dataset), "--quiet"]
    if frtc_data([*argv, "--workers", "2"]) != 0:
        raise RuntimeError("convert failed")
    rates = []
    for workers in (1, 2):
        start = time.perf_counter()
        results = replay_dataset(dataset, workers=workers)
        seconds = time.perf_counter() - start
        if max(float(r.max_error.max()) for r in results) > 1e-5:
            raise RuntimeError("replay does not reproduce the dataset")
        rates.append(sum(r.frames - 1 for r in results) / seconds)
    return rates[0], rates[1]


def _stale_operator(episodes: int) -> dict[str, dict[str, float]]:
    out = {}
    with SimEnv(SimConfig(render=False)) as env:
        for stale in (0.0, 0.1, 0.2, 0.3):
            results = []
            for i in range(episodes):
                seeds = EpisodeSeeds.derive(1, i)
                first = env.reset(seed=seeds.scene)
                teleop = ScriptedTeleop(seeds.teleop)
                results.append(teleop_rollout(env, teleop, first, stale_seconds=stale))
            times = [r.success_step / 30 for r in results if r.success_step is not None]
            out[f"{stale:.1f}s"] = {
                "success": sum(r.success for r in results) / episodes,
                "time_to_success_s": float(np.mean(times)) if times else float("nan"),
            }
    return out


def _robot_induced_change(episodes: int, delays: tuple[int, ...]) -> dict[str, dict[str, float]]:
    """Mean change from frame g to g + d over teleop episodes (all of it caused by the robot)."""
    series: list[dict[str, np.ndarray]] = []
    with SimEnv(SimConfig()) as env:
        for i in range(episodes):
            seeds = EpisodeSeeds.derive(2, i)
            first = env.reset(seed=seeds.scene)
            rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

            def on_tick(obs: Any, rows: list = rows) -> None:
                images = obs.images
                rows.append((obs.state, env.object_xy(), images["scene"], images["wrist"]))

            teleop_rollout(env, ScriptedTeleop(seeds.teleop), first, on_tick=on_tick)
            series.append({k: np.stack([r[j] for r in rows]) for j, k in enumerate("qpsw")})
    out = {}
    for d in delays:
        joint = np.concatenate([np.abs(s["q"][d:, :2] - s["q"][:-d, :2]).mean(1) for s in series])
        puck = np.concatenate([np.linalg.norm(s["p"][d:] - s["p"][:-d], axis=1) for s in series])
        pixels = {
            cam: float(
                np.mean([np.abs(s[k][d:].astype(np.int16) - s[k][:-d]).mean() for s in series])
            )
            for cam, k in (("scene", "s"), ("wrist", "w"))
        }
        out[f"d={d}"] = {
            "joint_change_rad": float(joint.mean()),
            "puck_move_mm": float(puck.mean() * 1000),
            "puck_move_p90_mm": float(np.percentile(puck, 90) * 1000),
            "scene_pixel_change": pixels["scene"],
            "wrist_pixel_change": pixels["wrist"],
        }
    return out


def main() -> dict[str, Any]:
    """Run the benchmark, print a summary, return the figures."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    quick = is_quick()
    episodes = 3 if quick else 12
    with tempfile.TemporaryDirectory(prefix="frtc-bench-sim-") as tmp:
        root = Path(tmp)
        physics, physics_cpu = _physics_rate(300 if quick else 3000)
        record, record_cpu, steps = _record_rate(root / "serial", episodes)
        record_2 = _record_parallel_rate(root / "parallel", episodes * 2)
        replay, replay_2 = _replay_rates(root / "serial", root / "dataset")
    stale = _stale_operator(10 if quick else 100)
    change = _robot_induced_change(3 if quick else 20, (3, 6, 9))
    figures: dict[str, Any] = {
        "physics_steps_per_s": physics,
        "physics_steps_per_cpu_s": physics_cpu,
        "record_steps_per_s": record,
        "record_steps_per_cpu_s": record_cpu,
        "record_2_workers_steps_per_s": record_2,
        "replay_steps_per_s": replay,
        "replay_2_workers_steps_per_s": replay_2,
        "record_vs_physics": record / physics,
        "record_2_workers_speedup": record_2 / record,
        "record_target_met": record_cpu >= 150,
        "load_average_1min": os.getloadavg()[0],
        "recorded_steps": steps,
        "stale_operator": stale,
        "robot_induced_change": change,
    }
    print(f"sim: physics {physics:.0f} steps/s, {physics_cpu:.0f} per CPU-s (baseline, no cameras)")
    print(
        f"  record {record:.0f} steps/s ({record / physics:.3f} of physics), "
        f"{record_cpu:.0f} per CPU-s (target 150)"
    )
    print(f"  record with 2 workers {record_2:.0f} steps/s")
    print(f"  replay {replay:.0f} steps/s, 2 workers {replay_2:.0f}")
    for key, value in stale.items():
        print(
            f"  operator on {key}-old observations: success {value['success']:.0%}, "
            f"time to success {value['time_to_success_s']:.2f} s"
        )
    for key, v in change.items():
        print(
            f"  {key}: joints {v['joint_change_rad']:.3f} rad, puck {v['puck_move_mm']:.1f} mm "
            f"(p90 {v['puck_move_p90_mm']:.1f}), mean pixel change scene "
            f"{v['scene_pixel_change']:.1f}, wrist {v['wrist_pixel_change']:.1f}"
        )
    return figures


if __name__ == "__main__":
    main()
