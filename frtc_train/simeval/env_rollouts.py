"""``record-rollouts --env NAME``: the frozen policy's own asynchronous rollouts in a named env,
written as a LeRobot v3 dataset with ``record-env``'s layout.

Episode ``i`` resets as validation episode ``i`` of ``seed`` does and runs the ``stale`` mode
(as ``record-rollouts`` does in the built-in scene) with one delay ``d`` drawn from
``[d_min, d_max]`` for the whole episode (the built-in scene's recorder draws it per chunk; the
harness's loop takes one delay per episode). Frame ``t`` is the observation before executed
action ``t`` and that action as the env executed it (clipped to its action space, as
``record-env`` stores the expert's), the policy's cameras rendered at every step, at the policy's
training frame size unless asked otherwise, and stored under the keys the policy read (LeRobot's
``observation.image`` included), so a cache of the dataset fits the policy. Every episode is kept
(the policy's failures are data too); the summary counts the successes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.envs.keys import LEROBOT_IMAGE
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.simeval.cameras import sim_camera
from frtc_train.simeval.environment import Environment
from frtc_train.simeval.envs import NamedEnvironment, episode_limit
from frtc_train.simeval.loop import EpisodeTrace, LoopConfig, run_episode
from frtc_train.simeval.sync_eval import evaluation_scene
from frtc_train.simeval.validation import ValidationSettings, Validator

Progress = Callable[[int, int], None]


def _rollout(
    validator: Validator, index: int, delay: int
) -> tuple[EpisodeTrace, list[dict[str, np.ndarray]]]:
    """One ``stale`` episode at ``delay``; the policy's camera frames at every step."""
    s, env = validator.settings, validator.env
    frames: list[dict[str, np.ndarray]] = []
    first = env.reset(seed=evaluation_scene(s.seed, index))
    loop = LoopConfig(
        delay=delay,
        execute=s.execute,
        max_steps=episode_limit(s.max_seconds, env),
        measure_errors=False,
        task=s.task,
    )
    mode = validator.modes["stale"]
    trace = run_episode(
        env, first, validator.runtime(mode, delay), mode, loop,
        index=index, noise_seed=evaluation_scene(s.seed + 1, index),
        on_step=lambda e, _obs: frames.append(e.render()),
    )  # fmt: skip
    return trace, frames


def record_env_rollouts(
    policy_dir: Path,
    output: Path,
    episodes: int,
    *,
    env: str,
    backend: str = "demo",
    execute: int = 8,
    delays: tuple[int, int] = (1, 8),
    seed: int = 1,
    image_size: tuple[int, int] | None = None,
    max_seconds: float = 15.0,
    overwrite: bool = False,
    progress: Progress | None = None,
    policy_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Record ``episodes`` rollouts into the dataset ``output``; returns a JSON-able summary.

    ``image_size`` None: the policy's training frame size (its ``frame_size``, as ``validate``
    and ``evaluate-policy`` render), else 64x64. ``policy_options``: the policy builder's
    options (a VLA's ``vlm`` / ``tokenizer`` folder, ``dtype``, ``device``)."""
    from frtc_data.convert.sink import DatasetSink
    from frtc_data.envs import parse_env_name
    from frtc_data.envs.metaworld import ROBOT_TYPE, check_seed
    from frtc_data.envs.record import ExpertRecording, dataset_features

    low, high = int(delays[0]), int(delays[1])
    if not 1 <= low <= high <= execute:
        raise FrtcUserError(f"delays {low}..{high} must satisfy 1 <= d_min <= d_max <= K={execute}")
    check_seed(seed)
    parse_env_name(env)  # a misspelt env fails before the policy loads
    options = dict(policy_options or {})
    policy = build_policy(backend, Path(policy_dir), **options)
    size = policy_frame_size(policy, image_size)
    settings = ValidationSettings(
        policy_backend=backend, policy_dir=str(policy_dir), adapter_dir=None, modes=["stale"],
        policy_options=options,
        delays=[high], episodes=episodes, execute=execute, seed=seed,
        image_size=list(size), jpeg_quality=None,
        measure_errors=False, env=env, max_seconds=max_seconds,
    )  # fmt: skip
    validator = Validator(policy, {}, settings)
    cameras = tuple(sim_camera(k) for k in policy.cameras)
    spec = ExpertRecording(  # the dataset keys the policy read: a cache of it fits the policy
        env, 1, image_size=size, cameras=cameras,
        lerobot_keys=LEROBOT_IMAGE in policy.cameras,
    )  # fmt: skip
    features = dataset_features(spec)
    rng, started, wins, frames_written = np.random.default_rng(seed), time.perf_counter(), 0, 0
    task = settings.task or env  # the env's own instruction: the policy's and every frame's
    try:
        validator.check()
        fps = int(validator.env.fps)
        with DatasetSink(
            Path(output), fps=fps, robot_type=ROBOT_TYPE, features=features, overwrite=overwrite
        ) as sink:
            for i in range(episodes):
                trace, frames = _rollout(validator, i, int(rng.integers(low, high + 1)))
                for t, action in enumerate(trace.actions):  # stored as executed (in range)
                    row = {"observation.state": trace.states[t]}
                    row["action"] = executed_action(validator.env, action)
                    row |= {spec.key(c): frames[t][c] for c in cameras}
                    sink.add_frame(row, task)
                frames_written += sink.save_episode()
                wins += int(trace.success)
                if progress is not None:
                    progress(i + 1, episodes)
            sink.finalize()
    finally:
        validator.close()
    return {
        "env": env, "episodes": episodes, "successes": wins, "frames": frames_written,
        "delays": [low, high], "execute": execute, "seed": seed, "image_size": list(size),
        "policy_options": options, "seconds": time.perf_counter() - started,
    }  # fmt: skip


def policy_frame_size(policy: Any, image_size: tuple[int, int] | None) -> tuple[int, int]:
    """The frame size to render: ``image_size`` if given, else the policy's training frames
    (``frame_size``, what ``validate --env`` renders), else 64x64."""
    size = image_size or getattr(policy, "frame_size", None) or (64, 64)
    return int(size[0]), int(size[1])


def executed_action(env: Environment, action: np.ndarray) -> np.ndarray:
    """``action`` ``[A]`` as the env ``env`` executes it (a named env clips it to its action
    space, e.g. MetaWorld's ``[-1, 1]``): what the dataset stores, as ``record-env`` does."""
    return env.executed_action(action) if isinstance(env, NamedEnvironment) else action
