"""Closed-loop rollouts of a frozen policy in the simulated scene (synchronous execution).

Synchronous execution with inference delay ``d``: at a chunk boundary the policy observes
the scene and computes a chunk of ``H`` actions; during the ``d`` control steps the
computation takes, the robot holds its last target while the world goes on; then the first
``K`` actions of the chunk are executed, and the loop repeats. ``d = 0`` is zero-latency
inference. An episode ends at success (the scene's own criterion) or after ``max_seconds``.

The pieces are separate so that asynchronous evaluation can reuse them: a
:class:`ChunkPlanner` (observation -> raw chunk), :class:`PolicyPlanner` (a frozen policy
behind it, with seeded noise) and :func:`run_sync_episode` with per-step and per-chunk hooks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from frtc_data.errors import FrtcUserError
from frtc_data.sim import EpisodeSeeds, Observation, SimConfig, SimEnv
from frtc_data.sim.scenes import DEFAULT_SCENE, SceneVariant, scene_for_robot_type, scene_variant
from frtc_train.policies.base import FrozenPolicy
from frtc_train.recipe.validate_section import EPISODE_SECONDS

CAMERA_PREFIX = "observation.images."

StepHook = Callable[[int, np.ndarray, Observation], None]  # (step, action [A], obs after it)
ChunkHook = Callable[[int, np.ndarray, Observation], None]  # (step, chunk [H, A], obs used)


class ChunkPlanner(Protocol):
    """Maps an observation to a raw action chunk ``[H, A]`` (dataset units)."""

    def __call__(self, obs: Observation) -> np.ndarray: ...


@dataclass(frozen=True)
class RolloutConfig:
    """How chunks are executed."""

    execute: int = 8  # K: actions of each chunk executed before re-planning
    delay: int = 0  # d: control steps of inference; the robot holds meanwhile (sync)
    max_seconds: float = EPISODE_SECONDS  # episode time-out (simulated seconds)

    def __post_init__(self) -> None:
        if self.execute < 1 or self.delay < 0 or self.max_seconds <= 0:
            raise FrtcUserError(
                f"rollout needs execute >= 1, delay >= 0 and max_seconds > 0 (got "
                f"{self.execute}, {self.delay}, {self.max_seconds})"
            )


@dataclass(frozen=True)
class EpisodeOutcome:
    """Result of one closed-loop episode."""

    index: int
    success: bool
    steps: int  # control steps executed
    success_step: int | None  # step at which the scene reported success
    chunks: int  # chunks computed
    final_distance: float  # puck centre to goal centre at the end (metres)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return dict(self.__dict__)


def sim_camera(key: str) -> str:
    """Scene camera of a dataset camera key (``observation.images.scene`` -> ``scene``)."""
    return key.removeprefix(CAMERA_PREFIX)


class PolicyPlanner:
    """A frozen policy as a :class:`ChunkPlanner` with seeded flow noise."""

    def __init__(self, policy: FrozenPolicy, *, steps: int | None = None, seed: int = 0) -> None:
        self.policy = policy
        self.steps = steps
        self.generator = torch.Generator().manual_seed(int(seed))
        self.noise_dim = int(
            policy.to_policy_actions(torch.zeros(1, 1, policy.action_dim)).shape[-1]
        )

    @torch.no_grad()
    def __call__(self, obs: Observation) -> np.ndarray:
        """Encode the cameras, sample a chunk from fresh noise: raw ``[H, A]`` float64."""
        device = _device_of(self.policy)
        images = {}
        for key in self.policy.cameras:
            frame = obs.images.get(sim_camera(key))
            if frame is None:
                raise FrtcUserError(
                    f"the policy needs camera '{key}', which the scene does not render "
                    f"(it renders {', '.join(obs.images) or 'nothing'})"
                )
            images[key] = torch.from_numpy(np.ascontiguousarray(frame))[None].to(device)
        latents = self.policy.encode(images)
        state = torch.from_numpy(obs.state.astype(np.float32))[None].to(device)
        noise = torch.randn(
            (1, self.policy.chunk_size, self.noise_dim), generator=self.generator
        ).to(device)
        chunk = self.policy.sample(latents, state, noise, self.steps or _default_steps(self.policy))
        return chunk[0].double().cpu().numpy()


def _device_of(policy: FrozenPolicy) -> torch.device:
    device = getattr(policy, "device", None)
    return device if isinstance(device, torch.device) else torch.device("cpu")


def _default_steps(policy: FrozenPolicy) -> int:
    return int(getattr(policy, "num_steps", 10))


def run_sync_episode(
    env: SimEnv,
    planner: ChunkPlanner,
    first: Observation,
    config: RolloutConfig,
    *,
    index: int = 0,
    on_step: StepHook | None = None,
    on_chunk: ChunkHook | None = None,
) -> EpisodeOutcome:
    """Run one synchronous episode from ``first`` (what ``env.reset`` returned)."""
    max_steps = math.ceil(config.max_seconds * env.config.fps)
    obs, hold = first, env.config.hold_action(first.state)
    step = chunks = 0
    while step < max_steps and not obs.success:
        chunk = np.asarray(planner(obs), dtype=np.float64)
        if chunk.ndim != 2 or chunk.shape[0] < config.execute:
            raise FrtcUserError(
                f"the policy returned a chunk of shape {chunk.shape}; executing "
                f"{config.execute} actions needs at least that many (lower --execute)"
            )
        if on_chunk is not None:
            on_chunk(step, chunk, obs)
        chunks += 1
        plan = [hold] * config.delay + list(chunk[: config.execute])
        for action in plan:
            obs = env.step(action)
            step += 1
            hold = env.config.hold_action(obs.state, last=action)
            if on_step is not None:
                on_step(step, action, obs)
            if obs.success or step >= max_steps:
                break
    distance = float(np.linalg.norm(env.object_xy() - env.goal_xy()))
    success_step = step if obs.success else None
    return EpisodeOutcome(index, bool(obs.success), step, success_step, chunks, distance)


def resolve_scene(policy: object, name: str | None = None) -> SceneVariant:
    """The built-in scene to run ``policy`` in.

    ``name`` when given; else the scene the policy's training data came from (its
    ``robot_type``, recorded by the demo policy's trainer); else ``push``. A name that
    contradicts the training data is refused: the policy's actions mean something else there.
    """
    trained = scene_for_robot_type(str(getattr(policy, "robot_type", None) or ""))
    if name is None:
        return trained if trained is not None else scene_variant(DEFAULT_SCENE)
    chosen = scene_variant(name)
    if trained is not None and trained.name != chosen.name:
        raise FrtcUserError(
            f"the policy was trained on the '{trained.name}' scene ({trained.control} actions), "
            f"not '{chosen.name}': drop --scene or pass --scene {trained.name}"
        )
    return chosen


def evaluation_scene(seed: int, index: int) -> int:
    """The scene seed of evaluation episode ``index`` (as record-sim derives its scenes)."""
    return EpisodeSeeds.derive(seed, index).scene


def evaluate_episodes(
    policy: FrozenPolicy,
    indices: list[int],
    *,
    seed: int,
    config: RolloutConfig,
    sim: SimConfig,
    steps: int | None = None,
) -> list[EpisodeOutcome]:
    """Synchronous episodes ``indices`` of an evaluation seeded ``seed`` (one process)."""
    outcomes = []
    with SimEnv(sim) as env:
        for index in indices:
            first = env.reset(seed=evaluation_scene(seed, index))
            planner = PolicyPlanner(policy, steps=steps, seed=evaluation_scene(seed + 1, index))
            outcomes.append(run_sync_episode(env, planner, first, config, index=index))
    return outcomes


def wilson_interval(successes: int, total: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate."""
    if total <= 0:
        return 0.0, 1.0
    p = successes / total
    denom = 1 + z * z / total
    centre = (p + z * z / (2 * total)) / denom
    half = z * math.sqrt(p * (1 - p) / total + z * z / (4 * total * total)) / denom
    # the interval contains p exactly (rounding would put 1.0 just outside at k = n)
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))
