"""Which environment a validation runs in: the built-in scene, or one chosen by name (``--env``).

Both come out as an :class:`~frtc_train.simeval.environment.Environment`, the interface the
loop, the oracle and the videos use. An env by name (:mod:`frtc_data.envs`, e.g.
``metaworld:push-v3``) is wrapped by :class:`NamedEnvironment`; it renders only the policy's
cameras and its episodes end at its own episode limit at the latest.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from frtc_data.envs.keys import LEROBOT_CAMERA, LEROBOT_IMAGE
from frtc_data.errors import FrtcUserError
from frtc_data.sim import CAMERA_NAMES, JOINT_NAMES, Observation, SimConfig, scene_variant
from frtc_train.simeval.cameras import sim_camera
from frtc_train.simeval.environment import Environment, MujocoEnvironment, episode_steps


class NamedEnvironment:
    """An env of :mod:`frtc_data.envs` (``reset``/``step``/``render``/``get_state``/``set_state``/
    ``fork``/``object_xy``/``goal_xy``, ``config.fps``/``config.hold_action``) as an
    :class:`Environment`."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    @property
    def fps(self) -> float:
        """Control rate."""
        return float(self.inner.config.fps)

    @property
    def episode_length(self) -> int:
        """The env's own episode limit in control steps (LeRobot's ``episode_length``)."""
        return int(self.inner.config.episode_length)

    def reset(self, seed: int) -> Observation:
        """The episode ``seed`` draws (object and goal placement)."""
        obs: Observation = self.inner.reset(seed=seed)
        return obs

    def step(self, action: np.ndarray) -> Observation:
        """One control step with ``action`` ``[A]``."""
        obs: Observation = self.inner.step(action)
        return obs

    def observe(self) -> Observation:
        """The observation now."""
        obs: Observation = self.inner.observe()
        return obs

    def render(self) -> dict[str, np.ndarray]:
        """The policy's cameras now, camera name -> uint8 ``[H, W, 3]``."""
        frames: dict[str, np.ndarray] = self.inner.render()
        return frames

    def hold_action(self, state: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """The env's still action (zero motion for relative end-effector actions)."""
        action: np.ndarray = self.inner.config.hold_action(state, last=last)
        return action

    def executed_action(self, action: np.ndarray) -> np.ndarray:
        """What the env executes for ``action`` ``[A]`` (MetaWorld: clipped to ``[-1, 1]``)."""
        executed: np.ndarray = self.inner.executed_action(action)
        return executed

    def target_of(self, action: np.ndarray) -> np.ndarray:
        """The absolute command ``action`` gives from now."""
        target: np.ndarray = self.inner.target_of(action)
        return target

    def snapshot(self) -> Any:
        """Physics plus the task's Python state (exact)."""
        return self.inner.get_state()

    def restore(self, snapshot: Any) -> None:
        """Return to a :meth:`snapshot`."""
        self.inner.set_state(snapshot)

    def fork(self) -> NamedEnvironment:
        """A twin in exactly this state that renders only on demand."""
        return NamedEnvironment(self.inner.fork(render=False))

    def goal_distance(self) -> float:
        """How far the task is from its goal (metres): the env's own measure."""
        return float(self.inner.goal_distance())

    def close(self) -> None:
        """Release the renderer."""
        self.inner.close()


def build_environment(settings: Any, cameras: list[str]) -> Environment:
    """The env of ``settings`` (``ValidationSettings``: ``env``, ``scene``, ``image_size``,
    ``jpeg_quality``) without rendering on every step; ``cameras``: the policy's camera keys."""
    size = (int(settings.image_size[0]), int(settings.image_size[1]))
    if getattr(settings, "env", None):
        from frtc_data.envs import make_env

        check_env_cameras(settings.env, cameras)
        names = tuple(dict.fromkeys(sim_camera(k) for k in cameras)) or None
        return NamedEnvironment(
            make_env(settings.env, image_size=size, cameras=names, render=False)
        )
    sim = SimConfig(
        image_size=size, jpeg_quality=settings.jpeg_quality, render=False,
        **scene_variant(settings.scene).sim_options(),
    )  # fmt: skip
    return MujocoEnvironment(sim)


def check_env_cameras(env: str, cameras: list[str]) -> None:
    """Refuse policy camera keys that name no camera of the env ``env`` (one line, before the
    env is built): ``observation.images.<name>`` reads the env's camera ``<name>``, LeRobot's
    ``observation.image`` reads ``corner2`` (:mod:`frtc_data.envs.keys`)."""
    from frtc_data.envs import parse_env_name

    if parse_env_name(env).suite != "metaworld":
        return
    from frtc_data.envs.metaworld import CAMERAS

    missing = [k for k in cameras if sim_camera(k) not in CAMERAS]
    if missing:
        key = missing[0]
        raise FrtcUserError(
            f"the policy reads camera {key}: unknown MetaWorld camera '{sim_camera(key)}'; {env} "
            f"has {', '.join(CAMERAS)}, and a policy camera observation.images.<name> reads the "
            f"env's camera <name> ({LEROBOT_IMAGE}, LeRobot's MetaWorld key, reads "
            f"{LEROBOT_CAMERA}): validate a policy trained on a dataset with those keys "
            "(frtc-data record-env --cameras ...)"
        )


def episode_limit(max_seconds: float, env: Environment) -> int:
    """The episode time-out in control steps: ``max_seconds`` at the env's rate, and at most a
    named env's own limit (MetaWorld through LeRobot: 400 steps)."""
    steps = episode_steps(max_seconds, env.fps)
    limit = getattr(env, "episode_length", None)
    return min(steps, int(limit)) if limit is not None else steps


def env_fps(settings: Any) -> float:
    """The control rate of the settings' env (without building it)."""
    if getattr(settings, "env", None):
        from frtc_data.envs import parse_env_name
        from frtc_data.envs.metaworld import metaworld_config

        return float(metaworld_config(parse_env_name(settings.env).task).fps)
    return float(SimConfig().fps)


def check_policy_rate(policy: Any, settings: Any) -> None:
    """Refuse a policy trained at another control rate than the settings' env runs: its chunk
    steps are ``1 / fps`` seconds of the training data (a policy that records no rate, a VLA
    or an older demo policy, is not checked)."""
    trained = getattr(policy, "fps", None)
    runs = env_fps(settings)
    if trained is None or abs(float(trained) - runs) < 1e-6:
        return
    where = f"--env {settings.env}" if getattr(settings, "env", None) else "the built-in scene"
    raise FrtcUserError(
        f"the policy was trained on data at {float(trained):g} fps, but {where} runs at "
        f"{runs:g} fps, so each of its chunk steps would last another time: train it on data "
        f"recorded at {runs:g} fps (record-sim --fps {runs:g}, and the same fps in the convert "
        "mapping)"
    )


def env_task(name: str) -> str | None:
    """The language instruction of the env ``name``: LeRobot's description of the MetaWorld task
    (``lerobot.envs.metaworld.TASK_DESCRIPTIONS``, what ``lerobot-eval`` sends and
    ``record-env`` writes as every frame's task); None for a suite without one."""
    from frtc_data.envs import parse_env_name

    spec = parse_env_name(name)
    if spec.suite != "metaworld":
        return None
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    return str(TASK_DESCRIPTIONS[spec.task])


def default_task(settings: Any) -> str | None:
    """The instruction every chunk carries when no ``--task`` is given (``ValidationSettings``:
    ``env``, ``scene``): under an env its own (:func:`env_task`), in the built-in scene its
    preset's ``task`` (``frtc-data convert --preset``, what every frame of its datasets carries)."""
    if getattr(settings, "env", None):
        return env_task(settings.env)
    from frtc_data.presets import load_preset

    task = load_preset(scene_variant(settings.scene).preset).get("task")
    return None if task is None else str(task)


def check_scene_fits(policy: Any) -> None:
    """Refuse a policy whose cameras, state or action do not fit the built-in scene (one line:
    validate and record-rollouts, before any episode)."""
    joints = len(JOINT_NAMES)
    missing = [k for k in policy.cameras if sim_camera(k) not in CAMERA_NAMES]
    if missing or policy.action_dim != joints or policy.state_dim != joints:
        raise FrtcUserError(
            f"the policy (cameras {', '.join(policy.cameras)}; state {policy.state_dim}, "
            f"action {policy.action_dim}) does not fit the MuJoCo scene (cameras "
            f"{', '.join(CAMERA_NAMES)}; {joints} joints): pass a policy trained on the "
            "simulated dataset (its cameras observation.images.<camera>), or --env for another "
            "environment"
        )


def check_policy_fits(policy: Any, env: Environment, settings: Any) -> None:
    """Refuse a policy whose cameras, state or action do not fit the env (one line)."""
    if not getattr(settings, "env", None):
        check_scene_fits(policy)
        return
    frames = env.render()
    state = env.reset(seed=0).state
    action = env.hold_action(state)
    missing = [k for k in policy.cameras if sim_camera(k) not in frames]
    differs = [
        part
        for part, bad in (
            ("cameras", missing),
            ("state", policy.state_dim != len(state)),
            ("action", policy.action_dim != len(action)),
        )
        if bad
    ]
    if differs:
        raise FrtcUserError(
            f"the policy (cameras {', '.join(policy.cameras)}; state {policy.state_dim}, action "
            f"{policy.action_dim}) does not fit {settings.env} (cameras "
            f"{', '.join(frames) or 'none'}; state {len(state)}, action {len(action)}): the "
            f"{' and the '.join(differs)} do not match; validate a policy trained on that env's "
            "dataset (frtc-data record-env)"
        )
