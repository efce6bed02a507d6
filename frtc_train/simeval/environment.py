"""The seam a simulator plugs into: what the simulation loop, the oracle and the videos need.

:class:`Environment` is the interface (docs/validation.md, "Environments"); the loop
(:func:`frtc_train.simeval.loop.run_episode`) drives any object that has these members.
:class:`MujocoEnvironment` is the built-in MuJoCo push scene (:class:`frtc_data.sim.SimEnv`)
behind it. Observations are :class:`frtc_data.sim.Observation`: ``state`` ``[S]`` (what the
policy reads as ``observation.state``), ``success`` (the scene's own criterion, latched by the
loop) and, when the environment renders on every step, ``images``.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from frtc_data.sim import Observation, SimConfig, SimEnv
from frtc_data.sim.env import JointSampleHook, jpeg_round_trip


class Environment(Protocol):
    """A simulator the loop can run a policy in; actions and states are ``[A]``/``[S]`` float."""

    @property
    def fps(self) -> float:
        """Control steps per simulated second."""
        ...

    def reset(self, seed: int) -> Observation:
        """Start the episode whose initial state ``seed`` draws; its first observation."""
        ...

    def step(self, action: np.ndarray) -> Observation:
        """Execute ``action`` ``[A]`` for one control step; the observation after it."""
        ...

    def observe(self) -> Observation:
        """The observation now (no step)."""
        ...

    def render(self) -> dict[str, np.ndarray]:
        """Camera frames now, camera name -> uint8 ``[H, W, 3]`` (the camera a policy key reads:
        :func:`frtc_train.simeval.cameras.sim_camera`)."""
        ...

    def hold_action(self, state: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """The action ``[A]`` that keeps the robot still at ``state`` after ``last`` ran."""
        ...

    def target_of(self, action: np.ndarray) -> np.ndarray:
        """The absolute command ``[A]`` ``action`` gives from now (the kinematics measure it)."""
        ...

    def snapshot(self) -> Any:
        """Everything that determines the future (for the oracle's look-ahead)."""
        ...

    def restore(self, snapshot: Any) -> None:
        """Return to a :meth:`snapshot`; stepping on must continue bit-identically."""
        ...

    def fork(self) -> Environment:
        """A twin in exactly this state (the oracle steps it; it need not render per step)."""
        ...

    def goal_distance(self) -> float:
        """How far the task is from done at the end of an episode (metres for the push scene)."""
        ...

    def close(self) -> None:
        """Release renderers and files."""
        ...


@runtime_checkable
class MixedRendering(Protocol):
    """An :class:`Environment` that can picture its robot and its objects from two different
    snapshots (the gap analysis' ``true_robot_<camera>`` and ``true_objects_<camera>`` rows)."""

    def render_mixed(self, robot: Any, objects: Any) -> dict[str, np.ndarray]:
        """Camera frames (as :meth:`Environment.render`) with the robot as in snapshot
        ``robot`` and everything else as in snapshot ``objects``; leaves ``robot`` restored."""
        ...


def episode_steps(seconds: float, fps: float) -> int:
    """Control steps of an episode time-out of ``seconds`` simulated seconds."""
    return math.ceil(seconds * fps)


class MujocoEnvironment:
    """The built-in MuJoCo push scene as an :class:`Environment`.

    ``MujocoEnvironment(SimConfig(...))`` opens a scene; :meth:`around` wraps an open
    :class:`SimEnv` (e.g. the recorder's, with ``on_joint_sample`` called at every 100 Hz
    follower joint sample inside a step).
    """

    def __init__(self, config: SimConfig | None = None) -> None:
        self.sim = SimEnv(config)
        self.on_joint_sample: JointSampleHook | None = None
        self.jpeg_quality: int | None = None

    @classmethod
    def around(
        cls,
        sim: SimEnv,
        on_joint_sample: JointSampleHook | None = None,
        jpeg_quality: int | None = None,
    ) -> MujocoEnvironment:
        """Wrap an open scene (closing the wrapper closes it); ``jpeg_quality`` passes
        :meth:`render`'s frames through a JPEG round trip (the scene's observations stay raw)."""
        env = cls.__new__(cls)
        env.sim, env.on_joint_sample, env.jpeg_quality = sim, on_joint_sample, jpeg_quality
        return env

    @property
    def config(self) -> SimConfig:
        """The scene's configuration."""
        return self.sim.config

    @property
    def fps(self) -> float:
        """Control rate."""
        return self.sim.config.fps

    def reset(self, seed: int) -> Observation:
        """The scene ``seed`` draws (as ``frtc-data record-sim`` draws its scenes)."""
        return self.sim.reset(seed=seed)

    def step(self, action: np.ndarray) -> Observation:
        """One control period with joint targets (or relative motion) ``action`` ``[4]``."""
        return self.sim.step(action, on_joint_sample=self.on_joint_sample)

    def observe(self) -> Observation:
        """The observation now."""
        return self.sim.observe()

    def render(self) -> dict[str, np.ndarray]:
        """Every configured camera (through the JPEG round trip when configured)."""
        return self._observed(self.sim.render())

    def render_mixed(self, robot: Any, objects: Any) -> dict[str, np.ndarray]:
        """Every camera with the arm as in snapshot ``robot`` and the objects as in snapshot
        ``objects`` (through the JPEG round trip when configured); leaves ``robot`` restored."""
        return self._observed(self.sim.render_mixed(robot, objects))

    def _observed(self, frames: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``frames`` as the cameras deliver them (the JPEG round trip when configured)."""
        if self.jpeg_quality is None:
            return frames
        return {k: jpeg_round_trip(v, self.jpeg_quality) for k, v in frames.items()}

    def hold_action(self, state: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
        """Hold the last absolute target (else the joints), or zero relative motion."""
        return self.sim.config.hold_action(state, last=last)

    def target_of(self, action: np.ndarray) -> np.ndarray:
        """Absolute joint targets of ``action``."""
        return self.sim.target_of(action)

    def snapshot(self) -> Any:
        """Physics, timers and success (:class:`frtc_data.sim.SimState`)."""
        return self.sim.get_state()

    def restore(self, snapshot: Any) -> None:
        """Restore a :meth:`snapshot`."""
        self.sim.set_state(snapshot)

    def fork(self) -> MujocoEnvironment:
        """A twin that renders only on demand."""
        return MujocoEnvironment.around(self.sim.fork(render=False))

    def goal_distance(self) -> float:
        """Puck centre to goal centre (metres)."""
        return float(np.linalg.norm(self.sim.object_xy() - self.sim.goal_xy()))

    def close(self) -> None:
        """Release the GL context."""
        self.sim.close()

    def __enter__(self) -> MujocoEnvironment:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
