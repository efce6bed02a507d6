"""Which environment a validation runs in: the built-in scene, or one chosen by name (``--env``).

The closed loop (:mod:`frtc_train.async_exec.loop`) and the oracle use only the interface that
:class:`frtc_data.sim.SimEnv` and the envs of :mod:`frtc_data.envs` share: ``reset(seed)``,
``step(action)``, ``observe``, ``render`` (camera -> uint8 ``[H, W, 3]``), ``get_state`` /
``set_state`` / ``fork`` (exact copies), ``target_of`` (the absolute target an action commands),
``object_xy`` / ``goal_xy``, and ``config.fps`` / ``config.hold_action``.
"""

from __future__ import annotations

import math
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_data.sim import CAMERA_NAMES, JOINT_NAMES, SimConfig, SimEnv, scene_variant
from frtc_train.rollout import sim_camera


def build_env(settings: Any, cameras: list[str]) -> Any:
    """The env of ``settings`` (a ``ValidationSettings``) without rendering on observe.

    ``cameras``: the policy's camera keys (``observation.images.<camera>``); an env chosen by
    name renders only those (the built-in scene renders its configured cameras).
    """
    size = (int(settings.image_size[0]), int(settings.image_size[1]))
    if settings.env:
        from frtc_data.envs import make_env

        names = tuple(dict.fromkeys(sim_camera(k) for k in cameras)) or None
        return make_env(settings.env, image_size=size, cameras=names, render=False)
    sim = SimConfig(
        image_size=size, jpeg_quality=settings.jpeg_quality, render=False,
        control=scene_variant(settings.scene).control,
    )  # fmt: skip
    return SimEnv(sim)


def episode_steps(settings: Any, env: Any) -> int:
    """The episode time-out in control steps: ``max_seconds`` at the env's rate, and at most a
    named env's own episode limit (LeRobot's ``episode_length``; MetaWorld: 400 steps, 5 s)."""
    steps = math.ceil(settings.max_seconds * env.config.fps)
    return min(steps, int(env.config.episode_length)) if settings.env else steps


def env_fps(settings: Any) -> int:
    """The control rate of the settings' env (without building it)."""
    if settings.env:
        from frtc_data.envs import parse_env_name
        from frtc_data.envs.metaworld import metaworld_config

        return metaworld_config(parse_env_name(settings.env).task).fps
    return SimConfig().fps


def check_policy_fits(policy: Any, env: Any, settings: Any) -> None:
    """Refuse a policy whose cameras, state or action do not fit the env (one line)."""
    if not settings.env:
        joints = len(JOINT_NAMES)
        missing = [k for k in policy.cameras if sim_camera(k) not in CAMERA_NAMES]
        if missing or policy.action_dim != joints or policy.state_dim != joints:
            raise FrtcUserError(
                f"the policy (cameras {', '.join(policy.cameras)}; state {policy.state_dim}, "
                f"action {policy.action_dim}) does not fit the MuJoCo scene (cameras "
                f"{', '.join(CAMERA_NAMES)}; {joints} joints): validate a policy trained on the "
                "simulated dataset"
            )
        return
    frames = env.render()
    state = env.reset(seed=0).state
    action = env.config.hold_action(state)
    missing = [k for k in policy.cameras if sim_camera(k) not in frames]
    if missing or policy.state_dim != len(state) or policy.action_dim != len(action):
        raise FrtcUserError(
            f"the policy (cameras {', '.join(policy.cameras)}; state {policy.state_dim}, action "
            f"{policy.action_dim}) does not fit {settings.env} (cameras "
            f"{', '.join(frames) or 'none'}; state {len(state)}, action {len(action)}): validate "
            "a policy trained on that env's dataset (frtc-data record-env)"
        )
