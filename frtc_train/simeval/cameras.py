"""Camera keys: a policy's ``observation.images.<name>`` keys and an environment's camera names."""

from __future__ import annotations

import numpy as np

CAMERA_PREFIX = "observation.images."  # the dataset's image key prefix (frtc_data.sim.DATASET_KEYS)


def sim_camera(key: str) -> str:
    """Environment camera of a policy camera key (``observation.images.scene`` -> ``scene``)."""
    return key.removeprefix(CAMERA_PREFIX)


def policy_images(keys: list[str], frames: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{key: frame}`` for the policy camera ``keys`` the environment's ``frames`` hold."""
    return {k: frames[sim_camera(k)] for k in keys if sim_camera(k) in frames}
