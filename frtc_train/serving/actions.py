"""The actions a server has sent, by timestep: what the robot executes during the delay.

With LeRobot's ``latest_only`` aggregation the client executes, at each timestep, the last
action the server sent for it. So when an observation of step ``g`` arrives, the actions the
robot runs while the next chunk is computed (the *committed* actions ``a[g..g+d-1]``) are the
ones this log holds for those timesteps. A timestep nothing was sent for (the first chunk of a
connection, or a client whose queue ran dry) is a *hold*: the robot stays where it is.
"""

from __future__ import annotations

import numpy as np

from frtc_train.adapter.rollforward import AbsoluteRollForward, RollForward


def hold_action(state: np.ndarray, action_dim: int, rollforward: RollForward | None) -> np.ndarray:
    """The action ``[A]`` that keeps the robot still at ``state`` ``[S]``.

    Absolute targets (an ``absolute`` roll-forward, or no roll-forward and ``A == S``): the
    current values of the mapped state dims; every other action space: zeros.
    """
    hold = np.zeros(action_dim, dtype=np.float64)
    if isinstance(rollforward, AbsoluteRollForward):
        hold[rollforward.action_dims] = np.asarray(state, np.float64)[rollforward.state_dims]
    elif rollforward is None and state.shape[-1] == action_dim:
        hold[:] = state
    return hold


class ActionLog:
    """timestep -> the ``[A]`` action last sent for it (one connection)."""

    def __init__(self, action_dim: int, rollforward: RollForward | None) -> None:
        self.action_dim = int(action_dim)
        self.rollforward = rollforward
        self.sent: dict[int, np.ndarray] = {}

    def clear(self) -> None:
        """Forget everything (a new connection)."""
        self.sent.clear()

    def record(self, first: int, actions: np.ndarray) -> None:
        """``actions`` ``[n, A]`` were sent for timesteps ``first .. first + n - 1``."""
        for i, action in enumerate(np.asarray(actions, np.float64)):
            self.sent[first + i] = action

    def committed(self, g: int, d: int, state: np.ndarray) -> np.ndarray:
        """``[d, A]``: what runs at timesteps ``g .. g + d - 1`` (holds where nothing was sent).

        A hold after a sent absolute target keeps that target (the robot stays at it).
        """
        absolute = isinstance(self.rollforward, AbsoluteRollForward) or (
            self.rollforward is None and state.shape[-1] == self.action_dim
        )
        hold = hold_action(state, self.action_dim, self.rollforward)
        before = self.sent.get(g - 1)
        rows = []
        for t in range(g, g + d):
            action = self.sent.get(t)
            if action is None:
                action = before if absolute and before is not None else hold
            rows.append(action)
            before = action
        return np.stack(rows) if rows else np.zeros((0, self.action_dim))

    def pending(self, start: int) -> np.ndarray | None:
        """``[m, A]``: the actions sent for ``start, start + 1, ...`` (contiguous), or ``None``."""
        rows: list[np.ndarray] = []
        while start + len(rows) in self.sent:
            rows.append(self.sent[start + len(rows)])
        return np.stack(rows) if rows else None

    def forget_before(self, g: int) -> None:
        """Drop timesteps before ``g - 1`` (they can no longer be committed)."""
        for t in [t for t in self.sent if t < g - 1]:
            del self.sent[t]
