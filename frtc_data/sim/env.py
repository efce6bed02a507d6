"""``SimEnv``: the push scene as a reusable, deterministic environment.

Action ``[4]``, ordered as ``JOINT_NAMES`` (rad, rad, m, rad), held for one control period:
with ``control="absolute"`` the joint targets of the position actuators (the leader arm); with
``control="relative"`` the targets minus the joints the state reports at that tick (the arm
goes to ``state + action``). State: the follower's joint
positions ``[4]`` as its 100 Hz joint-state stream last reported them (what a real rig's policy
reads). Images: ``uint8 [H, W, 3]`` RGB per camera. The puck and goal poses are never in the state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.sim import scene
from frtc_data.sim.gl import gl_error, import_mujoco
from frtc_data.sim.scenes import CONTROLS

import_mujoco()  # chooses the GL backend (or disables rendering) before the plain import below
import mujoco  # noqa: E402  # isort: skip

INITIAL_STATE_VERSION = 1.0
INITIAL_STATE_NAMES: tuple[str, ...] = (
    "version",
    *(f"q0.{name}" for name in scene.JOINT_NAMES),
    "puck_x",
    "puck_y",
    "puck_yaw",
    "goal_x",
    "goal_y",
)
HOME = np.array([-1.1, 2.3, 0.07, 0.0])  # retracted arm, paddle lifted, radians / metres

DATASET_KEYS = {"state": "observation.state", "image": "observation.images.", "action": "action"}
SLIDING_GEOMS = ("table", "puck")  # the contact a sliding_friction sets (the paddle keeps its own)
JointSampleHook = Callable[[int], None]  # called with the sample's time in ns since reset


@dataclass(frozen=True)
class SimConfig:
    """Rates, image size and cameras of a :class:`SimEnv`."""

    fps: int = 30  # control rate: one step() lasts 1/fps s
    joint_hz: int = 100  # rate of the follower joint samples the state reports
    physics_hz: int = 600  # physics rate; a multiple of fps and of joint_hz
    image_size: tuple[int, int] = (96, 96)  # (height, width) of every camera
    cameras: tuple[str, ...] = scene.CAMERA_NAMES  # which cameras render() returns
    render: bool = True  # reset()/step() return images
    hold_time_s: float = 0.5  # puck in goal this long = success
    success_radius: float = scene.SUCCESS_RADIUS  # metres, puck centre to goal centre
    jpeg_quality: int | None = None  # observe through a JPEG round trip, as the recorder stores
    control: str = "absolute"  # "absolute" joint targets | "relative" to the reported joints
    sliding_friction: float | None = None  # table and puck (None: the scene file's 0.35)

    def __post_init__(self) -> None:
        if self.control not in CONTROLS:
            raise FrtcUserError(
                f"sim control must be one of {', '.join(CONTROLS)}, got {self.control!r}"
            )
        for name in ("fps", "joint_hz", "physics_hz"):
            if int(getattr(self, name)) <= 0:
                raise FrtcUserError(f"sim {name} must be positive, got {getattr(self, name)}")
        if self.physics_hz % self.fps or self.physics_hz % self.joint_hz:
            raise FrtcUserError(
                f"sim physics_hz {self.physics_hz} must be a multiple of fps {self.fps} and "
                f"joint_hz {self.joint_hz}"
            )
        height, width = self.image_size
        if not (8 <= height <= 2048 and 8 <= width <= 2048):
            raise FrtcUserError(
                f"image size {height}x{width} (--size H W) is outside 8..2048 pixels"
            )
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise FrtcUserError(
                f"jpeg_quality (--jpeg-quality) must be in 1..100, got {self.jpeg_quality}"
            )
        if self.sliding_friction is not None and not 0.0 < self.sliding_friction <= 2.0:
            raise FrtcUserError(
                f"sim sliding_friction must be in (0, 2], got {self.sliding_friction}"
            )
        unknown = [c for c in self.cameras if c not in scene.CAMERA_NAMES]
        if unknown:
            raise FrtcUserError(
                f"unknown camera {unknown[0]!r}; the scene has {scene.CAMERA_NAMES}"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return self.physics_hz // self.fps

    def hold_action(self, state: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """The action ``[4]`` that holds the arm still: the last absolute target ``last`` (else
        the joints ``state`` ``[4]``), or zero relative motion."""
        state = np.asarray(state, dtype=np.float64)
        if self.control == "relative":
            return np.zeros_like(state)
        return np.asarray(last if last is not None else state, dtype=np.float64).copy()

    @property
    def hold_steps(self) -> int:
        """Control steps the puck must stay in the goal."""
        return max(1, round(self.hold_time_s * self.fps))


@dataclass
class Observation:
    """What the robot observes after a reset or a step."""

    state: np.ndarray  # [4] float64 newest follower joint sample
    images: dict[str, np.ndarray]  # camera -> uint8 [H, W, 3] (empty when rendering is off)
    time_ns: int  # simulated time since reset
    step: int  # control steps since reset
    success: bool  # the puck has stayed in the goal for hold_time_s

    def as_frame(self) -> dict[str, np.ndarray]:
        """The observation under the dataset's feature keys (``--preset frtc-sim``).

        ``observation.state`` float32 ``[4]``; ``observation.images.<camera>`` uint8 ``[H, W, 3]``.
        """
        frame = {DATASET_KEYS["state"]: self.state.astype(np.float32)}
        for camera, image in self.images.items():
            frame[DATASET_KEYS["image"] + camera] = image
        return frame


@dataclass(frozen=True)
class SimState:
    """An exact snapshot of a :class:`SimEnv` (physics and bookkeeping)."""

    physics: np.ndarray  # mj_getState(mjSTATE_INTEGRATION)
    substep: int
    in_goal_steps: int
    success: bool
    joint_sample: np.ndarray = field(repr=False)  # [4]
    initial_state: np.ndarray = field(repr=False)  # [len(INITIAL_STATE_NAMES)]


class SimEnv:
    """The push scene: reset, step, render, success and exact state copies."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        height, width = self.config.image_size
        self.model = scene.load_model(height, width)
        self.model.opt.timestep = 1.0 / self.config.physics_hz
        if self.config.sliding_friction is not None:
            for geom in SLIDING_GEOMS:
                self.model.geom_friction[self.model.geom(geom).id, 0] = self.config.sliding_friction
        self.data = mujoco.MjData(self.model)
        self._renderer: mujoco.Renderer | None = None
        self._arm_qpos = np.array([self.model.joint(n).qposadr[0] for n in scene.JOINT_NAMES])
        self._arm_dof = np.array([self.model.joint(n).dofadr[0] for n in scene.JOINT_NAMES])
        self._puck_qpos = int(self.model.joint("puck").qposadr[0])
        self._goal_mocap = int(self.model.body("goal").mocapid[0])
        self._spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._substep = 0
        self._in_goal_steps = 0
        self._success = False
        self._joint_sample = HOME.copy()
        self._initial_state = sample_initial_state(np.random.default_rng(0))
        self.reset(initial_state=self._initial_state)

    # -- episode --------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, initial_state: np.ndarray | None = None
    ) -> Observation:
        """Start an episode: from ``initial_state`` exactly, else a scene drawn from ``seed``."""
        if initial_state is None:
            initial_state = sample_initial_state(np.random.default_rng(seed))
        vector = check_initial_state(initial_state)
        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        q0 = vector[1:5]
        data.qpos[self._arm_qpos] = q0
        data.ctrl[:] = q0
        puck_x, puck_y, yaw, goal_x, goal_y = vector[5:10]
        p = self._puck_qpos
        data.qpos[p : p + 7] = [
            puck_x,
            puck_y,
            scene.PUCK_Z,
            np.cos(yaw / 2),
            0,
            0,
            np.sin(yaw / 2),
        ]
        data.mocap_pos[self._goal_mocap] = [goal_x, goal_y, 0.0006]
        mujoco.mj_forward(model, data)
        self._initial_state = vector
        self._substep = 0
        self._in_goal_steps = 0
        self._success = False
        self._joint_sample = data.qpos[self._arm_qpos].copy()
        return self.observe()

    def step(
        self, action: np.ndarray, on_joint_sample: JointSampleHook | None = None
    ) -> Observation:
        """Hold joint targets ``action`` ``[4]`` for one control period and observe.

        ``on_joint_sample(t_ns)`` runs at every follower joint sample inside the period (the
        simulation is at that instant), which lets a recorder publish 100 Hz streams.
        """
        target = np.asarray(action, dtype=np.float64).reshape(-1)
        if target.shape != (len(scene.JOINT_NAMES),) or not np.all(np.isfinite(target)):
            raise ValueError(f"action must be 4 finite joint targets, got {action!r}")
        self.data.ctrl[:] = self.target_of(target)
        every = self.config.physics_hz // self.config.joint_hz
        for _ in range(self.config.substeps):
            mujoco.mj_step(self.model, self.data)
            self._substep += 1
            if self._substep % every == 0:
                self._joint_sample = self.data.qpos[self._arm_qpos].copy()
                if on_joint_sample is not None:
                    on_joint_sample(self.time_ns)
        self._update_success()
        return self.observe()

    def _update_success(self) -> None:
        distance = float(np.linalg.norm(self.object_xy() - self.goal_xy()))
        self._in_goal_steps = (
            self._in_goal_steps + 1 if distance < self.config.success_radius else 0
        )
        if self._in_goal_steps >= self.config.hold_steps:
            self._success = True

    def observe(self) -> Observation:
        """The observation at the current instant (renders the cameras when enabled)."""
        images = self.render() if self.config.render else {}
        return Observation(
            state=self._joint_sample.copy(),
            images=images,
            time_ns=self.time_ns,
            step=self._substep // self.config.substeps,
            success=self._success,
        )

    def target_of(self, action: np.ndarray) -> np.ndarray:
        """The absolute joint targets ``[4]`` that ``action`` commands now (the leader arm).

        A relative action is a float32 command (as a dataset stores it) added to the reported
        joints at the dataset's precision (float32), so a converted recording (leader minus
        follower, both float32) replays bit for bit: relative control integrates every error.
        """
        action = np.asarray(action, dtype=np.float64)
        if self.config.control == "absolute":
            return action.copy()
        return self._reported_joints() + _float32(action)

    def action_for(self, target: np.ndarray) -> np.ndarray:
        """The action ``[4]`` that commands absolute joint targets ``target`` now."""
        target = np.asarray(target, dtype=np.float64)
        if self.config.control == "absolute":
            return target.copy()
        return _float32(target - self._reported_joints())

    def _reported_joints(self) -> np.ndarray:
        """The newest joint sample at the dataset's precision (float32), as float64 ``[4]``."""
        return _float32(self._joint_sample)

    # -- readings -------------------------------------------------------------------------

    @property
    def success(self) -> bool:
        """True once the puck has stayed in the goal region for ``hold_time_s``."""
        return self._success

    @property
    def time_ns(self) -> int:
        """Simulated time since reset, integer nanoseconds (exact: counted in substeps)."""
        return self._substep * 1_000_000_000 // self.config.physics_hz

    @property
    def initial_state(self) -> np.ndarray:
        """The vector ``[len(INITIAL_STATE_NAMES)]`` that resets this episode exactly."""
        return self._initial_state.copy()

    def follower_position(self) -> np.ndarray:
        """Follower joint positions ``[4]`` now (not the last 100 Hz sample)."""
        return self.data.qpos[self._arm_qpos].copy()

    def follower_velocity(self) -> np.ndarray:
        """Follower joint velocities ``[4]`` (rad/s, m/s)."""
        return self.data.qvel[self._arm_dof].copy()

    def follower_effort(self) -> np.ndarray:
        """Actuator forces ``[4]`` (N·m, N)."""
        return self.data.actuator_force.copy()

    def object_xy(self) -> np.ndarray:
        """Puck centre ``[2]`` in the table plane (metres); not part of the state."""
        return self.data.qpos[self._puck_qpos : self._puck_qpos + 2].copy()

    def goal_xy(self) -> np.ndarray:
        """Goal centre ``[2]`` (metres); not part of the state."""
        return self.data.mocap_pos[self._goal_mocap, :2].copy()

    # -- rendering ------------------------------------------------------------------------

    def render(self) -> dict[str, np.ndarray]:
        """Render every configured camera: name -> uint8 ``[H, W, 3]`` RGB."""
        renderer = self._ensure_renderer()
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        frames = {}
        for camera in self.config.cameras:
            renderer.update_scene(self.data, camera=camera)
            frames[camera] = renderer.render()
        if self.config.jpeg_quality is not None:
            frames = {k: jpeg_round_trip(v, self.config.jpeg_quality) for k, v in frames.items()}
        return frames

    def render_mixed(self, robot: SimState, objects: SimState) -> dict[str, np.ndarray]:
        """Every camera with the arm (and so the wrist camera) as in ``robot`` and the objects
        (every position that is not an arm joint, and the mocap goal) as in ``objects``:
        camera -> uint8 ``[H, W, 3]``.

        A diagnostic picture, not a physical state: the scene is left in ``robot``.
        """
        arm = np.zeros(self.model.nq, dtype=bool)
        arm[self._arm_qpos] = True
        self.set_state(objects)
        data = self.data
        placed = data.qpos[~arm].copy(), data.mocap_pos.copy(), data.mocap_quat.copy()
        self.set_state(robot)
        data.qpos[~arm], data.mocap_pos[:], data.mocap_quat[:] = placed
        try:
            return self.render()
        finally:
            self.set_state(robot)

    def _ensure_renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            height, width = self.config.image_size
            try:
                self._renderer = mujoco.Renderer(self.model, height, width)
            except Exception as err:
                raise gl_error(err) from err
        return self._renderer

    def close(self) -> None:
        """Release the GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- exact copies ---------------------------------------------------------------------

    def get_state(self) -> SimState:
        """Snapshot everything that determines the future (physics, timers, success)."""
        size = mujoco.mj_stateSize(self.model, self._spec)
        physics = np.empty(size, dtype=np.float64)
        mujoco.mj_getState(self.model, self.data, physics, self._spec)
        return SimState(
            physics=physics,
            substep=self._substep,
            in_goal_steps=self._in_goal_steps,
            success=self._success,
            joint_sample=self._joint_sample.copy(),
            initial_state=self._initial_state.copy(),
        )

    def set_state(self, state: SimState) -> None:
        """Restore a :meth:`get_state` snapshot; stepping on continues bit-identically."""
        mujoco.mj_setState(self.model, self.data, state.physics, self._spec)
        mujoco.mj_kinematics(self.model, self.data)
        self._substep = state.substep
        self._in_goal_steps = state.in_goal_steps
        self._success = state.success
        self._joint_sample = state.joint_sample.copy()
        self._initial_state = state.initial_state.copy()

    def fork(self, render: bool = False) -> SimEnv:
        """A new environment in exactly this state (e.g. for an oracle); no rendering by default."""
        config = replace(self.config, render=render)
        twin = SimEnv(config)
        twin.set_state(self.get_state())
        return twin


def _float32(values: np.ndarray) -> np.ndarray:
    """``values`` rounded to float32, as float64."""
    return np.asarray(values).astype(np.float32).astype(np.float64)


def encode_jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    """JPEG bytes (uint8 ``[n]``) of an RGB uint8 ``[H, W, 3]`` image."""
    ok, data = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return data.reshape(-1)


def jpeg_round_trip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` after JPEG encoding and decoding (what a recording's camera stream holds)."""
    decoded = cv2.imdecode(encode_jpeg(rgb, quality), cv2.IMREAD_COLOR_RGB)
    if decoded is None:
        raise RuntimeError("JPEG decoding failed")
    return decoded


def sample_initial_state(rng: np.random.Generator) -> np.ndarray:
    """Draw a scene ``[len(INITIAL_STATE_NAMES)]``: puck and goal apart, values float32-exact."""
    while True:
        puck = rng.uniform(
            [scene.WORKSPACE_X[0], scene.WORKSPACE_Y[0]],
            [scene.WORKSPACE_X[1], scene.WORKSPACE_Y[1]],
        )
        goal = rng.uniform(
            [scene.WORKSPACE_X[0], scene.WORKSPACE_Y[0]],
            [scene.WORKSPACE_X[1], scene.WORKSPACE_Y[1]],
        )
        if scene.MIN_SEPARATION <= np.linalg.norm(goal - puck) <= scene.MAX_SEPARATION:
            break
    yaw = rng.uniform(-np.pi, np.pi)
    vector = np.array([INITIAL_STATE_VERSION, *HOME, puck[0], puck[1], yaw, goal[0], goal[1]])
    return vector.astype(np.float32).astype(np.float64)


def check_initial_state(initial_state: np.ndarray) -> np.ndarray:
    """Validate an initial-state vector and return it as float64."""
    vector = np.asarray(initial_state, dtype=np.float64).reshape(-1)
    if vector.shape != (len(INITIAL_STATE_NAMES),) or not np.all(np.isfinite(vector)):
        raise FrtcUserError(
            f"initial state must be {len(INITIAL_STATE_NAMES)} finite values "
            f"{INITIAL_STATE_NAMES}, got shape {vector.shape}"
        )
    if vector[0] != INITIAL_STATE_VERSION:
        raise FrtcUserError(
            f"initial state has scene version {vector[0]:g}, this frtc expects "
            f"{INITIAL_STATE_VERSION:g}: record the episodes again with this frtc"
        )
    return vector
