"""The built-in scenes: one MuJoCo push task, two ways of commanding the arm.

``push``
    absolute joint targets: the action is where each joint should go. A chunk planned from a
    stale observation still points at the right places, so this scene is quasi-static: stale
    observations barely hurt and correcting the state is enough (the control case).
``push-relative``
    relative joint targets: the action is the target minus the joints measured at that tick,
    and the arm executes ``target = joints + action`` (LIBERO's delta end-effector control in
    joint space). A chunk planned from a stale observation, executed from its start, replays
    motion that has already happened, and the image is what shows where the arm and puck are
    now: the regime FutureRTC is for.
``push-slide``
    ``push-relative`` with the table's and the puck's sliding friction at 0.1 instead of 0.35:
    the puck slides on after a push, so during a delay it moves in ways only the images show,
    and a replayed stale chunk pushes it again (decision 55).

All record the same topics (``docs/sim.md``); the preset decides how the action is stored, and
the robot_type it writes tells replay and validation which scene (physics included) to rebuild.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from frtc_data.errors import FrtcUserError, did_you_mean

CONTROLS = ("absolute", "relative")
OPERATORS = ("human", "steady")  # the scripted teleoperators (frtc_data.sim.teleop)


@dataclass(frozen=True)
class SceneVariant:
    """A built-in scene: how the action commands the arm and how recordings convert."""

    name: str  # --scene value
    control: str  # "absolute" | "relative": see SimConfig.control
    preset: str  # frtc-data convert --preset for its recordings
    robot_type: str  # the preset's robot_type (info.json), which tells replay the control
    summary: str
    sliding_friction: float | None = None  # SimConfig.sliding_friction (None: the scene file's)

    def sim_options(self) -> dict[str, Any]:
        """The :class:`~frtc_data.sim.SimConfig` fields that make this scene's physics."""
        return {"control": self.control, "sliding_friction": self.sliding_friction}


SCENES: dict[str, SceneVariant] = {
    v.name: v
    for v in (
        SceneVariant(
            "push", "absolute", "frtc-sim", "frtc_sim_push",
            "absolute joint targets (quasi-static: state correction suffices)",
        ),
        SceneVariant(
            "push-relative", "relative", "frtc-sim-relative", "frtc_sim_push_relative",
            "joint targets relative to the measured joints (stale chunks replay motion)",
        ),
        SceneVariant(
            "push-slide", "relative", "frtc-sim-slide", "frtc_sim_push_slide",
            "push-relative with a puck that slides on after a push (friction 0.1)",
            sliding_friction=0.1,
        ),
    )
}  # fmt: skip
DEFAULT_SCENE = "push"


def scene_variant(name: str) -> SceneVariant:
    """The scene called ``name``; an unknown name says the nearest one."""
    if name not in SCENES:
        raise FrtcUserError(
            f"unknown scene '{name}'{did_you_mean(name, SCENES)}; choose from {', '.join(SCENES)}"
        )
    return SCENES[name]


def scene_for_robot_type(robot_type: str) -> SceneVariant | None:
    """The built-in scene a dataset's ``robot_type`` names, or None for another robot."""
    return next((v for v in SCENES.values() if v.robot_type == robot_type), None)
