"""Run one scripted-teleop episode in a :class:`SimEnv` (used by the recorder and benchmarks).

The teleoperator updates the leader arm at the follower's joint rate (100 Hz); the follower's
servo loop takes the newest leader command at each control tick and holds it for the period,
so the dataset's action at frame ``f`` is exactly what the follower executed after frame ``f``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from frtc_data.sim.env import Observation, SimEnv
from frtc_data.sim.teleop import ScriptedTeleop

SampleHook = Callable[[int, np.ndarray], None]  # (t_ns since reset, leader command [4])
TickHook = Callable[[Observation], None]


@dataclass(frozen=True)
class EpisodeSeeds:
    """Independent seeds of one episode, derived from ``(seed, index)``."""

    scene: int
    teleop: int
    transport: int

    @classmethod
    def derive(cls, seed: int, index: int) -> EpisodeSeeds:
        """Seeds for episode ``index`` of a run with base ``seed``."""
        children = np.random.SeedSequence([int(seed), int(index)]).spawn(3)
        scene, teleop, transport = (int(c.generate_state(1)[0]) for c in children)
        return cls(scene=scene, teleop=teleop, transport=transport)


@dataclass(frozen=True)
class RolloutResult:
    """Outcome of one teleop episode."""

    steps: int  # control steps executed (the episode has steps + 1 frames)
    success: bool
    success_step: int | None  # first step at which success held


def teleop_rollout(
    env: SimEnv,
    teleop: ScriptedTeleop,
    first: Observation,
    *,
    max_seconds: float = 15.0,
    tail_seconds: float = 0.3,
    stale_seconds: float = 0.0,
    on_sample: SampleHook | None = None,
    on_tick: TickHook | None = None,
) -> RolloutResult:
    """Drive ``env`` with ``teleop`` until success plus a tail, or a time-out.

    ``env`` was just reset and ``first`` is what that reset returned.

    ``stale_seconds`` > 0 makes the operator act on observations that old (a delay probe).
    Episodes end on a tick where the control and joint clocks coincide, so every stream of a
    recording ends at the same instant.
    """
    cfg = env.config
    align = cfg.fps // math.gcd(cfg.fps, cfg.joint_hz)  # ticks between coinciding instants
    lag = round(stale_seconds * cfg.joint_hz)
    history: list[tuple[np.ndarray, ...]] = []
    command = np.zeros(4)

    def sample(t_ns: int) -> None:
        nonlocal command
        history.append((env.follower_position(), env.object_xy(), env.goal_xy()))
        follower, puck, goal = history[max(0, len(history) - 1 - lag)]
        if lag == 0:
            del history[:-1]
        command = teleop.command(t_ns * 1e-9, follower, puck, goal)
        if on_sample is not None:
            on_sample(t_ns, command)

    sample(0)
    if on_tick is not None:
        on_tick(first)
    max_steps = _round_up(round(max_seconds * cfg.fps), align)
    tail = round(tail_seconds * cfg.fps)
    end, success_step = max_steps, None
    step = 0
    while step < end:
        obs = env.step(env.action_for(command), on_joint_sample=sample)
        step += 1
        if on_tick is not None:
            on_tick(obs)
        if obs.success and success_step is None:
            success_step = step
            end = min(max_steps, _round_up(step + tail, align))
    return RolloutResult(steps=step, success=success_step is not None, success_step=success_step)


def _round_up(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple
