"""A scripted teleoperator that drives the leader arm the way a person would.

Its command is a function of what is observable now (the follower's joints and where the puck
and the goal are) plus exogenous, seeded imperfections: a per-episode speed, smooth hand tremor,
small jitter and a few hesitations. Given the seed it is fully deterministic.

Pushing strategy: go behind the puck (lifting over it when the way crosses it), turn the paddle
to face the goal, push along the puck→goal line, slow down near the goal, then back off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from frtc_data.sim import scene

CONTACT = scene.PUCK_RADIUS + scene.PADDLE_HALF_THICKNESS + 0.002  # tool axis to puck centre
LIFT_HIGH = 0.05  # metres: clears the puck
CLEARANCE = scene.PUCK_RADIUS + 0.045  # the paddle's half length plus a margin
DONE_RADIUS = 0.012  # puck this close to the goal centre: stop pushing


@dataclass(frozen=True)
class TeleopStyle:
    """One episode's operator: speed, tremor and hesitations (drawn from the seed)."""

    lead: float  # metres the leader runs ahead of the follower (sets the speed)
    tremor_amp: np.ndarray  # [3, 2] metres, smooth sinusoidal tremor per axis (x, y)
    tremor_freq: np.ndarray  # [3] Hz
    tremor_phase: np.ndarray  # [3, 2] radians
    jitter: float  # metres, per-command white noise
    hesitations: tuple[tuple[float, float], ...]  # (start_s, duration_s) the hand pauses

    @classmethod
    def draw(cls, rng: np.random.Generator) -> TeleopStyle:
        """Draw a style: lead 2–3.5 cm, 0–2 hesitations of 0.15–0.4 s in the first 4 s."""
        pauses = tuple(
            (float(rng.uniform(0.3, 4.0)), float(rng.uniform(0.15, 0.4)))
            for _ in range(int(rng.integers(0, 3)))
        )
        return cls(
            lead=float(rng.uniform(0.02, 0.035)),
            tremor_amp=rng.uniform(0.0005, 0.0025, size=(3, 2)),
            tremor_freq=rng.uniform(0.4, 2.5, size=3),
            tremor_phase=rng.uniform(0, 2 * np.pi, size=(3, 2)),
            jitter=float(rng.uniform(0.0002, 0.0008)),
            hesitations=pauses,
        )


class ScriptedTeleop:
    """Leader-arm commands ``[4]`` (joint targets, float32-exact) from follower and scene."""

    def __init__(self, seed: int | np.random.SeedSequence) -> None:
        self._rng = np.random.default_rng(seed)
        self.style = TeleopStyle.draw(self._rng)

    def command(
        self, t_s: float, follower: np.ndarray, puck_xy: np.ndarray, goal_xy: np.ndarray
    ) -> np.ndarray:
        """The leader's joint targets at time ``t_s`` for follower joints ``[4]``."""
        tool = scene.tool_xy(follower)
        target_xy, lift, yaw, may_move = plan_push(follower, puck_xy, goal_xy)
        style = self.style
        step = target_xy - tool
        length = float(np.linalg.norm(step))
        lead = style.lead * (0.0 if self._hesitating(t_s) or not may_move else 1.0)
        if length > lead:
            step *= lead / length
        tremor = np.sum(
            style.tremor_amp
            * np.sin(2 * np.pi * style.tremor_freq[:, None] * t_s + style.tremor_phase),
            axis=0,
        )
        jitter = self._rng.normal(0.0, style.jitter, size=2)
        xy = tool + step + tremor + jitter
        lift_cmd = float(np.clip(follower[2] + np.clip(lift - follower[2], -0.03, 0.03), 0.0, 0.12))
        q = scene.inverse_kinematics(xy, yaw, lift_cmd, follower)
        wrist_step = np.clip(q[3] - follower[3], -0.5, 0.5)
        q[3] = follower[3] + wrist_step
        return q.astype(np.float32).astype(np.float64)

    def _hesitating(self, t_s: float) -> bool:
        return any(start <= t_s < start + length for start, length in self.style.hesitations)


def plan_push(
    follower: np.ndarray, puck: np.ndarray, goal: np.ndarray
) -> tuple[np.ndarray, float, float, bool]:
    """Where the tool should head next: ``(target_xy [2], lift, paddle_yaw, may_move_xy)``.

    A pure function of the follower joints ``[4]``, the puck and the goal (``[2]`` each).
    """
    tool, lift = scene.tool_xy(follower), float(follower[2])
    to_goal = goal - puck
    distance = float(np.linalg.norm(to_goal))
    u = to_goal / max(distance, 1e-9)
    yaw = float(np.arctan2(u[1], u[0]))
    rel = tool - puck
    along = float(rel @ u)
    lateral = abs(float(rel[0] * u[1] - rel[1] * u[0]))
    behind = puck - u * (CONTACT + 0.012)
    if distance < DONE_RADIUS:
        return puck - u * (CONTACT + 0.03), 0.0, yaw, True
    facing = abs(_half_turn(scene.paddle_yaw(follower) - yaw)) < 0.35
    if -0.062 < along < -0.028 and lateral < 0.01 and facing and lift < 0.012:
        speed = float(np.clip(distance / 0.06, 0.35, 1.0))
        return tool + (goal - u * CONTACT - tool) * speed, 0.0, yaw, True
    crossing = _segment_distance(puck, tool, behind) < CLEARANCE
    near_behind = float(np.linalg.norm(tool - behind)) < 0.012
    if (crossing and not near_behind) or (near_behind and not facing):
        return behind, LIFT_HIGH, yaw, lift > LIFT_HIGH - 0.015
    return behind, 0.0, yaw, True


def _half_turn(angle: float) -> float:
    """Wrap an angle into ``[-pi/2, pi/2)`` (the paddle looks the same after half a turn)."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def _segment_distance(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    """Distance from ``point`` to the segment ``start``–``end`` (all ``[2]``)."""
    span = end - start
    denom = float(span @ span)
    frac = 0.0 if denom < 1e-12 else float(np.clip((point - start) @ span / denom, 0.0, 1.0))
    return float(np.linalg.norm(start + frac * span - point))
