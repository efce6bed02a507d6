"""frtc's built-in MuJoCo robot: a 4-DoF arm pushing a puck onto a goal, recorded like a real rig.

    from frtc_data.sim import SimConfig, SimEnv
    env = SimEnv(SimConfig(image_size=(96, 96)))
    obs = env.reset(seed=0)                 # obs.state [4], obs.images {"scene", "wrist"}
    obs = env.step(obs.state)               # action: absolute joint targets [4]
    twin = env.fork()                       # exact copy (an oracle's look-ahead)

Importing this package selects a headless GL backend (``MUJOCO_GL``: egl, else osmesa).
See ``docs/sim.md``.
"""

from frtc_data.sim.env import (
    INITIAL_STATE_NAMES,
    Observation,
    SimConfig,
    SimEnv,
    SimState,
    check_initial_state,
    sample_initial_state,
)
from frtc_data.sim.rollout import EpisodeSeeds, RolloutResult, teleop_rollout
from frtc_data.sim.scene import CAMERA_NAMES, JOINT_NAMES
from frtc_data.sim.scenes import DEFAULT_SCENE, SCENES, SceneVariant, scene_variant
from frtc_data.sim.teleop import ScriptedTeleop

__all__ = [
    "CAMERA_NAMES",
    "DEFAULT_SCENE",
    "INITIAL_STATE_NAMES",
    "JOINT_NAMES",
    "SCENES",
    "EpisodeSeeds",
    "Observation",
    "RolloutResult",
    "SceneVariant",
    "ScriptedTeleop",
    "SimConfig",
    "SimEnv",
    "SimState",
    "check_initial_state",
    "sample_initial_state",
    "scene_variant",
    "teleop_rollout",
]
