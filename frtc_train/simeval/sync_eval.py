"""``frtc-train evaluate-policy``: a frozen policy's synchronous success rate in the scene.

Synchronous execution with inference delay ``d``: at a chunk boundary the policy observes
the scene and computes a chunk of ``H`` actions; during the ``d`` control steps the
computation takes, the robot holds its last target while the world goes on; then the first
``K`` actions of the chunk are executed, and the loop repeats. ``d = 0`` is zero-latency
inference. An episode ends at success (the scene's own criterion) or after ``max_seconds``.
This is the ``sync`` mode of the one simulation loop (:func:`frtc_train.simeval.loop.run_episode`),
the same episodes ``frtc-train validate --modes sync`` runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from frtc_data.errors import FrtcUserError
from frtc_data.sim import EpisodeSeeds, SimConfig
from frtc_data.sim.scenes import DEFAULT_SCENE, SceneVariant, scene_for_robot_type, scene_variant
from frtc_train.policies.base import FrozenPolicy
from frtc_train.recipe.validate_section import EPISODE_SECONDS
from frtc_train.runtime.futurertc import FutureRTCRuntime
from frtc_train.simeval.environment import MujocoEnvironment, episode_steps
from frtc_train.simeval.loop import LoopConfig, run_episode
from frtc_train.simeval.modes import MODES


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
    """Synchronous episodes ``indices`` of an evaluation seeded ``seed`` (one process).

    Episode ``i`` starts from the scene ``evaluation_scene(seed, i)``; its flow noise is seeded
    with ``evaluation_scene(seed + 1, i)`` (as ``frtc-train validate`` seeds every mode).
    """
    runtime = FutureRTCRuntime(
        policy, None, execute=config.execute, delay=config.delay, mode=MODES["sync"].runtime,
        steps=steps,
    )  # fmt: skip
    outcomes = []
    with MujocoEnvironment(replace(sim, render=False)) as env:
        loop = LoopConfig(
            delay=config.delay, execute=config.execute,
            max_steps=episode_steps(config.max_seconds, env.fps),
        )  # fmt: skip
        for index in indices:
            first = env.reset(seed=evaluation_scene(seed, index))
            trace = run_episode(
                env, first, runtime, MODES["sync"], loop, index=index,
                noise_seed=evaluation_scene(seed + 1, index),
            )  # fmt: skip
            outcome = (trace.success, trace.steps, trace.success_step, len(trace.chunks))
            outcomes.append(EpisodeOutcome(index, *outcome, trace.final_distance))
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
