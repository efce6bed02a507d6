"""A scripted teleoperator that drives the leader arm the way a person would.

Its command is a function of what is observable now (the follower's joints and where the puck
and the goal are) plus, for the ``human`` operator, exogenous, seeded imperfections: a
per-episode speed, smooth hand tremor, small jitter and a few hesitations. The ``steady``
operator has none of them (one speed, no tremor, jitter or pauses): its next commands are a
function of what a camera sees now, so a policy's chunk can forecast them. Given the seed
either is fully deterministic.

Pushing strategy: go behind the puck (lifting over it when the way crosses it), turn the paddle
to face the goal, push along the puck→goal line, slow down near the goal, then back off. The
moves are blended continuously by how well the paddle sits behind the puck, so the command has
no jumps where the strategy changes its mind (leader speed stays under ~1.3 m/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.sim import scene
from frtc_data.sim.scenes import OPERATORS

CONTACT = scene.PUCK_RADIUS + scene.PADDLE_HALF_THICKNESS + 0.002  # tool axis to puck centre
LIFT_HIGH = 0.05  # metres: clears the puck
PUSH_LATERAL = 0.022  # metres off the puck->goal line the paddle still pushes straight
CLEARANCE = scene.PUCK_RADIUS + 0.045  # the paddle's half length plus a margin
DONE_RADIUS = 0.012  # puck this close to the goal centre: stop pushing
LIFT_LEAD = 0.02  # metres the leader's lift runs ahead of the follower's at most
WRIST_LEAD = 0.3  # radians the leader's wrist runs ahead of the follower's at most
STEADY_LEAD = 0.0275  # metres: the steady operator's lead (the middle of the human range)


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

    @classmethod
    def steady(cls) -> TeleopStyle:
        """The steady operator: one speed, no tremor, jitter or hesitations."""
        return cls(
            lead=STEADY_LEAD,
            tremor_amp=np.zeros((3, 2)),
            tremor_freq=np.ones(3),
            tremor_phase=np.zeros((3, 2)),
            jitter=0.0,
            hesitations=(),
        )


class ScriptedTeleop:
    """Leader-arm commands ``[4]`` (joint targets, float32-exact) from follower and scene."""

    def __init__(self, seed: int | np.random.SeedSequence, operator: str = "human") -> None:
        if operator not in OPERATORS:
            raise FrtcUserError(
                f"unknown operator '{operator}': choose {' or '.join(OPERATORS)} "
                "(human: per-episode speed, tremor and hesitations; steady: none of them)"
            )
        self._rng = np.random.default_rng(seed)
        drawn = TeleopStyle.draw(self._rng)  # drawn either way: the jitter stream stays seeded
        self.style = drawn if operator == "human" else TeleopStyle.steady()

    def command(
        self, t_s: float, follower: np.ndarray, puck_xy: np.ndarray, goal_xy: np.ndarray
    ) -> np.ndarray:
        """The leader's joint targets at time ``t_s`` for follower joints ``[4]``.

        The leader runs ahead of the follower by at most ``style.lead`` (which sets the speed);
        tremor, jitter and hesitations are functions of time and the seed only.
        """
        tool = scene.tool_xy(follower)
        target_xy, lift, yaw, move = plan_push(follower, puck_xy, goal_xy, self.style.lead)
        style = self.style
        willing = self._willingness(t_s)
        step = _capped(target_xy - tool, style.lead * willing * move)
        tremor = np.sum(
            style.tremor_amp
            * np.sin(2 * np.pi * style.tremor_freq[:, None] * t_s + style.tremor_phase),
            axis=0,
        )
        jitter = self._rng.normal(0.0, style.jitter, size=2)
        xy = tool + step + tremor + jitter
        lift_step = float(np.clip(lift - follower[2], -LIFT_LEAD, LIFT_LEAD)) * willing
        lift_cmd = float(np.clip(follower[2] + lift_step, 0.0, 0.12))
        q = scene.inverse_kinematics(xy, yaw, lift_cmd, follower)
        q[3] = follower[3] + np.clip(q[3] - follower[3], -WRIST_LEAD, WRIST_LEAD) * willing
        return q.astype(np.float32).astype(np.float64)

    def _willingness(self, t_s: float) -> float:
        """1 normally; dips smoothly to 0 in the middle of a hesitation."""
        for start, length in self.style.hesitations:
            if start <= t_s < start + length:
                return float(1.0 - np.sin(np.pi * (t_s - start) / length) ** 2)
        return 1.0


def _capped(step: np.ndarray, limit: float) -> np.ndarray:
    """``step`` ``[2]`` scaled down to length ``limit`` if longer."""
    length = float(np.linalg.norm(step))
    return step * (limit / length) if length > limit else step


def plan_push(
    follower: np.ndarray, puck: np.ndarray, goal: np.ndarray, reach: float = 0.03
) -> tuple[np.ndarray, float, float, float]:
    """Where the tool should head next: ``(target_xy [2], lift, paddle_yaw, move)``.

    A pure, continuous function of the follower joints ``[4]``, the puck and the goal (``[2]``
    each): the moves "push along the puck->goal line", "go behind the puck (lifting over it when
    the way crosses it)" and "back off" (puck in the goal), each at most ``reach`` metres long,
    are blended by how well the paddle sits behind the puck. ``move`` in [0, 1] scales the
    horizontal motion (0 while lifting clear of the puck).
    """
    tool, lift = scene.tool_xy(follower), float(follower[2])
    to_goal = goal - puck
    distance = float(np.linalg.norm(to_goal))
    u = to_goal / max(distance, 1e-9)
    yaw = float(np.arctan2(u[1], u[0]))
    rel = tool - puck
    along = float(rel @ u)
    lateral = abs(float(rel[0] * u[1] - rel[1] * u[0]))
    facing = _ramp(abs(_half_turn(scene.paddle_yaw(follower) - yaw)), 0.4, 0.25)
    pushing = (
        _ramp(along, -0.07, -0.06)
        * _ramp(along, -0.022, -0.03)
        * _ramp(lateral, PUSH_LATERAL + 0.004, PUSH_LATERAL - 0.004)
        * facing
        * _ramp(lift, 0.024, 0.006)
    )
    advance = distance * float(np.clip(distance / 0.06, 0.35, 1.0))
    push_to = puck - u * CONTACT + u * advance  # on the puck->goal line
    behind = puck - u * (CONTACT + 0.012)
    near = _ramp(float(np.linalg.norm(tool - behind)), 0.016, 0.008)
    crossing = _ramp(_segment_distance(puck, tool, behind), CLEARANCE, CLEARANCE - 0.01)
    need_lift = max(crossing * (1.0 - near), near * (1.0 - facing))
    clear = _ramp(lift, LIFT_HIGH - 0.025, LIFT_HIGH - 0.015)
    move = pushing + (1.0 - pushing) * (1.0 - need_lift * (1.0 - clear))
    step = pushing * _capped(push_to - tool, reach) + (1 - pushing) * _capped(behind - tool, reach)
    lift_to = (1.0 - pushing) * need_lift * LIFT_HIGH
    done = _ramp(distance, DONE_RADIUS + 0.006, DONE_RADIUS)  # in the goal: back off, stay low
    back_off = _capped(puck - u * (CONTACT + 0.03) - tool, reach)
    target = tool + done * back_off + (1 - done) * step
    return target, (1 - done) * lift_to, yaw, max(move, done)


def _ramp(x: float, zero_at: float, one_at: float) -> float:
    """0 at ``zero_at``, 1 at ``one_at``, linear in between, clipped (either direction)."""
    return float(np.clip((x - zero_at) / (one_at - zero_at), 0.0, 1.0))


def _half_turn(angle: float) -> float:
    """Wrap an angle into ``[-pi/2, pi/2)`` (the paddle looks the same after half a turn)."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def _segment_distance(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    """Distance from ``point`` to the segment ``start``–``end`` (all ``[2]``)."""
    span = end - start
    denom = float(span @ span)
    frac = 0.0 if denom < 1e-12 else float(np.clip((point - start) @ span / denom, 0.0, 1.0))
    return float(np.linalg.norm(start + frac * span - point))
