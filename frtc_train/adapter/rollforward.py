"""Roll-forward ``s~[h] = s[g] (+) a[g..h-1]`` and the state difference ``(-)`` (DESIGN.md).

Modes, chosen by name (:func:`build_rollforward`):

``absolute``
    actions are absolute targets of mapped state dims: ``s~ = s[g]`` with the mapped dims
    replaced by the last committed action ``a[h-1]``.
``delta``
    actions are increments of mapped state dims: ``s~ = s[g] + gain * sum(a)`` on those dims.
    ``gain`` (default 1) is a number or one per mapped dim; ``gain: auto`` fits it by least
    squares on the training tuples (a relative joint target moves a lagging servo only part of
    the way in one control period: frtc's push-relative arm moves 0.13-0.41 of it).
``delta_pose``
    end-effector position increments (summed), rotation increments (composed as rotations,
    in the world or the body frame) and an absolute gripper. ``position_scale`` (metres per
    action unit) and ``rotation_scale`` (radians per unit), a number or one per dim, convert
    normalised actions into state units first: LIBERO's controller reads actions in [-1, 1]
    as 0.05 m and 0.5 rad per unit, so ``s + 0.05 * sum(a)`` adds metres to metres.

Every mode also defines ``oplus(state, delta)`` and ``ominus(target, base)`` on a *tangent*
vector of width ``tangent_dim``: plain differences, except that a rotation block is replaced by
its 3-D rotation vector. ``base (+) (target (-) base) == target`` (as rotations).

Shapes: ``state [B, S]``, committed ``actions [B, d_max, A]`` with ``mask [B, d_max]`` (True
for the ``d`` real actions, first), tangent ``[B, S']``. Raw dataset units throughout.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any

import torch

from frtc_data.errors import FrtcUserError, did_you_mean
from frtc_train.adapter import rotations


def _check_dims(name: str, dims: Sequence[int], size: int, what: str) -> list[int]:
    """Validate a list of indices into a vector of ``size``."""
    out = [int(i) for i in dims]
    bad = [i for i in out if not 0 <= i < size]
    if bad:
        raise FrtcUserError(
            f"rollforward {name}: {what} index {bad[0]} is outside 0..{size - 1}; fix the "
            "dimension map in the recipe"
        )
    if len(set(out)) != len(out):
        raise FrtcUserError(f"rollforward {name}: {what} {out} lists an index twice")
    return out


def _scales(name: str, value: float | Sequence[float], size: int) -> list[float]:
    """A positive scale per dim from a number or a list of ``size`` numbers."""
    if isinstance(value, str):
        raise FrtcUserError(f"rollforward delta_pose: {name} must be a number or a list of numbers")
    scales = [float(value)] * size if isinstance(value, int | float) else [float(v) for v in value]
    if len(scales) != size or not all(v > 0 for v in scales):
        raise FrtcUserError(
            f"rollforward delta_pose: {name} needs one positive number per dim ({size}), "
            f"got {value!r}"
        )
    return scales


def committed_action(actions: torch.Tensor, mask: torch.Tensor, back: int = 0) -> torch.Tensor:
    """The committed action ``a[h-1-back]`` per row (clamped to the first one when ``d <= back``):
    ``[B, d_max, A], [B, d_max] -> [B, A]``."""
    index = torch.clamp(mask.long().sum(1) - 1 - back, min=0)
    return actions[torch.arange(actions.shape[0], device=actions.device), index]


def last_target(
    state: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor, state_dims: list[int],
    action_dims: list[int],
) -> torch.Tensor:  # fmt: skip
    """``state [B, S]`` with ``state_dims`` set to the last committed action's ``action_dims``;
    a row with nothing committed (``d = 0``) keeps its state."""
    out = state.clone()
    value = committed_action(actions, mask)[:, action_dims].to(state.dtype)
    out[:, state_dims] = torch.where(mask.any(1)[:, None], value, state[:, state_dims])
    return out


class RollForward:
    """Base: ``roll``, ``oplus`` and ``ominus``; subclasses set the mode's maths."""

    name = "base"

    def __init__(self, state_dim: int, action_dim: int) -> None:
        if state_dim <= 0 or action_dim <= 0:
            raise FrtcUserError(
                f"rollforward {self.name}: state_dim ({state_dim}) and action_dim "
                f"({action_dim}) must be positive"
            )
        self.state_dim = int(state_dim)
        self.action_dim = int(action_dim)

    @property
    def tangent_dim(self) -> int:
        """Width ``S'`` of a state difference."""
        return self.state_dim

    def roll(self, state: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``s~ = state (+) committed actions``: ``[B, S], [B, d_max, A], [B, d_max] -> [B, S]``."""
        raise NotImplementedError

    def oplus(self, state: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Apply a tangent difference: ``[B, S], [B, S'] -> [B, S]``."""
        return state + delta

    def ominus(self, target: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        """Tangent difference ``target (-) base``: ``[B, S], [B, S] -> [B, S']``."""
        return target - base

    def options(self) -> dict[str, Any]:
        """JSON-able construction options (without the dims)."""
        return {}

    def to_json(self) -> dict[str, Any]:
        """``{"mode", "state_dim", "action_dim", **options}`` (input of :func:`from_json`)."""
        return {
            "mode": self.name,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            **self.options(),
        }


class _Mapped(RollForward):
    """Modes with a plain ``action_dims[k] -> state_dims[k]`` map."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        state_dims: Sequence[int] | None = None,
        action_dims: Sequence[int] | None = None,
    ) -> None:
        super().__init__(state_dim, action_dim)
        if state_dims is None and action_dims is None and action_dim > state_dim:
            raise FrtcUserError(
                f"rollforward {self.name}: the default map (action k -> state k) needs actions no "
                f"wider than the state, but the actions have {action_dim} values and the state "
                f"{state_dim}; give adapter.rollforward.state_dims and action_dims (the pairs of "
                "state and action indices that the committed actions move)"
            )
        if action_dims is None:
            action_dims = range(action_dim if state_dims is None else len(state_dims))
        if state_dims is None:
            state_dims = range(len(action_dims))
        self.state_dims = _check_dims(self.name, state_dims, state_dim, "state_dims")
        self.action_dims = _check_dims(self.name, action_dims, action_dim, "action_dims")
        if len(self.state_dims) != len(self.action_dims):
            raise FrtcUserError(
                f"rollforward {self.name}: state_dims has {len(self.state_dims)} entries but "
                f"action_dims has {len(self.action_dims)}; they must pair up"
            )

    def options(self) -> dict[str, Any]:
        return {"state_dims": self.state_dims, "action_dims": self.action_dims}


class AbsoluteRollForward(_Mapped):
    """Mapped state dims take the last committed action's value."""

    name = "absolute"

    def roll(self, state: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return last_target(state, actions, mask, self.state_dims, self.action_dims)


class DeltaRollForward(_Mapped):
    """Mapped state dims add up the committed increments, times a per-dim ``gain``."""

    name = "delta"

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        state_dims: Sequence[int] | None = None,
        action_dims: Sequence[int] | None = None,
        gain: float | Sequence[float] = 1.0,
    ) -> None:
        super().__init__(state_dim, action_dim, state_dims, action_dims)
        if isinstance(gain, str):
            raise FrtcUserError(
                f"rollforward delta: gain '{gain}' must be a number or a list of numbers here "
                "('auto' is fitted when the adapter is built from a cache)"
            )
        gains = (
            [float(gain)] * len(self.state_dims)
            if isinstance(gain, int | float)
            else list(map(float, gain))
        )
        if len(gains) != len(self.state_dims) or not all(g > 0 for g in gains):
            raise FrtcUserError(
                f"rollforward delta: gain needs one positive number per mapped dim "
                f"({len(self.state_dims)}), got {gain!r}"
            )
        self.gain = gains

    def roll(self, state: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        total = (actions[..., self.action_dims] * mask[..., None].to(actions.dtype)).sum(1)
        gain = torch.tensor(self.gain, dtype=total.dtype, device=total.device)
        out = state.clone()
        out[:, self.state_dims] = state[:, self.state_dims] + (gain * total).to(state.dtype)
        return out

    def options(self) -> dict[str, Any]:
        return {**super().options(), "gain": self.gain}

    def fit_gain(
        self, s_g: torch.Tensor, s_h: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor
    ) -> list[float]:
        """Least-squares ``gain`` per mapped dim from tuples: ``[B, S], [B, S], [B, d, A],
        [B, d]`` (``s_h - s_g ~ gain * sum(a)``)."""
        total = (actions[..., self.action_dims] * mask[..., None].to(actions.dtype)).sum(1)
        moved = (s_h - s_g)[:, self.state_dims].to(total.dtype)
        power = (total * total).sum(0)
        if bool((power <= 0).any()):
            raise FrtcUserError(
                "rollforward delta: gain auto needs committed actions that move every mapped "
                "dim; give the gain explicitly"
            )
        return [float(g) for g in (moved * total).sum(0) / power]


class DeltaPoseRollForward(RollForward):
    """Position increments summed, rotation increments composed, gripper absolute."""

    name = "delta_pose"

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        *,
        position_state: Sequence[int],
        position_action: Sequence[int],
        rotation_state: Sequence[int],
        rotation_action: Sequence[int],
        rotation: str = "axis_angle",
        state_rotation: str | None = None,
        euler: str = "xyz",
        quaternion_order: str = "xyzw",
        frame: str = "world",
        gripper_state: Sequence[int] = (),
        gripper_action: Sequence[int] = (),
        position_scale: float | Sequence[float] = 1.0,
        rotation_scale: float | Sequence[float] = 1.0,
    ) -> None:
        super().__init__(state_dim, action_dim)
        self.rotation = rotation
        self.state_rotation = state_rotation or rotation
        for rep in (self.rotation, self.state_rotation):
            rotations.check_representation(rep, euler, quaternion_order)
        if frame not in ("world", "body"):
            raise FrtcUserError(f"rollforward delta_pose: frame '{frame}' is not 'world' or 'body'")
        self.euler, self.quaternion_order, self.frame = euler, quaternion_order, frame
        n, s, a = self.name, state_dim, action_dim
        self.position_state = _check_dims(n, position_state, s, "position_state")
        self.position_action = _check_dims(n, position_action, a, "position_action")
        self.rotation_state = _check_dims(n, rotation_state, s, "rotation_state")
        self.rotation_action = _check_dims(n, rotation_action, a, "rotation_action")
        self.gripper_state = _check_dims(n, gripper_state, s, "gripper_state")
        self.gripper_action = _check_dims(n, gripper_action, a, "gripper_action")
        pairs = [
            ("position", self.position_state, self.position_action),
            ("gripper", self.gripper_state, self.gripper_action),
        ]
        for what, sd, ad in pairs:
            if len(sd) != len(ad):
                raise FrtcUserError(
                    f"rollforward delta_pose: {what}_state has {len(sd)} dims but "
                    f"{what}_action has {len(ad)}"
                )
        if len(self.rotation_state) != rotations.width(self.state_rotation):
            raise FrtcUserError(
                f"rollforward delta_pose: rotation_state needs "
                f"{rotations.width(self.state_rotation)} dims for '{self.state_rotation}', got "
                f"{len(self.rotation_state)}"
            )
        if len(self.rotation_action) != rotations.width(self.rotation):
            raise FrtcUserError(
                f"rollforward delta_pose: rotation_action needs {rotations.width(self.rotation)} "
                f"dims for '{self.rotation}', got {len(self.rotation_action)}"
            )
        used = self.position_state + self.rotation_state + self.gripper_state
        if len(set(used)) != len(used):
            raise FrtcUserError("rollforward delta_pose: a state dim is mapped twice")
        self.linear_dims = [i for i in range(s) if i not in set(self.rotation_state)]
        self.position_scale = _scales("position_scale", position_scale, len(self.position_action))
        self.rotation_scale = _scales("rotation_scale", rotation_scale, len(self.rotation_action))
        if self.rotation == "quaternion" and any(v != 1.0 for v in self.rotation_scale):
            raise FrtcUserError(
                "rollforward delta_pose: rotation_scale needs a rotation vector or Euler angles; "
                "a quaternion increment is not scaled"
            )

    @property
    def tangent_dim(self) -> int:
        """Non-rotation state dims, then a 3-D rotation vector."""
        return len(self.linear_dims) + 3

    def _state_matrix(self, state: torch.Tensor) -> torch.Tensor:
        rot = state[:, self.rotation_state]
        return rotations.to_matrix(
            rot, self.state_rotation, euler=self.euler, order=self.quaternion_order
        )

    def _with_rotation(self, state: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
        """``state`` with its rotation block replaced by ``matrix [B, 3, 3]``."""
        rot = rotations.from_matrix(
            matrix, self.state_rotation, euler=self.euler, order=self.quaternion_order
        )
        out = state.clone()
        out[:, self.rotation_state] = rot.to(state.dtype)
        return out

    def _compose(self, base: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """Apply increment ``step`` to ``base`` (both ``[B, 3, 3]``) in the declared frame."""
        return step @ base if self.frame == "world" else base @ step

    def roll(self, state: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        weight = mask[..., None].to(actions.dtype)
        out = last_target(state, actions, mask, self.gripper_state, self.gripper_action)
        position_scale = torch.tensor(
            self.position_scale, dtype=actions.dtype, device=actions.device
        )
        moved = (actions[..., self.position_action] * weight).sum(1) * position_scale
        out[:, self.position_state] = state[:, self.position_state] + moved.to(state.dtype)
        rotation_scale = torch.tensor(
            self.rotation_scale, dtype=actions.dtype, device=actions.device
        )
        steps = rotations.to_matrix(
            actions[..., self.rotation_action] * rotation_scale, self.rotation, euler=self.euler,
            order=self.quaternion_order,
        )  # fmt: skip
        eye = torch.eye(3, dtype=steps.dtype, device=steps.device).expand_as(steps)
        steps = torch.where(mask[..., None, None], steps, eye)
        matrix = self._state_matrix(state).to(steps.dtype)
        for k in range(steps.shape[1]):
            matrix = self._compose(matrix, steps[:, k])
        return self._with_rotation(out, matrix)

    def oplus(self, state: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        out = state.clone()
        n = len(self.linear_dims)
        out[:, self.linear_dims] = state[:, self.linear_dims] + delta[:, :n]
        step = rotations.axis_angle_to_matrix(delta[:, n:])
        return self._with_rotation(out, self._compose(self._state_matrix(state), step))

    def ominus(self, target: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        linear = target[:, self.linear_dims] - base[:, self.linear_dims]
        rt, rb = self._state_matrix(target), self._state_matrix(base)
        step = rt @ rb.transpose(-1, -2) if self.frame == "world" else rb.transpose(-1, -2) @ rt
        return torch.cat([linear, rotations.matrix_to_axis_angle(step)], dim=-1)

    def options(self) -> dict[str, Any]:
        return {
            "position_state": self.position_state,
            "position_action": self.position_action,
            "rotation_state": self.rotation_state,
            "rotation_action": self.rotation_action,
            "rotation": self.rotation,
            "state_rotation": self.state_rotation,
            "euler": self.euler,
            "quaternion_order": self.quaternion_order,
            "frame": self.frame,
            "gripper_state": self.gripper_state,
            "gripper_action": self.gripper_action,
            "position_scale": self.position_scale,
            "rotation_scale": self.rotation_scale,
        }


RollForwardBuilder = Callable[..., RollForward]
_MODES: dict[str, RollForwardBuilder] = {}


def register_rollforward(name: str) -> Callable[[RollForwardBuilder], RollForwardBuilder]:
    """Decorator registering ``builder(state_dim, action_dim, **options)`` under ``name``."""

    def wrap(builder: RollForwardBuilder) -> RollForwardBuilder:
        _MODES[name] = builder
        return builder

    return wrap


register_rollforward("absolute")(AbsoluteRollForward)
register_rollforward("delta")(DeltaRollForward)
register_rollforward("delta_pose")(DeltaPoseRollForward)


def rollforward_names() -> list[str]:
    """All registered modes."""
    return sorted(_MODES)


def build_rollforward(mode: str, state_dim: int, action_dim: int, **options: Any) -> RollForward:
    """Build the roll-forward ``mode`` for ``S``-dim states and ``A``-dim actions."""
    if mode not in _MODES:
        raise FrtcUserError(
            f"unknown rollforward mode '{mode}'{did_you_mean(mode, _MODES)}; choose one of "
            f"{', '.join(rollforward_names())}"
        )
    check_options(mode, options)
    try:
        return _MODES[mode](state_dim, action_dim, **options)
    except TypeError as err:
        raise FrtcUserError(f"rollforward {mode}: bad option ({err})") from err


def check_options(mode: str, options: dict[str, Any]) -> None:
    """Refuse an option the ``mode``'s builder does not take, naming the nearest one."""
    params = inspect.signature(_MODES[mode]).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    known = [n for n in params if n not in ("self", "state_dim", "action_dim")]
    for key in options:
        if key not in known:
            raise FrtcUserError(
                f"adapter.rollforward.{key} is not an option of mode '{mode}'"
                f"{did_you_mean(key, [*known, 'mode'])}; its options are "
                f"{', '.join(['mode', *known])}"
            )


def from_json(data: dict[str, Any]) -> RollForward:
    """Inverse of :meth:`RollForward.to_json`."""
    opts = dict(data)
    return build_rollforward(
        opts.pop("mode"), opts.pop("state_dim"), opts.pop("action_dim"), **opts
    )
