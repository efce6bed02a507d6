"""The oracle's look-ahead: a twin simulation stepped through the committed actions."""

from __future__ import annotations

import numpy as np

from frtc_data.sim import SimEnv


class Oracle:
    """Sees the execution-time observation of a :class:`SimEnv` without disturbing it.

    One twin environment is kept and reset to the main one's exact state for every look-ahead
    (``get_state``/``set_state``), so a look-ahead costs ``d`` control steps and one render.
    """

    def __init__(self, env: SimEnv) -> None:
        self.twin = env.fork(render=False)  # the same kind of env (built-in or by --env)

    def future(
        self, env: SimEnv, committed: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Images (camera -> uint8 ``[H, W, 3]``) and state ``[S]`` after ``committed [d, A]``."""
        snapshot = env.get_state()
        self.twin.set_state(snapshot)
        joints = self.twin.observe().state  # the state if nothing is committed (d = 0)
        for action in np.asarray(committed, np.float64):
            joints = self.twin.step(action).state
        return self.twin.render(), joints

    def close(self) -> None:
        """Release the twin's GL context."""
        self.twin.close()
