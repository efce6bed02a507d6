"""``frtc-train evaluate-policy``: a frozen policy's synchronous success rate in the scene.

Synchronous execution with inference delay ``d``: at a chunk boundary the policy observes
the scene and computes a chunk of ``H`` actions; during the ``d`` control steps the
computation takes, the robot holds its last target while the world goes on; then the first
``K`` actions of the chunk are executed, and the loop repeats. ``d = 0`` is zero-latency
inference. An episode ends at success (the scene's own criterion) or after ``max_seconds``.
It is the ``sync`` mode of ``frtc-train validate`` (the one simulation loop): evaluate-policy
runs :func:`frtc_train.simeval.validation.run_validation` with ``modes=["sync"]``. This module
holds what both share: the scene a policy runs in, the evaluation scenes' seeds, the Wilson
interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from frtc_data.errors import FrtcUserError
from frtc_data.sim import EpisodeSeeds
from frtc_data.sim.scenes import DEFAULT_SCENE, SceneVariant, scene_for_robot_type, scene_variant
from frtc_train.recipe.validate_section import EPISODE_SECONDS


@dataclass(frozen=True)
class RolloutConfig:
    """How chunks are executed."""

    execute: int = 8  # K: actions of each chunk executed before re-planning
    delay: int = 0  # d: control steps of inference; the robot holds meanwhile (sync)
    max_seconds: float = EPISODE_SECONDS  # episode time-out (simulated seconds)

    def __post_init__(self) -> None:
        for option, value, bad, need in (
            ("--execute", self.execute, self.execute < 1, ">= 1 action per chunk"),
            ("--delay", self.delay, self.delay < 0, ">= 0 control steps"),
            ("--max-seconds", self.max_seconds, not self.max_seconds > 0, "> 0 seconds"),
        ):
            if bad:
                raise FrtcUserError(f"{option} must be {need}, got {value:g}")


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
