"""Camera keys: a policy's camera keys and an environment's camera names.

``observation.images.<name>`` reads the camera ``<name>``; LeRobot's MetaWorld key
``observation.image`` reads ``corner2`` (the mapping is :mod:`frtc_data.envs.keys`).
"""

from __future__ import annotations

import numpy as np

from frtc_data.envs.keys import env_camera


def sim_camera(key: str) -> str:
    """Environment camera of a policy camera key (``observation.images.scene`` -> ``scene``,
    ``observation.image`` -> ``corner2``)."""
    return env_camera(key)


def policy_images(keys: list[str], frames: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{key: frame}`` for the policy camera ``keys`` the environment's ``frames`` hold."""
    return {k: frames[sim_camera(k)] for k in keys if sim_camera(k) in frames}
