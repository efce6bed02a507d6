"""One closed-loop episode with a simulated inference delay of ``d`` control steps.

Timing (``K`` actions executed per chunk, ``H`` the policy's chunk size, ``d <= K``):

* asynchronous modes: the observation of step ``g`` is captured when ``d`` actions of the
  current window are left; those ``d`` actions are *committed* (they run while the chunk is
  computed) and the new chunk takes over at ``h = g + d``. The first chunk is computed from the
  first frame while the robot holds its initial joints for ``d`` steps (the committed actions
  of the first chunk are those holds).
* ``sync``: the observation is captured, then the robot holds its last target for ``d`` steps
  (counted in the episode's time: the world goes on), then executes ``A[0:K]``.
* ``te``: chunks on the ``naive_async`` schedule; each step executes the exponentially
  weighted mean (``w_i = exp(-m * i)``, ``i = 0`` the oldest, as ACT) of every received chunk
  that covers it.

The simulation is stepped by this loop, so "inference takes ``d`` steps" is exact: the chunk
is computed at step ``g`` from what is known at ``g`` and switched in at ``h``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from frtc_data.sim import Observation, SimEnv
from frtc_train.runtime.futurertc import FutureRTCRuntime, Plan
from frtc_train.simeval.modes import ExecMode
from frtc_train.simeval.oracle import Oracle
from frtc_train.simeval.sync_eval import sim_camera

StepHook = Callable[[SimEnv], None]  # sees the env after reset and after every executed step


@dataclass
class ChunkRecord:
    """One inference: captured at step ``observed``, executed from step ``handoff``."""

    observed: int  # g: the step whose observation was captured
    handoff: int  # h: the step the chunk's first action runs at
    state_used: np.ndarray  # [S] the state the policy was conditioned on
    latent_error: float | None = None  # mean squared latent error vs the true frame at h
    state_error: float | None = None  # L2 state error vs the true state at h


@dataclass
class EpisodeTrace:
    """Everything one episode did (``T`` executed steps)."""

    index: int
    mode: str
    delay: int
    success: bool = False
    success_step: int | None = None  # step at which the scene reported success
    stall_steps: int = 0  # steps the robot held still waiting for inference (sync)
    actions: list[np.ndarray] = field(default_factory=list)  # T x [A] executed actions
    targets: list[np.ndarray] = field(default_factory=list)  # T x [A] joint targets they commanded
    states: list[np.ndarray] = field(default_factory=list)  # T + 1 x [S] observed states
    boundaries: list[int] = field(default_factory=list)  # action indices starting a segment
    chunks: list[ChunkRecord] = field(default_factory=list)
    final_distance: float = float("nan")  # puck centre to goal centre at the end (metres)

    @property
    def steps(self) -> int:
        """Control steps executed (stalls included)."""
        return len(self.actions)

    def target_array(self) -> np.ndarray:
        """``[T, A]`` absolute joint targets (the actions themselves under absolute control)."""
        return np.asarray(self.targets, np.float64).reshape(len(self.targets), -1)

    def action_array(self) -> np.ndarray:
        """``[T, A]`` executed actions."""
        return np.asarray(self.actions, np.float64).reshape(len(self.actions), -1)


@dataclass(frozen=True)
class LoopConfig:
    """Delay, horizon and episode length of a run."""

    delay: int  # d: control steps one inference takes
    execute: int = 8  # K: actions executed per chunk
    max_steps: int = 450  # episode time-out in control steps
    measure_errors: bool = True  # oracle look-ahead for the latent/state error of predicting modes
    te_decay: float = 0.01  # m of the temporal-ensembling weights exp(-m * i)
    task: str | None = None  # language instruction of every chunk (None: the policy's default)


class _Episode:
    """Steps the environment and records actions, states and segment starts."""

    def __init__(
        self, env: SimEnv, first: Observation, trace: EpisodeTrace, max_steps: int,
        on_step: StepHook | None = None,
    ) -> None:  # fmt: skip
        self.env, self.trace, self.max_steps = env, trace, max_steps
        self.obs, self.on_step = first, on_step
        trace.states.append(first.state.copy())
        if on_step is not None:
            on_step(env)

    @property
    def step(self) -> int:
        return self.trace.steps

    @property
    def done(self) -> bool:
        return self.trace.success or self.step >= self.max_steps

    def act(self, action: np.ndarray, new_segment: bool = False) -> None:
        if new_segment:
            self.trace.boundaries.append(self.step)
        self.trace.targets.append(self.env.target_of(action))
        self.obs = self.env.step(action)
        self.trace.actions.append(np.asarray(action, np.float64).copy())
        self.trace.states.append(self.obs.state.copy())
        if self.obs.success and not self.trace.success:
            self.trace.success, self.trace.success_step = True, self.step
        if self.on_step is not None:
            self.on_step(self.env)


class _Inference:
    """Captures the observation a mode conditions on and asks the runtime for a chunk."""

    def __init__(
        self, episode: _Episode, runtime: FutureRTCRuntime, mode: ExecMode,
        config: LoopConfig, oracle: Oracle | None,
    ) -> None:  # fmt: skip
        self.episode, self.runtime, self.mode = episode, runtime, mode
        self.config, self.oracle = config, oracle
        self.measure = config.measure_errors and mode.predicts
        if (mode.needs_oracle or self.measure) and oracle is None:
            raise ValueError(f"mode {mode.name} needs an Oracle for its look-ahead")

    def render(self, frames: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Scene frames (camera name -> image) under the policy's camera keys."""
        return policy_images(self.runtime.policy.cameras, frames)

    def __call__(self, committed: np.ndarray, pending: np.ndarray | None = None) -> Plan:
        ep, mode = self.episode, self.mode
        stale_images = self.render(ep.env.render()) if mode.observation != "true" else {}
        stale_state = ep.obs.state.copy()
        true_images: dict[str, np.ndarray] = {}
        true_state = stale_state
        if mode.needs_oracle or self.measure:
            assert self.oracle is not None
            frames, true_state = self.oracle.future(ep.env, committed)
            true_images = self.render(frames)
        images = true_images if mode.observation == "true" else stale_images
        state = true_state if mode.state == "true" else stale_state
        plan = self.runtime.next_chunk(images, state, committed, pending, task=self.config.task)
        record = ChunkRecord(ep.step, ep.step + len(committed), plan.state.copy())
        if self.measure:
            record.latent_error = latent_mse(plan.latents, self.runtime.encode(true_images))
            record.state_error = float(np.linalg.norm(plan.state - true_state))
        ep.trace.chunks.append(record)
        return plan


def policy_images(keys: list[str], frames: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{key: frame}`` for policy camera keys such as ``observation.images.scene``."""
    return {k: frames[sim_camera(k)] for k in keys if sim_camera(k) in frames}


def latent_mse(predicted: dict[str, torch.Tensor], true: dict[str, torch.Tensor]) -> float:
    """Mean over cameras of the mean squared difference of ``[1, T, D]`` latents."""
    errors = [float(((predicted[k].float() - true[k].float()) ** 2).mean()) for k in true]
    return float(np.mean(errors))


def run_episode(
    env: SimEnv,
    first: Observation,
    runtime: FutureRTCRuntime,
    mode: ExecMode,
    config: LoopConfig,
    *,
    index: int = 0,
    noise_seed: int = 0,
    oracle: Oracle | None = None,
    on_step: StepHook | None = None,
) -> EpisodeTrace:
    """Run one episode of ``mode`` from ``first`` (what ``env.reset`` just returned).

    ``on_step(env)`` runs once before the first step and after every executed step (``T + 1``
    calls), e.g. to render frames for a video; it must leave the simulation as it is.
    """
    trace = EpisodeTrace(index=index, mode=mode.name, delay=config.delay)
    episode = _Episode(env, first, trace, config.max_steps, on_step)
    runtime.reset(policy_images(runtime.policy.cameras, env.render()), seed=noise_seed)
    infer = _Inference(episode, runtime, mode, config, oracle)
    if mode.stall:
        _run_sync(episode, infer, config)
    else:
        _run_async(episode, infer, config, mode.ensemble)
    trace.final_distance = float(np.linalg.norm(env.object_xy() - env.goal_xy()))
    return trace


def _run_sync(episode: _Episode, infer: _Inference, config: LoopConfig) -> None:
    """Observe, hold ``d`` steps (stall), execute ``A[0:K]``; repeat."""
    d, k = config.delay, config.execute
    sim = episode.env.config
    hold = sim.hold_action(episode.obs.state)
    empty = np.zeros((0, hold.shape[0]))
    while not episode.done:
        plan = infer(empty)
        for i in range(d):
            if episode.done:
                return
            episode.act(hold, new_segment=i == 0)
            episode.trace.stall_steps += 1
        for j, action in enumerate(plan.actions[:k]):
            if episode.done:
                return
            episode.act(action, new_segment=j == 0)
            hold = sim.hold_action(episode.obs.state, last=action)


def _run_async(episode: _Episode, infer: _Inference, config: LoopConfig, ensemble: bool) -> None:
    """Capture ``d`` actions before the window ends, switch chunks at the window's end."""
    d, k = config.delay, config.execute
    hold = episode.env.config.hold_action(episode.obs.state)
    current = np.repeat(hold[None], k, axis=0)  # the first chunk's committed actions: holds
    pos, upcoming = k - d, None
    received: list[tuple[int, np.ndarray]] = []  # (handoff step, execution-aligned chunk)
    while not episode.done:
        new_segment = False
        if pos == k:
            if d == 0:
                upcoming = infer(current[k:k], None)
            assert upcoming is not None
            current, pos, new_segment = upcoming.actions, 0, True
            if ensemble:
                received.append((episode.step, current))
        if pos == k - d and d > 0:
            upcoming = infer(current[k - d : k], current[k:])
        action = current[pos]
        if ensemble and received:
            action = ensemble_action(received, episode.step, config.te_decay)
        episode.act(action, new_segment)
        pos += 1


def ensemble_action(received: list[tuple[int, np.ndarray]], step: int, decay: float) -> np.ndarray:
    """Temporal ensembling at ``step``: weighted mean of the chunks covering it (oldest first).

    ``received`` holds ``(start step, chunk [n, A])``; chunks that no longer cover ``step``
    are dropped from the list.
    """
    received[:] = [(s, c) for s, c in received if step - s < len(c)]
    rows = [c[step - s] for s, c in received if step - s >= 0]
    weights = np.exp(-decay * np.arange(len(rows)))
    return np.sum(np.asarray(rows) * weights[:, None], axis=0) / weights.sum()
