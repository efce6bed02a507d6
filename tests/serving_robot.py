"""A LeRobot ``Robot`` without hardware, so LeRobot's own ``RobotClient`` can run in a test.

Its joints go to the last absolute targets it was sent (a perfect position controller); its
cameras return seeded random frames. It records every action it executes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot

JOINTS = ["shoulder.pos", "elbow.pos", "lift.pos", "wrist.pos"]
CAMERAS = {"scene": (32, 32), "wrist": (32, 32)}


@RobotConfig.register_subclass("frtc_loopback")
@dataclass(kw_only=True)
class LoopbackRobotConfig(RobotConfig):
    """Configuration of :class:`LoopbackRobot` (LeRobot finds the class next to its config)."""

    start: tuple[float, ...] = (-1.1, 2.3, 0.07, 0.0)


class LoopbackRobot(Robot):
    """Joints = the last targets; ``executed`` holds every action sent to it, as ``[A]``."""

    config_class = LoopbackRobotConfig
    name = "frtc_loopback"

    def __init__(self, config: LoopbackRobotConfig) -> None:
        super().__init__(config)
        self.joints = np.array(config.start, dtype=np.float64)
        self.rng = np.random.default_rng(0)
        self.executed: list[np.ndarray] = []
        self.connected = False

    @property
    def observation_features(self) -> dict[str, Any]:
        return {**dict.fromkeys(JOINTS, float), **{c: (*hw, 3) for c, hw in CAMERAS.items()}}

    @property
    def action_features(self) -> dict[str, Any]:
        return dict.fromkeys(JOINTS, float)

    @property
    def is_connected(self) -> bool:
        return self.connected

    def connect(self, calibrate: bool = True) -> None:
        del calibrate
        self.connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        return None

    def configure(self) -> None:
        return None

    def get_observation(self) -> dict[str, Any]:
        obs: dict[str, Any] = {j: float(v) for j, v in zip(JOINTS, self.joints, strict=True)}
        for camera, (h, w) in CAMERAS.items():
            obs[camera] = self.rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        return obs

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        self.joints = np.array([action[j] for j in JOINTS], dtype=np.float64)
        self.executed.append(self.joints.copy())
        return action

    def disconnect(self) -> None:
        self.connected = False
