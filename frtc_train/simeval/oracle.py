"""The oracle's look-ahead: a twin simulation stepped through the committed actions."""

from __future__ import annotations

import numpy as np

from frtc_train.simeval.environment import Environment


class Oracle:
    """Sees the execution-time observation of an :class:`Environment` without disturbing it.

    One twin (:meth:`Environment.fork`) is kept and restored to the main one's exact state for
    every look-ahead (``snapshot``/``restore``), so a look-ahead costs ``d`` steps and one render.
    """

    def __init__(self, env: Environment) -> None:
        self.twin = env.fork()

    def future(
        self, env: Environment, committed: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Images (camera -> uint8 ``[H, W, 3]``) and state ``[S]`` after ``committed [d, A]``."""
        self.twin.restore(env.snapshot())
        joints = self.twin.observe().state
        for action in np.asarray(committed, np.float64):
            joints = self.twin.step(action).state
        return self.twin.render(), joints

    def close(self) -> None:
        """Release the twin's renderer."""
        self.twin.close()
