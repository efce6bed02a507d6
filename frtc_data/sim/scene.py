"""The built-in push scene: model loading, names, dimensions and the arm's kinematics.

The arm is SCARA-like: ``shoulder`` and ``elbow`` are hinges about z (radians) that place the
tool axis in the table plane, ``lift`` is a vertical slide (metres, 0 = paddle just above the
table) and ``wrist`` turns the paddle about z (radians). State and action vectors are ordered as
:data:`JOINT_NAMES`.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from frtc_data.sim.gl import import_mujoco

import_mujoco()  # chooses the GL backend (or disables rendering) before the plain import below
import mujoco  # noqa: E402  # isort: skip

JOINT_NAMES: tuple[str, ...] = ("shoulder", "elbow", "lift", "wrist")
CAMERA_NAMES: tuple[str, ...] = ("scene", "wrist")
SCENE_FILE = "push_scene.xml"

LINK1 = 0.22  # shoulder -> elbow, metres
LINK2 = 0.20  # elbow -> tool axis, metres
PADDLE_Z0 = 0.019  # paddle centre height at lift = 0, metres
PADDLE_HALF_THICKNESS = 0.01
PUCK_RADIUS = 0.025
PUCK_Z = 0.0151
GOAL_RADIUS = 0.045
SUCCESS_RADIUS = 0.03  # puck centre within this distance of the goal centre counts as "in goal"

# Puck and goal centres are drawn from this box (metres), at least MIN_SEPARATION apart.
WORKSPACE_X = (0.17, 0.35)
WORKSPACE_Y = (-0.15, 0.15)
MIN_SEPARATION = 0.10
MAX_SEPARATION = 0.22


def load_model(height: int = 96, width: int = 96) -> mujoco.MjModel:
    """Load the packaged MJCF with an offscreen buffer of at least ``height`` x ``width``."""
    text = resources.files("frtc_data.sim").joinpath("assets", SCENE_FILE).read_text()
    model = mujoco.MjModel.from_xml_string(text)
    model.vis.global_.offheight = max(int(height), int(model.vis.global_.offheight))
    model.vis.global_.offwidth = max(int(width), int(model.vis.global_.offwidth))
    return model


def tool_xy(q: np.ndarray) -> np.ndarray:
    """Tool-axis position in the table plane ``[2]`` for joint vector ``q`` ``[4]`` (FK)."""
    a1, a12 = q[0], q[0] + q[1]
    return np.array(
        [LINK1 * np.cos(a1) + LINK2 * np.cos(a12), LINK1 * np.sin(a1) + LINK2 * np.sin(a12)]
    )


def paddle_yaw(q: np.ndarray) -> float:
    """World yaw of the paddle's face normal (radians) for joint vector ``q`` ``[4]``."""
    return float(q[0] + q[1] + q[3])


def inverse_kinematics(xy: np.ndarray, yaw: float, lift: float, q_now: np.ndarray) -> np.ndarray:
    """Joint targets ``[4]`` putting the tool axis at ``xy``, the paddle normal at ``yaw``.

    The elbow stays on the positive branch; the paddle is symmetric under a half turn, so the
    wrist angle closest to the current one (``q_now[3]``) is chosen. Unreachable points are
    projected onto the reachable annulus.
    """
    radius = float(np.hypot(xy[0], xy[1]))
    r_min, r_max = abs(LINK1 - LINK2) + 0.06, LINK1 + LINK2 - 1e-3
    radius_c = min(max(radius, r_min), r_max)
    heading = float(np.arctan2(xy[1], xy[0]))
    cos_q2 = (radius_c**2 - LINK1**2 - LINK2**2) / (2.0 * LINK1 * LINK2)
    q2 = float(np.arccos(np.clip(cos_q2, -1.0, 1.0)))
    q1 = heading - float(np.arctan2(LINK2 * np.sin(q2), LINK1 + LINK2 * np.cos(q2)))
    wrist = yaw - q1 - q2
    wrist = float(q_now[3] + _wrap_half_turn(wrist - q_now[3]))
    wrist = float(np.clip(wrist, -3.0, 3.0))
    return np.array([q1, q2, lift, wrist])


def _wrap_half_turn(angle: float) -> float:
    """Wrap an angle into ``[-pi/2, pi/2)`` (the paddle looks the same after half a turn)."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)
