"""``MetaWorldEnv``: a MetaWorld task, built through LeRobot's env config, as frtc's env interface.

The same interface as the built-in :class:`frtc_data.sim.SimEnv` (reset/step/observe/render,
``get_state``/``set_state``/``fork``, ``config.fps``, ``config.hold_action``, ``target_of``), so
the closed-loop harness drives either. Built the way ``lerobot-eval`` builds it:
``lerobot.envs.configs.MetaworldEnv`` (rate, episode limit) and ``lerobot.envs.metaworld``'s gym
env (``MT1`` task, seeded object placement, the ``corner2`` camera moved as LeRobot moves it); the
wrapper then steps MetaWorld's own env and renders with its own small renderer, because the
gym wrapper renders a 480x480 frame at every step and resets itself on success.

Action ``[4]``: relative end-effector motion ``dx, dy, dz`` in ``[-1, 1]`` (x ``action_scale`` =
1 cm per step) and the gripper effort (``-1`` open .. ``1`` closed), as MetaWorld takes it.
State ``[4]``: LeRobot's ``agent_pos`` (hand xyz in metres, gripper opening 0..1).
Images: ``uint8 [H, W, 3]`` per camera, rendered only when asked (``observe`` with
``config.render``, or :meth:`render`), with shadows, reflections and multisampling off (the
skybox stays: LeRobot's frames have its grey background, and it costs no measurable time).
"""

from __future__ import annotations

import copy
import importlib
import re
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from frtc_data.envs.compat import ensure_metaworld_compat, mujoco
from frtc_data.errors import FrtcUserError, closest, did_you_mean
from frtc_data.sim.env import Observation
from frtc_data.sim.gl import gl_error

CAMERAS = ("corner2", "corner", "corner3", "topview", "behindGripper", "gripperPOV")
# MetaWorld's XML mounts its three fixed corner cameras upside down (their image "up" axis points
# at the floor: written for mujoco-py, which read pixels bottom-up); MuJoCo's renderer draws them
# upside down, so their frames are turned by 180 degrees: corner2 as LeRobot turns it (its
# observation.image), corner and corner3 the same way. topview and the gripper cameras are upright.
FLIPPED = ("corner2", "corner", "corner3")
STATE_NAMES = ("hand_x", "hand_y", "hand_z", "gripper_open")
ACTION_NAMES = ("dx", "dy", "dz", "gripper")
ROBOT_TYPE = "sawyer_metaworld_relative_eef"  # info.json robot_type: relative EEF actions
HAND_TASKS = ("reach-v3", "reach-wall-v3")  # the hand is what reaches the goal (goal_distance)
_NOT_STATE = frozenset({"model", "data", "mujoco_renderer"})  # MuJoCo objects, not copied
_MODEL_ARRAYS = ("body_pos", "body_quat", "site_pos", "cam_pos", "cam_quat")  # reset moves them


@dataclass(frozen=True)
class MetaWorldConfig:
    """Task, cameras and image size of a :class:`MetaWorldEnv` (rates from LeRobot's config)."""

    task: str = "push-v3"  # MetaWorld v3 task name (lerobot.envs.metaworld.TASK_DESCRIPTIONS)
    image_size: tuple[int, int] = (64, 64)  # (height, width) of every camera
    cameras: tuple[str, ...] = ("corner2",)  # which cameras render() returns
    render: bool = True  # reset()/step() return images
    fps: int = 80  # control rate (LeRobot's MetaworldEnv.fps; 5 physics steps of 2.5 ms)
    episode_length: int = 400  # episode limit in control steps (LeRobot's episode_length)
    control: str = "relative_eef"

    def __post_init__(self) -> None:
        height, width = self.image_size
        if not (8 <= height <= 1024 and 8 <= width <= 1024):
            raise FrtcUserError(f"image size {height}x{width} is outside 8..1024 pixels")
        check_cameras(self.cameras)

    @property
    def hold_steps(self) -> int:
        """MetaWorld's success is instantaneous (its ``success`` flag)."""
        return 1

    def hold_action(self, state: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """The action ``[4]`` that holds the hand still: no motion, the last gripper effort
        (open, ``-1``, before any action)."""
        del state
        grip = float(last[-1]) if last is not None else -1.0
        return np.array([0.0, 0.0, 0.0, grip])


def check_cameras(cameras: tuple[str, ...]) -> None:
    """Refuse an unknown camera (naming the nearest) or one named twice (one line)."""
    for camera in cameras:
        if camera not in CAMERAS:
            raise FrtcUserError(
                f"unknown MetaWorld camera {camera!r}{camera_hint(camera)}; it has "
                f"{', '.join(CAMERAS)}"
            )
    if len(set(cameras)) != len(cameras):
        raise FrtcUserError(f"cameras {', '.join(cameras)} name a camera twice")


def camera_hint(camera: str) -> str:
    """What the unknown camera name ``camera`` most likely meant: several cameras in one
    argument, a dataset key instead of a camera, or the nearest spelling."""
    from frtc_data.envs.keys import LEROBOT_CAMERA, LEROBOT_IMAGE, env_camera

    parts = [part for part in re.split(r"[,\s]+", camera) if part]
    if len(parts) > 1:
        return f" (name each camera on its own, separated by spaces: {' '.join(parts)})"
    if camera == LEROBOT_IMAGE:
        return (
            f" ({LEROBOT_IMAGE} is LeRobot's key of the camera {LEROBOT_CAMERA}: name "
            f"{LEROBOT_CAMERA}, and record-env --lerobot-keys writes it under that key)"
        )
    if env_camera(camera) in CAMERAS:
        return f" ({camera} is the dataset key of the camera {env_camera(camera)!r}: name that)"
    return did_you_mean(camera, CAMERAS)


def lerobot_config(task: str) -> Any:
    """LeRobot's ``MetaworldEnv`` env config for ``task`` (``episode_length``, ``fps``)."""
    from lerobot.envs.factory import make_env_config

    return make_env_config("metaworld", task=task)


def lerobot_metaworld() -> Any:
    """LeRobot's MetaWorld module (task names, descriptions, scripted experts, gym env); a
    one-line error when it does not import next to the installed MetaWorld (its task table
    names each task's expert class in ``metaworld.policies``, which another MetaWorld renames)."""
    ensure_metaworld_compat()
    try:
        module = importlib.import_module("lerobot.envs.metaworld")
    except (ImportError, AttributeError) as err:
        raise FrtcUserError(
            f"LeRobot's MetaWorld env does not import with the installed MetaWorld ({err}); "
            "install the one lerobot 0.6.1 pins: pip install frtc[metaworld] (metaworld==3.0.0)"
        ) from err
    return module


def check_task(task: str) -> str:
    """``task`` if LeRobot knows it and has its scripted expert (LeRobot's gym env builds one
    for every task), else a one-line error with the nearest names and the list."""
    lerobot = lerobot_metaworld()
    if task in lerobot.TASK_DESCRIPTIONS:
        if task not in lerobot.TASK_POLICY_MAPPING:
            raise FrtcUserError(
                f"LeRobot lists the MetaWorld task {task!r} but has no scripted expert for it "
                "(lerobot.envs.metaworld.TASK_POLICY_MAPPING), which its MetaWorld env needs: "
                "install lerobot 0.6.1 with metaworld==3.0.0 (pip install frtc[metaworld])"
            )
        return task
    known = sorted(lerobot.TASK_DESCRIPTIONS)
    raise FrtcUserError(
        f"{task_problem(task)}; the {len(known)} MetaWorld v3 tasks are {', '.join(known)}"
    )


def task_problem(task: str) -> str:
    """What is wrong with the unknown task name ``task``, with the nearest valid names."""
    from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS

    parts = [part for part in re.split(r"[,\s]+", task) if part]
    listed = "," in task or all(task_stem(part) in task_stems() for part in parts)
    if len(parts) > 1 and listed:  # LeRobot's --env.task takes a comma list
        names = [(nearest_tasks(part, n=1) or [part])[0] for part in parts]
        return (
            f"{task!r} names {len(parts)} tasks and frtc runs one task per --env "
            f"(metaworld:TASK): run each on its own, {', '.join(f'metaworld:{n}' for n in names)}"
        )
    if re.fullmatch(r"m[lt]\d+", task.strip().lower()):
        return f"{task!r} is a MetaWorld benchmark and frtc runs one task (metaworld:TASK)"
    group = DIFFICULTY_TO_TASKS.get(task.strip().lower())
    if group:
        return (
            f"{task!r} is LeRobot's group of {len(group)} tasks and frtc runs one task "
            f"(metaworld:TASK), e.g. {', '.join(group[:3])}"
        )
    near = nearest_tasks(task)
    hint = f" (did you mean {', '.join(near)}?)" if near else ""
    if re.search(r"-v(?!3$)\d+$", task.strip().lower()):
        hint += "; MetaWorld 3.0 has v3 tasks only"
    return f"unknown MetaWorld task {task!r}{hint}"


def nearest_tasks(task: str, n: int = 3) -> list[str]:
    """Up to ``n`` known task names nearest ``task``: its spelling as a v3 name first (see
    :func:`task_stem`), then by spelling."""
    stems = task_stems()
    stem = task_stem(task)
    exact = [stems[stem]] if stem in stems else []
    near = [stems[found] for found in closest(stem, stems, n=n)]
    return list(dict.fromkeys(exact + near))[:n]


def task_stems() -> dict[str, str]:
    """Every task's name without its version -> the name (``push`` -> ``push-v3``)."""
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    return {name.removesuffix("-v3"): name for name in TASK_DESCRIPTIONS}


def task_stem(task: str) -> str:
    """``task`` as a versionless v3 name: case, ``_`` or spaces for ``-``, any version,
    LeRobot's ``metaworld-`` prefix, MetaWorld's ``-goal-observable``/``-goal-hidden`` env
    names and its class names (``SawyerPushEnvV3``, ``sawyer_push_v3``) -> ``push``."""
    stem = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "-", task.strip())  # SawyerPushEnvV3
    stem = re.sub(r"[\s_]+", "-", stem.lower()).removeprefix("metaworld-")
    stem = re.sub(r"-goal-(observable|hidden)$", "", stem)
    stem = re.sub(r"(-env)?-v\d+$", "", stem)
    return stem.removeprefix("sawyer-")


def metaworld_config(task: str, **kwargs: Any) -> MetaWorldConfig:
    """A :class:`MetaWorldConfig` with LeRobot's rate and episode limit for ``task``."""
    cfg = lerobot_config(check_task(task))
    return MetaWorldConfig(task=task, fps=cfg.fps, episode_length=cfg.episode_length, **kwargs)


@dataclass(frozen=True)
class MetaWorldState:
    """An exact snapshot of a :class:`MetaWorldEnv`: physics, the task's Python state, and
    the model arrays MetaWorld's reset moves (object bodies, goal sites)."""

    physics: np.ndarray  # mj_getState(mjSTATE_INTEGRATION)
    python: dict[str, Any] = field(repr=False)  # MetaWorld env attributes (goal, path length)
    model: dict[str, np.ndarray] = field(repr=False)
    step: int = 0
    success: bool = False
    raw_obs: np.ndarray = field(default_factory=lambda: np.zeros(39), repr=False)


class MetaWorldEnv:
    """One MetaWorld task: reset(seed), step(action), success, episode limit, exact copies."""

    def __init__(self, config: MetaWorldConfig | None = None, _inner: Any = None) -> None:
        self.config = config or MetaWorldConfig()
        ensure_metaworld_compat()
        from lerobot.envs.metaworld import TASK_DESCRIPTIONS, TASK_POLICY_MAPPING

        check_task(self.config.task)
        self.task_description: str = TASK_DESCRIPTIONS[self.config.task]
        self._expert_cls = TASK_POLICY_MAPPING[self.config.task]
        self.inner = _inner if _inner is not None else _build_inner(self.config)
        self.model, self.data = self.inner.model, self.inner.data
        self.model.vis.quality.offsamples = 0  # no multisampling: software GL pays per sample
        self._renderer: Any = None
        self._spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._step = 0
        self._success = False
        self._raw: np.ndarray = np.zeros(39)  # MetaWorld's full observation (the expert's)

    # -- episode --------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> Observation:
        """Start an episode; ``seed`` draws the object and goal placement (LeRobot's seeding).

        ``seed``: a non-negative integer (numpy's generator refuses others), or None to go on
        from the current random state."""
        if seed is not None:
            self.inner.seed(check_seed(seed))
        raw, _ = self.inner.reset(seed=seed)
        self._raw = np.asarray(raw, np.float64)
        self._step, self._success = 0, False
        return self.observe()

    def step(self, action: np.ndarray) -> Observation:
        """Apply one relative EEF action ``[4]`` (one control period) and observe."""
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (4,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action must be 4 finite values (dx, dy, dz, gripper), got {action!r}"
            )
        if self._step >= self.inner.max_path_length:
            raise ValueError(f"MetaWorld episodes end at {self.inner.max_path_length} steps")
        raw, _, _, _, info = self.inner.step(self.executed_action(action).astype(np.float32))
        self._raw = np.asarray(raw, np.float64)
        self._step += 1
        self._success = self._success or bool(info.get("success", 0.0))
        return self.observe()

    def observe(self) -> Observation:
        """The observation now (renders the cameras when ``config.render``)."""
        images = self.render() if self.config.render else {}
        return Observation(
            state=self.state(), images=images, time_ns=self.time_ns, step=self._step,
            success=self._success,
        )  # fmt: skip

    def state(self) -> np.ndarray:
        """``[4]`` LeRobot's ``agent_pos``: hand xyz (m) and gripper opening (0 closed .. 1)."""
        return self._raw[:4].copy()

    def expert(self) -> Any:
        """A fresh scripted expert (``metaworld.policies``); ``expert_action`` asks it."""
        return self._expert_cls()

    def expert_action(self, expert: Any) -> np.ndarray:
        """The expert's action ``[4]`` for the current full MetaWorld observation ``[39]``."""
        with warnings.catch_warnings():  # MetaWorld warns at every call that it clips to [-1, 1]
            warnings.simplefilter("ignore", UserWarning)
            action = expert.get_action(self._raw)
        return self.executed_action(action)  # what is stored is what MetaWorld executes

    def executed_action(self, action: np.ndarray) -> np.ndarray:
        """The action ``[4]`` MetaWorld executes for ``action``: each value clipped to its action
        space ``[-1, 1]`` (MetaWorld clips the motion, MuJoCo the gripper's control range)."""
        return np.clip(np.asarray(action, np.float64), -1.0, 1.0)

    def target_of(self, action: np.ndarray) -> np.ndarray:
        """The absolute target ``[4]`` that ``action`` commands now: the mocap position it
        moves to (metres, clipped to MetaWorld's box) and the gripper effort."""
        a = self.executed_action(action)
        pos = self.data.mocap_pos[0] + a[:3] * self.inner.action_scale
        pos = np.clip(pos, self.inner.mocap_low, self.inner.mocap_high)
        return np.concatenate([pos, a[3:4]])

    # -- readings -------------------------------------------------------------------------

    @property
    def success(self) -> bool:
        """True once MetaWorld's ``success`` flag was set in this episode."""
        return self._success

    @property
    def time_ns(self) -> int:
        """Simulated time since reset (integer ns: control steps x 1/fps)."""
        return self._step * 1_000_000_000 // self.config.fps

    def object_xy(self) -> np.ndarray:
        """The task object's centre ``[2]`` (metres)."""
        return np.asarray(self.inner._get_pos_objects()[:2], np.float64).copy()

    def goal_xy(self) -> np.ndarray:
        """The goal ``[2]`` (metres)."""
        return np.asarray(self.inner._target_pos[:2], np.float64).copy()

    # -- rendering ------------------------------------------------------------------------

    def render(self) -> dict[str, np.ndarray]:
        """Render every configured camera: name -> uint8 ``[H, W, 3]`` RGB."""
        renderer = self._ensure_renderer()
        frames = {}
        for camera in self.config.cameras:
            renderer.update_scene(self.data, camera=camera)
            image = renderer.render()
            frames[camera] = np.ascontiguousarray(image[::-1, ::-1]) if camera in FLIPPED else image
        return frames

    def _ensure_renderer(self) -> Any:
        if self._renderer is None:
            height, width = self.config.image_size
            fit_offscreen_buffer(self.model, height, width)
            try:
                self._renderer = mujoco.Renderer(self.model, height, width)
            except Exception as err:
                raise gl_error(err) from err
            flags = self._renderer.scene.flags
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION"):  # the skybox stays, as LeRobot's
                flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        return self._renderer

    def close(self) -> None:
        """Release the GL context and MetaWorld's env."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.inner.close()

    def __enter__(self) -> MetaWorldEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- exact copies ---------------------------------------------------------------------

    def get_state(self) -> MetaWorldState:
        """Snapshot everything that determines the future (physics, task state, success)."""
        size = mujoco.mj_stateSize(self.model, self._spec)
        physics = np.empty(size, dtype=np.float64)
        mujoco.mj_getState(self.model, self.data, physics, self._spec)
        python = {k: v for k, v in vars(self.inner).items() if k not in _NOT_STATE}
        model = {name: getattr(self.model, name).copy() for name in _MODEL_ARRAYS}
        return MetaWorldState(
            physics=physics, python=copy.deepcopy(python), model=model, step=self._step,
            success=self._success, raw_obs=self._raw.copy(),
        )  # fmt: skip

    def set_state(self, state: MetaWorldState) -> None:
        """Restore a :meth:`get_state` snapshot; stepping on continues bit-identically."""
        for name, values in state.model.items():
            getattr(self.model, name)[:] = values
        for key, value in copy.deepcopy(state.python).items():
            setattr(self.inner, key, value)
        mujoco.mj_setState(self.model, self.data, state.physics, self._spec)
        mujoco.mj_forward(self.model, self.data)
        for site in self.inner._target_site_config:  # as MetaWorld's step leaves the goal sites
            self.inner._set_pos_site(*site)
        self._step, self._success = state.step, state.success
        self._raw = state.raw_obs.copy()

    # -- frtc_train.simeval's Environment protocol (the names the unified loop uses) ------

    @property
    def fps(self) -> float:
        """Control steps per simulated second."""
        return float(self.config.fps)

    def hold_action(self, state: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """See :meth:`MetaWorldConfig.hold_action`."""
        return self.config.hold_action(state, last=last)

    def snapshot(self) -> MetaWorldState:
        """:meth:`get_state`."""
        return self.get_state()

    def restore(self, snapshot: MetaWorldState) -> None:
        """:meth:`set_state`."""
        self.set_state(snapshot)

    def goal_distance(self) -> float:
        """How far the task is from its goal now (metres): the distance in space from what the
        task moves to MetaWorld's goal ``_target_pos``, the hand (``tcp_center``) in the reach
        tasks (their puck never moves), else the task object's centre (a top-down button sits
        above its goal: the table plane alone reads 0 before it is pressed)."""
        inner = self.inner
        moved = inner.tcp_center if self.config.task in HAND_TASKS else inner._get_pos_objects()
        return float(np.linalg.norm(np.asarray(moved[:3]) - np.asarray(inner._target_pos[:3])))

    def fork(self, render: bool = False) -> MetaWorldEnv:
        """A new environment in exactly this state (no rendering by default; skips ``MT1``)."""
        inner = type(self.inner)(render_mode=None, camera_name=self.inner.camera_name)
        twin = MetaWorldEnv(replace(self.config, render=render), _inner=inner)
        twin.set_state(self.get_state())
        return twin


def _build_inner(config: MetaWorldConfig) -> Any:
    """MetaWorld's env for ``config.task`` as LeRobot's gym wrapper builds it (MT1 task set,
    seeded object placement, ``corner2`` moved)."""
    from lerobot.envs.metaworld import MetaworldEnv as LeRobotMetaworldEnv

    cfg = lerobot_config(config.task)
    wrapper = LeRobotMetaworldEnv(task=config.task, camera_name="corner2", **cfg.gym_kwargs)
    wrapper._ensure_env()  # what its reset() runs first; its reset would render 480x480
    return wrapper._env


def check_seed(seed: Any) -> int:
    """``seed`` as an int if it is a non-negative integer, else a one-line error."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FrtcUserError(f"a MetaWorld seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def fit_offscreen_buffer(model: Any, height: int, width: int) -> None:
    """Grow the model's offscreen framebuffer (MetaWorld's XML: 640x480) to ``width x height``,
    which MuJoCo's renderer needs before it opens its context."""
    buffer = model.vis.global_
    buffer.offwidth, buffer.offheight = max(buffer.offwidth, width), max(buffer.offheight, height)
