"""Field extraction: a decoded message -> a flat float32 vector (and per-value names).

Payloads are attribute objects (rosbags / mcap decoded messages, protobuf messages) or
``dict``s (JSON channels). A source's ``field`` is a dotted path (``pose.pose.position``) or a
list of them, concatenated. What a path points at flattens as follows:

- numbers and bools -> 1 value; numeric arrays / lists / ``bytes`` -> pass through;
- geometry: Point / Vector3 -> ``x y z``; Quaternion -> ``x y z w``; Pose -> position +
  orientation (7); Transform -> translation + rotation (7); Twist / Accel -> linear + angular
  (6); Wrench -> force + torque (6);
- wrappers unwrap to their content: ``*Stamped`` (header + one payload) and
  ``*WithCovariance`` (pose or twist + covariance), so ``pose`` on an Odometry is a Pose (7);
- a list of messages flattens each element in order; a path that goes on past it reads that
  member of every element (``motors.q`` -> each motor's ``q``).

Names: a ``JointState``-like message (``name`` beside ``position`` / ``velocity`` / ``effort``)
names its values by joint; everything else is named by its path (``pose.position.x``). The
first message fixes the joint order: a later message that lists the same joints in another
order is read by name into that order, and one with other joints is an error, unless the
source ``select``s joints by name only: then the topic is read as several publishers' joint
sets, merged per joint (:mod:`~frtc_data.convert.joints`). A field that flattens to no values
in the first message (an empty ``velocity``) is an error too.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from frtc_data.convert.joints import MergedJoints, float_values, label_ends
from frtc_data.errors import MappingError, did_you_mean

_XYZ = ("x", "y", "z")
_XYZW = ("x", "y", "z", "w")
# (required members, flattened members in order): first match wins.
_GEOMETRY: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = (
    (("position", "orientation"), ("position", "orientation")),  # Pose
    (("translation", "rotation"), ("translation", "rotation")),  # Transform
    (("linear", "angular"), ("linear", "angular")),  # Twist, Accel
    (("force", "torque"), ("force", "torque")),  # Wrench
)
_WRAPPED = ("pose", "twist", "accel", "wrench", "transform", "point", "vector", "quaternion")
# a JointState's arrays, then a JointTrajectoryPoint's (its ``effort`` shares the name)
_JOINT_ARRAYS = ("position", "velocity", "effort", "positions", "velocities", "accelerations")


def get_member(obj: Any, name: str) -> Any:
    """``obj.name`` for attribute objects, ``obj[name]`` for dicts; None when absent."""
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


def member_names(obj: Any) -> list[str]:
    """The field names of a message (private and ``__msgtype__``-like names left out)."""
    return [n for n in _all_members(obj) if not n.startswith("_")]


def _all_members(obj: Any) -> list[str]:
    if isinstance(obj, dict):
        return [str(k) for k in obj]
    descriptor = getattr(obj, "DESCRIPTOR", None)
    if descriptor is not None and hasattr(descriptor, "fields"):
        return [f.name for f in descriptor.fields]
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj)]
    slots = getattr(type(obj), "__slots__", None)
    if slots:
        return list(slots)
    return list(vars(obj)) if hasattr(obj, "__dict__") else []


def resolve(payload: Any, path: str, topic: str) -> Any:
    """Follow a dotted ``path`` into ``payload``; a wrong name fails naming the valid ones.

    A name after a list of messages is read from every element: ``motors.q`` on a message
    whose ``motors`` is ``MotorState[12]`` is the list of the 12 ``q`` values.
    """
    return _resolve(payload, path.split("."), [], path, topic)


def _resolve(value: Any, parts: list[str], walked: list[str], path: str, topic: str) -> Any:
    for pos, part in enumerate(parts):
        if part and "[" not in part and _message_list(value):
            inner = [*walked, *parts[:pos]]
            return [_resolve(item, parts[pos:], inner, path, topic) for item in value]
        nxt = get_member(value, part) if part else None
        if nxt is None:
            names = member_names(value)
            where = ".".join([*walked, *parts[:pos]]) or "the message"
            indexed = _index_hint(value, part, path, topic)
            if indexed:
                raise MappingError(indexed)
            hint = did_you_mean(part, names) or (f" (fields: {', '.join(names)})" if names else "")
            raise MappingError(f"topic {topic}: {where} has no field '{part}'{hint}")
        value = nxt
    return value


_NOT_LISTS = (np.ndarray, str, bytes, dict)


def _message_list(value: Any) -> bool:
    """A non-empty list of messages (``MotorState[]``, a protobuf repeated message field)."""
    if isinstance(value, _NOT_LISTS) or not hasattr(value, "__getitem__"):
        return False  # the common cases first: this runs for every part of every path
    if _is_message(value) or not _is_sequence(value):
        return False
    return len(value) > 0 and (isinstance(value[0], dict) or _is_message(value[0]))


def _index_hint(value: Any, part: str, path: str, topic: str) -> str:
    """The error for an indexed path (``position[0:3]``) into an existing field, else ""."""
    name, bracket, rest = part.partition("[")
    member = get_member(value, name) if bracket else None
    if member is None:
        return ""
    inner = rest.rstrip("]")
    size = len(member) if hasattr(member, "__len__") else 0
    try:
        pieces = [int(p) if p.strip() else None for p in inner.split(":")]
        picked = list(range(size))[slice(*pieces)] if ":" in inner else [int(inner)]
    except (TypeError, ValueError):
        picked = []
    prefix = path.rpartition(part)[0]
    tail = path[len(prefix) + len(part) :]  # ".q" of "motors[1].q": read from every element
    width = _element_width(member, tail.lstrip("."), topic) if picked else 0
    index = [i * width + k for i in picked for k in range(width)]
    fix = f"select: [{', '.join(str(i) for i in index[:8])}{', ...' if len(index) > 8 else ''}]"
    return (
        f"topic {topic}: field '{path}' indexes '{name}', but a field is a path of names "
        f"without [...]: use field: {prefix}{name}{tail}"
        + (f" with {fix}" if index else " and select: [indices]")
    )


def _element_width(member: Any, rest: str, topic: str) -> int:
    """How many values each element of ``member`` gives for the path ``rest`` (0: unknown)."""
    if not _message_list(member):
        return 0 if rest else 1
    try:
        element = resolve(member[0], rest, topic) if rest else member[0]
        return int(flatten(element, rest, topic)[0].size)
    except MappingError:
        return 0


def flatten(value: Any, label: str, topic: str) -> tuple[np.ndarray, list[str]]:
    """Flatten one resolved value -> (float32 vector ``[n]``, ``n`` names)."""
    if isinstance(value, np.ndarray):
        return _numeric_array(value, label, topic)
    if isinstance(value, bool | int | float | np.number | np.bool_):
        return np.array([value], dtype=np.float32), [label]
    if isinstance(value, str):
        raise MappingError(f"topic {topic}: field '{label}' is text ({value[:20]!r}), not a number")
    if isinstance(value, bytes | bytearray | memoryview):
        return _numeric_array(np.frombuffer(value, dtype=np.uint8), label, topic)
    if isinstance(value, dict) or _is_message(value):
        return _flatten_message(value, label, topic)
    if isinstance(value, Sequence) or hasattr(value, "__len__"):
        items = list(value)
        if items and (isinstance(items[0], dict) or _is_message(items[0])):
            parts = [flatten(v, f"{label}[{i}]", topic) for i, v in enumerate(items)]
            return _concat(parts)
        return _numeric_array(np.asarray(items), label, topic)
    raise MappingError(
        f"topic {topic}: field '{label}' has unsupported type {type(value).__name__}"
    )


def _flatten_message(value: Any, label: str, topic: str) -> tuple[np.ndarray, list[str]]:
    inner = _unwrap(value)
    if inner is not None:
        key, content = inner
        return flatten(content, _join(label, key), topic)
    for required, members in _GEOMETRY:
        if all(get_member(value, m) is not None for m in required):
            return _concat([flatten(get_member(value, m), _join(label, m), topic) for m in members])
    for axes in (_XYZW, _XYZ):
        got = [get_member(value, a) for a in axes]
        if all(isinstance(g, int | float | np.number) for g in got):
            if axes is _XYZ and get_member(value, "w") is not None:
                continue
            return np.array(got, dtype=np.float32), [_join(label, a) for a in axes]
    names = member_names(value)
    where = label or "the message"
    path = re.sub(r"\[\d+\]", "", label)  # a list's elements: the path names each member
    numeric = _numeric_paths(value, path, topic)
    pick = ", ".join(numeric[:2]) + (", ..." if len(numeric) > 2 else "")
    raise MappingError(
        f"topic {topic}: '{where}' is a message with fields {', '.join(names)}; "
        + (f"pick numeric ones with field: [{pick}]" if numeric else "none of them is numeric")
    )


def _numeric_paths(value: Any, path: str, topic: str, depth: int = 2) -> list[str]:
    """The paths below ``value`` (``depth`` members deep) that flatten to numbers, for the
    hint of a message that does not (``points.positions`` of a JointTrajectory); a header's
    ``seq`` and stamp are no data, and left out."""
    out = []
    for name in (n for n in member_names(value) if n != "header"):
        member = get_member(value, name)
        try:
            if flatten(member, name, topic)[0].size:
                out.append(_join(path, name))
            continue
        except MappingError:
            pass
        inner = member[0] if _message_list(member) else member
        if depth > 1 and (isinstance(inner, dict) or _is_message(inner)):
            out += _numeric_paths(inner, _join(path, name), topic, depth - 1)
    return out


def _unwrap(value: Any) -> tuple[str, Any] | None:
    """``(member, content)`` for a *Stamped or *WithCovariance wrapper, else None."""
    names = set(member_names(value))
    present = [w for w in _WRAPPED if w in names and get_member(value, w) is not None]
    if len(present) != 1:
        return None
    others = names - {present[0]}
    if others <= {"header", "covariance", "child_frame_id"} and others:
        return present[0], get_member(value, present[0])
    return None


def _numeric_array(arr: np.ndarray, label: str, topic: str) -> tuple[np.ndarray, list[str]]:
    if arr.dtype.kind not in "biuf":
        raise MappingError(f"topic {topic}: field '{label}' holds {arr.dtype} values, not numbers")
    flat = arr.astype(np.float32, copy=False).reshape(-1)
    return flat, [f"{label}[{i}]" for i in range(flat.size)]


def _concat(parts: list[tuple[np.ndarray, list[str]]]) -> tuple[np.ndarray, list[str]]:
    if not parts:
        return np.zeros(0, dtype=np.float32), []
    return np.concatenate([p[0] for p in parts]), [n for p in parts for n in p[1]]


def _join(label: str, part: str) -> str:
    return f"{label}.{part}" if label else part


def _is_sequence(value: Any) -> bool:
    """A list-like container that is not a message (e.g. protobuf repeated fields)."""
    return (
        hasattr(value, "__len__")
        and hasattr(value, "__getitem__")
        and not isinstance(value, str | dict)
        and not _is_message(value)
    )


def _is_message(value: Any) -> bool:
    return (
        hasattr(value, "DESCRIPTOR")
        or hasattr(value, "__dataclass_fields__")
        or (hasattr(type(value), "__slots__") and bool(member_names(value)))
    )


class Extractor:
    """Reads one source's fields (and ``select``) from decoded messages of one topic.

    ``extract(payload) -> float32 [n]``; ``names`` is filled from the first message.
    """

    def __init__(
        self, topic: str, fields: tuple[str, ...], select: tuple[int | str, ...] | None
    ) -> None:
        self.topic = topic
        self.fields = fields
        self.select = select
        self.names: list[str] = []
        self._index: np.ndarray | None = None
        self._width: int | None = None
        self._leaves: list[_Leaf] | None = None  # compiled from the first message
        self._joints: JointOrder | None = None  # the first message's joint order, if named
        self._frames: tuple[str, ...] | None = None  # child frames of lists of transforms
        self.merged: MergedJoints | None = None  # several publishers' joint sets, merged

    def extract(self, payload: Any) -> np.ndarray:
        """The source's flat float32 vector ``[n]`` of one message."""
        values = None
        if self._leaves is not None:
            values = _read_leaves(payload, self._leaves, self._width or 0)
        if self._joints is not None:  # by joint name (also when the arrays changed size)
            try:
                values = self._joints.reorder(
                    payload, values, self.topic, extra_ok=self.select is not None
                )
            except JointsChangedError:
                if not self._merges():
                    raise
                self._merge(self._joints.names)
                return self.extract(payload)
        elif values is None:
            values = self._extract_slow(payload)
            if self.merged is not None:
                return self.extract(payload)
        return values if self._index is None else values[self._index]

    def _merges(self) -> bool:
        """A ``select`` by joint names only: another publisher's joint set can be merged."""
        if self._joints is None or any(self._joints.outer):
            return False  # joint sets are merged by a JointState's ``name`` only
        return all(isinstance(s, str) for s in self.select or (1,))

    def _merge(self, prior: tuple[tuple[str, ...], ...] | None) -> None:
        """Read this topic as several publishers' joint sets from here on (``prior``: the
        joints every message read so far named), each selected joint from its own messages."""
        assert self._joints is not None and self.select is not None
        labels = tuple(str(s) for s in self.select)
        self.merged = MergedJoints(self.topic, self._joints.paths, labels, prior)
        self.names = list(labels)
        self.extract = self.merged.extract  # type: ignore[method-assign]

    def _extract_slow(self, payload: Any) -> np.ndarray:
        paths = self.fields or ("",)
        parts = []
        for path in paths:
            value = resolve(payload, path, self.topic) if path else payload
            parts.append(flatten(value, path, self.topic))
        values, names = _concat(parts)
        frames = _child_frames(payload, paths)
        if self._frames is None:
            self._frames = frames
        elif frames != self._frames:
            example = (self._frames or ("base_link",))[0]
            raise MappingError(
                f"topic {self.topic}: its {'/'.join(self.fields) or 'message'} hold frames "
                f"{', '.join(frames) or 'none'} but the first message's held "
                f"{', '.join(self._frames) or 'none'} (several tf publishers on one topic), "
                "so the feature's values would switch frames from message to message; map one "
                f"frame with frame: CHILD_FRAME (e.g. frame: {example}) "
                "instead of a path through the transforms"
            )
        if self._width is None:
            for path, (part, _) in zip(paths, parts, strict=True):
                if part.size == 0:
                    raise MappingError(
                        f"topic {self.topic}: field '{path or 'message'}' has no values in the "
                        f"first message (an empty array); {_filled_beside(payload, path)}drop "
                        f"'{path or 'message'}' from the mapping's field list"
                    )
            self._first(payload, values, names)
        elif values.size != self._width:
            raise MappingError(
                f"topic {self.topic}: field {'/'.join(self.fields) or 'message'} changed size "
                f"from {self._width} to {values.size} values between messages"
            )
        return values

    def _first(self, payload: Any, values: np.ndarray, names: list[str]) -> None:
        self._width = int(values.size)
        self._leaves = _compile(payload, self.fields)
        by_name = any(isinstance(item, str) for item in self.select or ())
        self._joints = JointOrder.of(payload, self.fields, values.size, self.topic, by_name)
        names = self._joints.labels() if self._joints is not None else names
        if self.select is None:
            self.names = names
            return
        index = []
        if self._merges() and not set(self.select) <= set(names):
            self._merge(None)  # a selected joint is another publisher's (e.g. the gripper's)
            return
        for item in self.select:
            if isinstance(item, str):
                if item not in names:
                    hint = did_you_mean(item, names) or _names_hint(names, self._joints)
                    raise MappingError(f"topic {self.topic}: select name '{item}' not found{hint}")
                index.append(names.index(item))
            elif not -values.size <= item < values.size:
                raise MappingError(
                    f"topic {self.topic}: select index {item} out of range for {values.size} values"
                )
            else:
                index.append(item % values.size)
        self._index = np.asarray(index, dtype=np.intp)
        self.names = [names[i] for i in index]


def _filled_beside(payload: Any, path: str) -> str:
    """The arrays beside an empty one that hold values (a JointState that publishes only
    ``velocity``), as the start of a hint: ``map field: velocity (it holds 6 values), or ``."""
    parent_path, _, leaf = path.rpartition(".")
    if leaf not in _JOINT_ARRAYS:
        return ""
    parent = resolve(payload, parent_path, "") if parent_path else payload
    if _message_list(parent):
        parent = parent[0]
    filled = [
        (name, len(arr))
        for name in _JOINT_ARRAYS
        if (arr := get_member(parent, name)) is not None and hasattr(arr, "__len__") and len(arr)
    ]
    if not filled:
        return ""
    name, size = filled[0]
    return f"map field: {_join(parent_path, name)} (it holds {size} values), or "


def _names_hint(names: list[str], joints: JointOrder | None) -> str:
    """What the first message does name, for a ``select`` name it lacks."""
    shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
    if joints is None:
        return f"; the values are named {shown or 'by index only'}"
    return (
        f" in the first message, which lists the joints {shown or '(none)'}; to merge the "
        "joint sets of several publishers on one topic, select joints by name only (no indices)"
    )


def _child_frames(payload: Any, paths: tuple[str, ...]) -> tuple[str, ...]:
    """The ``child_frame_id`` of every element of the lists of messages the paths point at
    (a ``TFMessage``'s ``transforms``), in order; () when there are none."""
    out: list[str] = []
    for path in paths:
        value = payload
        for part in (p for p in path.split(".") if p):
            if isinstance(value, list | tuple):
                break  # the path goes on into each element (``transforms.transform``)
            value = get_member(value, part)
        if isinstance(value, list | tuple):
            out.extend(str(f) for v in value if (f := get_member(v, "child_frame_id")) is not None)
    return tuple(out)


def _joint_fields(fields: tuple[str, ...]) -> bool:
    """Every field is a joint array: a JointState-like's ``position``/``velocity``/``effort``
    or a trajectory point's ``positions``/``velocities``/``accelerations``/``effort``."""
    return bool(fields) and all(f.rsplit(".", 1)[-1] in _JOINT_ARRAYS for f in fields)


def _joint_parent(payload: Any, path: str, topic: str = "") -> tuple[Any, str, Any, bool]:
    """``(message holding the array, array name, joint names, named by joint_names)``.

    The names are the message's own ``name`` (a JointState) or else the ``joint_names`` of a
    message around it (a JointTrajectory's ``points``, a JointTrajectoryControllerState's
    ``desired``); None when there are neither. A list on the way (``points``) must hold one
    point: a feature takes one value per joint and tick.
    """
    parent_path, _, leaf = path.rpartition(".")
    parent, outer, walked = payload, None, []
    for part in parent_path.split(".") if parent_path else ():
        outer = get_member(parent, "joint_names") if outer is None else outer
        parent = get_member(parent, part)
        walked.append(part)
        if isinstance(parent, list | tuple) or _message_list(parent):
            if outer is None:  # not a trajectory: its values are named by index
                return None, leaf, None, False
            if len(parent) == 1:
                parent = parent[0]
                continue
            where = ".".join(walked)
            raise MappingError(
                f"topic {topic}: '{where}' holds {len(parent)} trajectory points in a message, "
                f"but '{path}' can only be read from messages of one point (a leader's or "
                "a servo's command): a feature takes one value per joint and tick; map the "
                "arm's joint states (or the controller state's reference) as the action, "
                "or use action: {from: observation.state, shift: 1}"
            )
    own = get_member(parent, "name")
    if own is not None or outer is None:
        return parent, leaf, own, False
    return parent, leaf, outer, True


@dataclasses.dataclass(frozen=True)
class JointOrder:
    """The joint order of a JointState-like source's first message, one entry per field.

    A later message listing the same joints in another order is permuted into this one.
    """

    paths: tuple[str, ...]
    names: tuple[tuple[str, ...], ...]  # per field: the first message's joint names
    sizes: tuple[int, ...]
    parents: tuple[tuple[str, ...], ...] = ()  # per field: the members leading to its message
    lists: tuple[list[str], ...] = ()  # ``names`` as lists (compared without a copy)
    outer: tuple[bool, ...] = ()  # per field: named by an enclosing message's joint_names

    @classmethod
    def of(
        cls,
        payload: Any,
        fields: tuple[str, ...],
        size: int,
        topic: str = "",
        by_name: bool = False,
    ) -> JointOrder | None:
        """The order of ``payload``'s joints, or None for fields that are not joint arrays
        (values then named by index); ``by_name`` (a ``select`` by joint name) makes a
        ``name`` list whose length differs from its values' an error that says so."""
        if not _joint_fields(fields):
            return None
        names, outer = [], []
        for path in fields:
            parent, leaf, joint, around = _joint_parent(payload, path, topic)
            values = get_member(parent, leaf)
            outer.append(around)
            if joint is None or values is None:
                return None
            if len(list(joint)) != len(values):
                if by_name:
                    raise MappingError(
                        f"topic {topic}: its name list has {len(list(joint))} joints but "
                        f"'{path}' has {len(values)} values in the first message, so they "
                        "cannot be selected by name; select them by index"
                    )
                return None
            names.append(tuple(str(n) for n in joint))
        if sum(len(n) for n in names) != size:
            return None
        parents = tuple(tuple(p for p in f.rpartition(".")[0].split(".") if p) for f in fields)
        sizes = tuple(len(n) for n in names)
        lists = tuple(list(n) for n in names)
        return cls(fields, tuple(names), sizes, parents, lists, tuple(outer))

    def labels(self) -> list[str]:
        """Feature names: the joint names, suffixed by the field (``a.velocity``) for several
        (by its path, ``a.desired.positions``, where their arrays share a name)."""
        ends = label_ends(self.paths)
        return [f"{n}{end}" for end, names in zip(ends, self.names, strict=True) for n in names]

    def reorder(
        self, payload: Any, values: np.ndarray | None, topic: str, *, extra_ok: bool = False
    ) -> np.ndarray:
        """``payload``'s values ``[n]`` in the first message's joint order.

        ``values`` is the message's flat vector when its arrays have the first message's
        sizes (None when not). ``extra_ok`` (the source has a ``select``): joints the first
        message did not have are left out instead of being an error.
        """
        out, start = values, 0
        for i, (first, size, parts, listed) in enumerate(
            zip(self.names, self.sizes, self.parents, self.lists, strict=True)
        ):
            if self.outer and self.outer[i]:  # a trajectory's point, named by joint_names
                parent, _, joint, _ = _joint_parent(payload, self.paths[i], topic)
            else:
                parent = payload
                for part in parts:
                    parent = get_member(parent, part)
                joint = get_member(parent, "name")
            if values is not None and joint == listed:
                start += size
                continue
            now = tuple(str(n) for n in joint or ())
            if values is not None and now == first:
                start += size
                continue
            if out is None or out is values:
                out = np.zeros(sum(self.sizes), np.float32) if values is None else values.copy()
            out[start : start + size] = self._by_name(i, parent, now, topic, extra_ok)
            start += size
        assert out is not None
        return out

    def _by_name(
        self, i: int, parent: Any, now: tuple[str, ...], topic: str, extra_ok: bool
    ) -> np.ndarray:
        """Field ``i`` of a message listing joints ``now``, read into the first order."""
        path, first = self.paths[i], self.names[i]
        array = float_values(get_member(parent, path.rpartition(".")[2]))
        if array.size != len(now):
            raise MappingError(
                f"topic {topic}: a message lists {len(now)} joints but '{path}' has "
                f"{array.size} values (the first message had {len(first)}); drop '{path}' "
                "from the mapping's field list if the driver leaves it empty"
            )
        if now == first:
            return array
        index = {name: pos for pos, name in enumerate(now)}
        missing = [n for n in first if n not in index]
        new = [n for n in now if n not in set(first)]
        repeated = len(index) != len(now) or len(set(first)) != len(first)
        if missing or repeated or (new and not extra_ok):
            keep = (
                f"; to keep the first message's joints add select: [{', '.join(first)}]"
                if new and not missing and not repeated
                else "; map one joint set per topic, or select the joints by name to merge "
                "several publishers' joint sets"
            )
            merges = missing and not repeated and not any(self.outer)
            raise (JointsChangedError if merges else MappingError)(
                f"topic {topic}: the joints of '{path}' changed between messages "
                f"(missing: {', '.join(sorted(missing)) or 'none'}; "
                f"new: {', '.join(sorted(new)) or 'none'}){keep}"
            )
        return array[[index[n] for n in first]]


class JointsChangedError(MappingError):
    """A later message lacks joints of the first (another publisher's joint set)."""


_Leaf = tuple[tuple[str, ...], int]  # (attribute path, size; 0 = a scalar)


def _compile(payload: Any, fields: tuple[str, ...]) -> list[_Leaf] | None:
    """The scalar/array leaves a message's fields flatten to, or None when not compilable."""
    leaves: list[_Leaf] = []
    for path in fields or ("",):
        parts = tuple(p for p in path.split(".") if p)
        value = payload
        for part in parts:
            value = get_member(value, part)
        if not _leaves_of(value, parts, leaves):
            return None
    return leaves


def _leaves_of(value: Any, parts: tuple[str, ...], out: list[_Leaf]) -> bool:
    """Append the leaves of ``value`` (mirrors :func:`flatten`); False for lists of messages."""
    if isinstance(value, bool | int | float | np.number | np.bool_):
        out.append((parts, 0))
        return True
    if isinstance(value, np.ndarray | bytes | bytearray | list | tuple) or _is_sequence(value):
        items = (
            value if isinstance(value, np.ndarray | bytes | bytearray) else np.asarray(list(value))
        )
        if isinstance(items, np.ndarray) and items.dtype.kind not in "biuf":
            return False
        out.append((parts, len(items) if not isinstance(items, np.ndarray) else int(items.size)))
        return out[-1][1] > 0
    if not (isinstance(value, dict) or _is_message(value)):
        return False
    inner = _unwrap(value)
    if inner is not None:
        return _leaves_of(inner[1], (*parts, inner[0]), out)
    for required, members in _GEOMETRY:
        if all(get_member(value, m) is not None for m in required):
            return all(_leaves_of(get_member(value, m), (*parts, m), out) for m in members)
    axes = _XYZW if get_member(value, "w") is not None else _XYZ
    if all(isinstance(get_member(value, a), int | float | np.number) for a in axes):
        out.extend(((*parts, a), 0) for a in axes)
        return True
    return False


def _read_leaves(payload: Any, leaves: list[_Leaf], width: int) -> np.ndarray | None:
    """Fast extraction along compiled leaves -> float32 ``[width]``; None if the shape changed."""
    out = np.empty(width, dtype=np.float32)
    pos = 0
    for parts, size in leaves:
        value = payload
        for part in parts:
            value = value.get(part) if isinstance(value, dict) else getattr(value, part, None)
        if size == 0:
            if not isinstance(value, bool | int | float | np.number | np.bool_):
                return None
            out[pos] = value
            pos += 1
            continue
        if isinstance(value, bytes | bytearray):
            arr = np.frombuffer(value, dtype=np.uint8)
        elif isinstance(value, np.ndarray):
            arr = value.reshape(-1)
        elif isinstance(value, list | tuple) or _is_sequence(value):
            arr = np.asarray(list(value))
        else:
            return None
        if arr.size != size or arr.dtype.kind not in "biuf":
            return None
        out[pos : pos + size] = arr
        pos += size
    return out if pos == width else None
