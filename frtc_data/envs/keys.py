"""The feature keys of an env's cameras, in datasets and in the policies trained on them.

frtc keys camera ``<name>`` ``observation.images.<name>``. LeRobot keys the one unnamed camera of
a gym env ``observation.image`` (``lerobot.envs.utils.preprocess_observation`` turns an env's
single ``pixels`` array into ``OBS_IMAGE``, and its ``agent_pos`` into ``observation.state``).
LeRobot's MetaWorld env renders ``corner2`` there, so LeRobot's MetaWorld datasets and the
checkpoints fine-tuned on them read ``corner2`` as ``observation.image`` (their state, the 4-wide
``agent_pos``, is frtc's MetaWorld state). This module is the one place the two spellings meet:
every verb maps a policy's key to the camera it renders, and a dataset's camera to its key,
through these two functions.
"""

from __future__ import annotations

CAMERA_PREFIX = "observation.images."  # frtc's key of camera <name>: observation.images.<name>
LEROBOT_IMAGE = "observation.image"  # LeRobot's key of an env's one camera (lerobot OBS_IMAGE)
LEROBOT_CAMERA = "corner2"  # the camera LeRobot's MetaWorld env renders as observation.image


def env_camera(key: str) -> str:
    """The env camera a policy or dataset key reads: ``observation.images.<name>`` -> ``<name>``,
    LeRobot's ``observation.image`` -> ``corner2``."""
    return LEROBOT_CAMERA if key == LEROBOT_IMAGE else key.removeprefix(CAMERA_PREFIX)


def camera_key(camera: str, lerobot: bool = False) -> str:
    """The key ``camera`` is written under: ``observation.images.<camera>``; with ``lerobot``,
    ``corner2`` as ``observation.image`` (LeRobot's MetaWorld datasets), the others unchanged."""
    return LEROBOT_IMAGE if lerobot and camera == LEROBOT_CAMERA else CAMERA_PREFIX + camera
