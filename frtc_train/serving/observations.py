"""What the server reads from LeRobot's ``RemotePolicyConfig`` and ``TimedObservation``.

A LeRobot robot client describes its robot once (``RemotePolicyConfig.lerobot_features``: the
dataset features of its observation, e.g. ``observation.state`` with motor ``names`` and
``observation.images.<camera>`` of shape ``(H, W, 3)``) and then streams raw observations
(``{"shoulder.pos": 0.1, ..., "<camera>": uint8 [H, W, 3], "task": "..."}``). This module
checks both against the frozen policy and turns an observation into the runtime's inputs:
uint8 ``[H, W, 3]`` per policy camera key, the state ``[S]`` (float64) and the task.
Every problem is an :class:`ObservationError` whose message names the field and the fix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError

STATE_KEY = "observation.state"
IMAGE_PREFIX = "observation.images."


class ObservationError(FrtcUserError):
    """A client's policy instructions or observation do not fit the served policy."""


@dataclass
class ClientSpec:
    """The client's description of its robot, checked against the policy.

    features: LeRobot dataset features of the observation; rename: client key -> policy key;
    actions_per_chunk: how many actions the client wants per chunk; aliases: the checkpoint's
    own camera key -> frtc's name of that camera (a fine-tune's rename map, so a client whose
    ``rename_map`` targets the checkpoint's keys, as LeRobot's own server needs, works too;
    never one of frtc's names, see :func:`check_spec`).
    """

    features: dict[str, dict[str, Any]]
    rename: dict[str, str]
    actions_per_chunk: int
    aliases: dict[str, str] = field(default_factory=dict)

    @property
    def state_names(self) -> list[str]:
        """The raw observation keys that make up the state, in order."""
        return [str(n) for n in self.features[STATE_KEY]["names"]]

    def camera_sources(self) -> dict[str, str]:
        """policy camera key -> the raw observation key that holds its frame.

        Two client cameras that land on one key (a camera renamed onto another's name, or one
        named after the checkpoint's key beside one named after the dataset's) are an
        :class:`ObservationError`: either frame could reach the policy.
        """
        out: dict[str, str] = {}
        for key, feature in self.features.items():
            if key.startswith(IMAGE_PREFIX) and feature.get("dtype") in ("image", "video"):
                named = self.rename.get(key, key)
                target, source = self.aliases.get(named, named), key.removeprefix(IMAGE_PREFIX)
                if target in out:
                    raise ObservationError(
                        f"the client's cameras '{out[target]}' and '{source}' both feed camera "
                        f"'{target}' (after rename_map); rename the one not to use to another "
                        "name in the client's rename_map, or drop it from the robot"
                    )
                out[target] = source
        return out


def check_spec(
    specs: Any, cameras: list[str], state_dim: int, aliases: dict[str, str] | None = None
) -> ClientSpec:
    """A ``RemotePolicyConfig`` -> :class:`ClientSpec`, or an :class:`ObservationError`.

    ``cameras``: the policy's camera keys; ``state_dim``: its state size ``S``; ``aliases``:
    see :class:`ClientSpec`.
    """
    from lerobot.async_inference.helpers import RemotePolicyConfig

    if not isinstance(specs, RemotePolicyConfig):
        raise ObservationError(
            f"policy instructions must be a pickled RemotePolicyConfig, got "
            f"{type(specs).__name__}; connect with LeRobot's RobotClient"
        )
    features = dict(specs.lerobot_features or {})
    state = features.get(STATE_KEY)
    if not isinstance(state, dict) or not state.get("names"):
        raise ObservationError(
            f"the client's features have no '{STATE_KEY}' with motor names; the served policy "
            f"needs a state of {state_dim} values"
        )
    if len(state["names"]) != state_dim:
        raise ObservationError(
            f"the client's '{STATE_KEY}' has {len(state['names'])} values but the served policy "
            f"reads {state_dim}; serve the policy trained for this robot"
        )
    per_chunk = specs.actions_per_chunk
    if not isinstance(per_chunk, (int, np.integer)) or per_chunk < 1:
        raise ObservationError(
            f"actions_per_chunk must be an int >= 1, got {per_chunk!r}; set "
            "--actions_per_chunk on the client"
        )
    # a client key is a dataset key, as LeRobot's rename step reads it: an alias (a checkpoint
    # key) that is also one of frtc's camera names is that camera, not the alias (a rename_map
    # that swaps front and wrist feeds the robot's front camera to the policy's wrist slot)
    aliases = {k: v for k, v in (aliases or {}).items() if k not in cameras}
    spec = ClientSpec(features, dict(specs.rename_map or {}), int(specs.actions_per_chunk), aliases)
    sources = spec.camera_sources()
    missing = [c for c in cameras if c not in sources]
    if missing:
        offered = ", ".join(sorted(sources)) or "no camera"
        raise ObservationError(
            f"the served policy needs camera '{missing[0]}' but the client sends {offered}; "
            "name the robot's cameras after the policy's or pass a rename_map"
        )
    return spec


@dataclass
class DecodedObservation:
    """One observation as the runtime takes it.

    images: policy camera key -> uint8 ``[H, W, 3]``; state: ``[S]`` float64;
    task: the instruction (``None`` when the client sent none or an empty one).
    """

    images: dict[str, np.ndarray]
    state: np.ndarray
    task: str | None


def _frame(raw: dict[str, Any], source: str, camera: str) -> np.ndarray:
    """The uint8 ``[H, W, 3]`` frame under ``raw[source]`` (torch or numpy)."""
    if source not in raw:
        raise ObservationError(
            f"the observation has no frame '{source}' (for the policy's camera '{camera}'); "
            "send every camera the client announced"
        )
    value = raw[source]
    frame = value.numpy() if hasattr(value, "numpy") else np.asarray(value)
    if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8 or 0 in frame.shape:
        raise ObservationError(
            f"frame '{source}' is {frame.dtype} of shape {tuple(frame.shape)}; send uint8 "
            "[H, W, 3] (RGB) as LeRobot's cameras return"
        )
    return frame


def _describe(value: Any) -> str:
    """A motor value that is no number, for a message: an array's shape, else its repr."""
    shape = getattr(value, "shape", None)
    if shape is not None:
        return f"{type(value).__name__} of shape {tuple(shape)}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _state(raw: dict[str, Any], names: list[str]) -> np.ndarray:
    """The state ``[S]`` from the motor values ``raw[name]``."""
    missing = [n for n in names if n not in raw]
    if missing:
        raise ObservationError(
            f"the observation has no '{missing[0]}' (part of the announced state); send every "
            "motor value the client announced"
        )
    values = []
    for name in names:
        value = raw[name]
        try:
            if isinstance(value, (str, bytes)):  # float("0.5") would pass: not a motor reading
                raise TypeError
            values.append(float(value))
        except (TypeError, ValueError):
            raise ObservationError(
                f"the observation's '{name}' is not a number ({_describe(value)}); send one "
                "float per motor"
            ) from None
    state = np.array(values, dtype=np.float64)
    top = np.finfo(np.float32).max  # the policy computes in float32
    finite = np.isfinite(state) & (np.abs(state) <= top)
    if not np.all(finite):
        bad = int(np.flatnonzero(~finite)[0])
        raise ObservationError(
            f"the observation's '{names[bad]}' is not finite ({state[bad]:g}, beyond float32's "
            "range); send finite values"
            if np.isfinite(state[bad])
            else f"the observation's '{names[bad]}' is not finite; send finite values"
        )
    return state


def decode(observation: Any, spec: ClientSpec, cameras: list[str]) -> DecodedObservation:
    """A ``TimedObservation`` -> :class:`DecodedObservation`, or an :class:`ObservationError`."""
    from lerobot.async_inference.helpers import TimedObservation

    if not isinstance(observation, TimedObservation):
        raise ObservationError(
            f"expected a pickled TimedObservation, got {type(observation).__name__}; send what "
            "LeRobot's RobotClient sends"
        )
    raw = observation.get_observation()
    if not isinstance(raw, dict):
        raise ObservationError(
            f"the observation must be a dict of motor values and frames, got {type(raw).__name__}"
        )
    if not isinstance(observation.get_timestep(), (int, np.integer)) or observation.timestep < 0:
        raise ObservationError(
            f"the observation's timestep must be an int >= 0, got {observation.timestep!r}"
        )
    stamp = observation.get_timestamp()
    if not isinstance(stamp, (int, float, np.integer, np.floating)) or not np.isfinite(stamp):
        raise ObservationError(
            f"the observation's timestamp must be a finite number of seconds, got {stamp!r}; "
            "send time.time() as LeRobot's RobotClient does"
        )
    sources = spec.camera_sources()
    unread = [s for c, s in sources.items() if c not in cameras and s not in raw]
    if unread:  # the policy does not read it, but LeRobot's filter builds the announced frame
        raise ObservationError(
            f"the observation has no frame '{unread[0]}' (a camera the client announced); send "
            "every camera the client announced"
        )
    images = {c: _frame(raw, sources[c], c) for c in cameras}
    task = raw.get("task")
    if task is not None and not isinstance(task, str):
        raise ObservationError(
            f"the observation's task must be a string, got {type(task).__name__}"
        )
    return DecodedObservation(images, _state(raw, spec.state_names), task or None)
