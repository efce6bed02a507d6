"""The oracle's look-ahead: a twin simulation stepped through the committed actions."""

from __future__ import annotations

import numpy as np

from frtc_train.simeval.environment import Environment, MixedRendering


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

    def mixed(
        self, env: Environment, committed: np.ndarray, robot_at_handoff: bool
    ) -> dict[str, np.ndarray]:
        """Images after ``committed [d, A]`` with one part of the scene kept as it is now: the
        robot at the handoff and the objects as now (``robot_at_handoff``), or the reverse.

        Raises TypeError for an environment that is not :class:`MixedRendering`.
        """
        if not isinstance(self.twin, MixedRendering):
            raise TypeError(f"{type(self.twin).__name__} cannot render robot and objects apart")
        now = env.snapshot()
        self.twin.restore(now)
        for action in np.asarray(committed, np.float64):
            self.twin.step(action)
        handoff = self.twin.snapshot()
        robot, objects = (handoff, now) if robot_at_handoff else (now, handoff)
        return self.twin.render_mixed(robot, objects)

    def close(self) -> None:
        """Release the twin's renderer."""
        self.twin.close()
