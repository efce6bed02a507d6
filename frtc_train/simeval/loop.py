"""The simulation loop: one closed-loop episode with a simulated inference delay of ``d`` steps.

Every simulated run of a policy goes through :func:`episode_loop`: ``frtc-train validate`` (every
mode, several episodes side by side: :mod:`frtc_train.simeval.side_by_side`), ``frtc-train
evaluate-policy`` (the ``sync`` mode) and ``frtc-train record-rollouts`` (the ``stale`` mode
with a delay drawn per chunk), the last two through :func:`run_episode`, which answers its
requests with one runtime. It is parameterised by the execution mode, the delay schedule and
the environment (any :class:`~frtc_train.simeval.environment.Environment`). The loop is a
coroutine: it steps the simulation and yields what it needs from the runtime (the episode's
start, each chunk, the latents a prediction is scored on), so whoever drives it decides how
requests are computed (one at a time, or batched across episodes).

Timing (``K`` actions executed per chunk, ``H`` the policy's chunk size, ``d <= K``):

* asynchronous modes: the observation of step ``g`` is captured when ``d`` actions of the
  current window are left; those ``d`` actions are *committed* (they run while the chunk is
  computed) and the new chunk takes over at ``h = g + d``. The first chunk is computed from the
  first frame while the robot holds its initial joints for ``d`` steps (the committed actions
  of the first chunk are those holds). Nothing that chunk plans has happened by its handoff
  (the robot stood still), so every mode executes it from its start, as LeRobot's asynchronous
  client does: the shifted modes skip ``d`` actions from the second chunk on.
* ``sync``: the observation is captured, then the robot holds its last target for ``d`` steps
  (counted in the episode's time: the world goes on), then executes ``A[0:K]``.
* ``te``: chunks on the ``naive_async`` schedule; each step executes the exponentially
  weighted mean (``w_i = exp(-m * i)``, ``i = 0`` the oldest, as ACT) of every received chunk
  that covers it.

The simulation is stepped by this loop, so "inference takes ``d`` steps" is exact: the chunk
is computed at step ``g`` from what is known at ``g`` and switched in at ``h``.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, field, replace
from typing import Any, TypedDict, Unpack

import numpy as np
import torch

from frtc_data.sim import Observation
from frtc_train.policies.base import Latents
from frtc_train.recipe.validate_section import EPISODE_SECONDS, TE_DECAY
from frtc_train.runtime.futurertc import ChunkRequest, FutureRTCRuntime, Plan
from frtc_train.runtime.modes import SHIFTED_MODES
from frtc_train.runtime.reveal import mixed_part, revealed
from frtc_train.simeval.cameras import policy_images
from frtc_train.simeval.environment import Environment, episode_steps
from frtc_train.simeval.modes import ExecMode
from frtc_train.simeval.oracle import Oracle

StepHook = Callable[[Environment, Observation], None]  # (env, obs) after reset and every step
NextHook = Callable[[np.ndarray], None]  # the action the step after the running one executes
DelaySchedule = Callable[[], int]  # the delay d of the next chunk, asked before it is captured


@dataclass(frozen=True)
class EpisodeStart:
    """An episode's first request: its first frame (the adapter's ``z[0]``) and noise seed."""

    images: dict[str, np.ndarray]  # policy camera key -> uint8 [H, W, 3]
    seed: int


@dataclass(frozen=True)
class EncodeRequest:
    """Latents ``[1, T, D]`` per camera of ``images`` (the true frame a prediction is scored on)."""

    images: dict[str, np.ndarray]


Request = EpisodeStart | ChunkRequest | EncodeRequest
EpisodeLoop = Generator[Request, Any, "EpisodeTrace"]  # yields requests, returns the trace


@dataclass
class ChunkRecord:
    """One inference: captured at step ``observed``, executed from step ``handoff``."""

    observed: int  # g: the step whose observation was captured
    handoff: int  # h: the step the chunk's first action runs at
    state_used: np.ndarray  # [S] the state the policy was conditioned on
    latent_error: float | None = None  # mean squared latent error vs the true frame at h
    state_error: float | None = None  # L2 state error vs the true state at h
    stale_latent_error: float | None = None  # the same for the captured frame's own latents
    stale_state_error: float | None = None  # the same for the captured state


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
    max_steps: int = episode_steps(EPISODE_SECONDS, 30)  # episode time-out in control steps
    measure_errors: bool = True  # oracle look-ahead for the latent/state error of predicting modes
    te_decay: float = TE_DECAY  # m of the temporal-ensembling weights exp(-m * i)
    task: str | None = None  # language instruction of every chunk (None: the policy's default)
    tail_steps: int = 0  # steps run on after success (record-rollouts, as the teleop recorder)
    plan_first: bool = False  # asynchronous modes: the first chunk from the first frame, run at
    # once (record-rollouts); False: the robot holds its joints while it is computed
    float32_actions: bool = False  # execute float32-rounded chunks (what a recording stores)


class _Episode:
    """Steps the environment and records actions, states and segment starts."""

    def __init__(
        self, env: Environment, first: Observation, trace: EpisodeTrace, config: LoopConfig,
        on_step: StepHook | None = None, on_next: NextHook | None = None,
    ) -> None:  # fmt: skip
        self.env, self.trace, self.config = env, trace, config
        self.obs, self.on_step, self.on_next = first, on_step, on_next
        trace.states.append(first.state.copy())

    def begin(self, first_action: np.ndarray | None = None) -> None:
        """Before the first step: announce its action (when known), show the first frame."""
        if first_action is not None and self.on_next is not None:
            self.on_next(first_action)
        if self.on_step is not None:
            self.on_step(self.env, self.obs)

    @property
    def step(self) -> int:
        return self.trace.steps

    @property
    def done(self) -> bool:
        if self.step >= self.config.max_steps:
            return True
        success = self.trace.success_step
        return success is not None and self.step >= success + self.config.tail_steps

    def act(
        self, action: np.ndarray, new_segment: bool = False, following: np.ndarray | None = None
    ) -> None:
        """Execute ``action``; ``following`` is the action of the step after it (when known)."""
        if following is not None and self.on_next is not None:
            self.on_next(following)
        if new_segment:
            self.trace.boundaries.append(self.step)
        self.trace.targets.append(self.env.target_of(action))
        self.obs = self.env.step(action)
        self.trace.actions.append(np.asarray(action, np.float64).copy())
        self.trace.states.append(self.obs.state.copy())
        if self.obs.success and not self.trace.success:
            self.trace.success, self.trace.success_step = True, self.step
        if self.on_step is not None:
            self.on_step(self.env, self.obs)


class _Inference:
    """Captures the observation a mode conditions on and requests a chunk for it."""

    def __init__(
        self, episode: _Episode, runtime: FutureRTCRuntime, mode: ExecMode,
        config: LoopConfig, oracle: Oracle | None,
    ) -> None:  # fmt: skip
        self.episode, self.mode, self.config, self.oracle = episode, mode, config, oracle
        self.cameras, self.shifted = runtime.policy.cameras, runtime.mode in SHIFTED_MODES
        self.measure = config.measure_errors and mode.predicts
        if (mode.needs_oracle or self.measure) and oracle is None:
            raise ValueError(f"mode {mode.name} needs an Oracle for its look-ahead")

    def render(self, frames: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Scene frames (camera name -> image) under the policy's camera keys."""
        return policy_images(self.cameras, frames)

    def __call__(
        self, committed: np.ndarray, pending: np.ndarray | None = None, at_rest: bool = False
    ) -> Generator[Request, Any, Plan]:
        """The next chunk, captured now, executed after ``committed`` (requested, then
        scored against the true frame at its handoff when the mode predicts).

        ``at_rest``: ``committed`` are holds of a robot at rest that no chunk planned (the
        first chunk of an episode); nothing the new chunk plans has happened by its handoff, so
        the shifted modes (``naive_async``, ``te``, ``rtc``) execute it from its start.
        """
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
        given = committed[:0] if at_rest and self.shifted else committed
        true_latents: Latents | None = None
        reveal = None
        if mode.reveal:
            assert self.oracle is not None
            part, kind = mixed_part(mode.reveal)
            if part is None:
                true_latents = yield EncodeRequest(true_images)
                source = true_latents
            else:  # one part of the scene at the handoff, the rest as captured
                frames = self.oracle.mixed(ep.env, committed, robot_at_handoff=part == "robot")
                source = yield EncodeRequest(self.render(frames))
            seed = ep.trace.index * 1_000_003 + ep.step  # the matched noise's, per chunk
            reveal = revealed(kind, source, true_state, seed)
        plan: Plan = yield ChunkRequest(
            images, state, given, pending, task=self.config.task, reveal=reveal
        )
        if self.config.float32_actions:
            plan = replace(plan, actions=plan.actions.astype(np.float32).astype(np.float64))
        record = ChunkRecord(ep.step, ep.step + len(committed), plan.state.copy())
        if self.measure:
            if true_latents is None:
                true_latents = yield EncodeRequest(true_images)
            record.latent_error = latent_mse(plan.latents, true_latents)
            record.state_error = float(np.linalg.norm(plan.state - true_state))
            if plan.observed and mode.observation != "true":
                record.stale_latent_error = latent_mse(plan.observed, true_latents)
            record.stale_state_error = float(np.linalg.norm(stale_state - true_state))
        ep.trace.chunks.append(record)
        return plan


def latent_mse(predicted: dict[str, torch.Tensor], true: dict[str, torch.Tensor]) -> float:
    """Mean over cameras of the mean squared difference of ``[1, T, D]`` latents."""
    errors = [float(((predicted[k].float() - true[k].float()) ** 2).mean()) for k in true]
    return float(np.mean(errors))


class LoopOptions(TypedDict, total=False):
    """The keyword options of :func:`run_episode` and :func:`episode_loop`."""

    index: int  # the episode's index (recorded in its trace)
    noise_seed: int  # seeds the episode's flow noise
    oracle: Oracle | None  # the look-ahead twin (modes that condition on or score the future)
    delays: DelaySchedule | None  # the delay of each chunk (default: always config.delay)
    on_step: StepHook | None  # (env, obs) before the first step and after every step
    on_next: NextHook | None  # the action of the step after the running one


def run_episode(
    env: Environment,
    first: Observation,
    runtime: FutureRTCRuntime,
    mode: ExecMode,
    config: LoopConfig,
    **options: Unpack[LoopOptions],
) -> EpisodeTrace:
    """Run one episode of ``mode`` from ``first`` (what ``env.reset`` just returned).

    ``delays()`` gives the delay of each chunk before it is captured (default: always
    ``config.delay``; asynchronous modes only). ``on_step(env, obs)`` runs once before the
    first step and after every executed step (``T + 1`` calls), e.g. to render frames for a
    video or write a recording; it must leave the simulation as it is. ``on_next(action)``
    announces, before each step, the action of the step after it (record-rollouts' leader
    stream; asynchronous modes without ensembling), and before the first step its action.
    Several episodes run side by side with one policy call per step are
    :func:`frtc_train.simeval.side_by_side.run_side_by_side`'s.
    """
    loop = episode_loop(env, first, runtime, mode, config, **options)
    try:
        request = next(loop)
        while True:
            request = loop.send(serve(runtime, request))
    except StopIteration as stop:
        trace: EpisodeTrace = stop.value
    return trace


def serve(runtime: FutureRTCRuntime, request: Request) -> Any:
    """Answer one request of an :func:`episode_loop` with ``runtime`` alone."""
    if isinstance(request, EpisodeStart):
        runtime.reset(request.images, seed=request.seed)
        return None
    if isinstance(request, EncodeRequest):
        return runtime.encode(request.images)
    r = request
    if r.reveal is not None:  # the gap analysis' modes (other runtimes never get one)
        return runtime.next_chunk(
            r.images, r.state, r.committed, r.pending, task=r.task, reveal=r.reveal
        )
    return runtime.next_chunk(r.images, r.state, r.committed, r.pending, task=r.task)


def episode_loop(
    env: Environment,
    first: Observation,
    runtime: FutureRTCRuntime,
    mode: ExecMode,
    config: LoopConfig,
    **options: Unpack[LoopOptions],
) -> EpisodeLoop:
    """:func:`run_episode` as a coroutine: it steps ``env`` and yields what it needs from the
    runtime (an :class:`EpisodeStart`, then a :class:`ChunkRequest` per chunk, answered with a
    :class:`Plan`, and an :class:`EncodeRequest` per scored chunk, answered with latents);
    it returns the :class:`EpisodeTrace`. ``runtime`` is read, never called (its policy's
    cameras, its mode)."""
    trace = EpisodeTrace(index=options.get("index", 0), mode=mode.name, delay=config.delay)
    on_step, on_next = options.get("on_step"), options.get("on_next")
    episode = _Episode(env, first, trace, config, on_step, on_next)
    if mode.stall or not config.plan_first:
        episode.begin()
    seed = options.get("noise_seed", 0)
    yield EpisodeStart(policy_images(runtime.policy.cameras, env.render()), seed)
    infer = _Inference(episode, runtime, mode, config, options.get("oracle"))
    if mode.stall:
        yield from _run_sync(episode, infer, config)
    else:
        schedule = options.get("delays") or (lambda: config.delay)
        yield from _run_async(episode, infer, config, mode.ensemble, schedule)
    trace.final_distance = env.goal_distance()
    return trace


def _run_sync(episode: _Episode, infer: _Inference, config: LoopConfig) -> EpisodeLoop:
    """Observe, hold ``d`` steps (stall), execute ``A[0:K]``; repeat."""
    d, k = config.delay, config.execute
    env = episode.env
    hold = env.hold_action(episode.obs.state)
    empty = np.zeros((0, hold.shape[0]))
    while not episode.done:
        plan = yield from infer(empty)
        for i in range(d):
            if episode.done:
                return episode.trace
            episode.act(hold, new_segment=i == 0)
            episode.trace.stall_steps += 1
        for j, action in enumerate(plan.actions[:k]):
            if episode.done:
                return episode.trace
            episode.act(action, new_segment=j == 0)
            hold = env.hold_action(episode.obs.state, last=action)
    return episode.trace


def _run_async(
    episode: _Episode, infer: _Inference, config: LoopConfig, ensemble: bool,
    delays: DelaySchedule,
) -> EpisodeLoop:  # fmt: skip
    """Capture ``d`` actions before the window ends, switch chunks at the window's end."""
    k = config.execute
    hold = episode.env.hold_action(episode.obs.state)
    upcoming: Plan | None = None
    at_rest = not config.plan_first  # the next chunk is the first, computed while the robot holds
    if config.plan_first:  # the first chunk from the first frame, executed from step 0
        current, pos = (yield from infer(np.zeros((0, hold.shape[0])))).actions, 0
        d = delays()
        episode.begin(current[0])
    else:  # the first chunk's committed actions are holds of the robot at rest
        d = delays()
        current, pos = np.repeat(hold[None], k, axis=0), k - d
    received: list[tuple[int, np.ndarray]] = []  # (handoff step, execution-aligned chunk)
    while not episode.done:
        new_segment = False
        if pos == k:
            if upcoming is None:  # d = 0: the chunk is computed at its handoff
                upcoming, at_rest = (yield from infer(current[k:k], None)), False
            current, pos, new_segment, upcoming = upcoming.actions, 0, True, None
            if ensemble:
                received.append((episode.step, current))
        if upcoming is None and d > 0 and pos == k - d:
            upcoming = yield from infer(current[k - d : k], current[k:], at_rest=at_rest)
            d, at_rest = delays(), False
        action, following = current[pos], None
        if ensemble and received:
            action = ensemble_action(received, episode.step, config.te_decay)
        elif pos + 1 < k:
            following = current[pos + 1]
        elif upcoming is not None:
            following = upcoming.actions[0]
        episode.act(action, new_segment, following)
        pos += 1
    return episode.trace


def ensemble_action(received: list[tuple[int, np.ndarray]], step: int, decay: float) -> np.ndarray:
    """Temporal ensembling at ``step``: weighted mean of the chunks covering it (oldest first).

    ``received`` holds ``(start step, chunk [n, A])``; chunks that no longer cover ``step``
    are dropped from the list.
    """
    received[:] = [(s, c) for s, c in received if step - s < len(c)]
    rows = [c[step - s] for s, c in received if step - s >= 0]
    weights = np.exp(-decay * np.arange(len(rows)))
    return np.sum(np.asarray(rows) * weights[:, None], axis=0) / weights.sum()
