"""One frame of a tf topic as a stream of its own (a mapping source's ``frame:``).

A ``/tf`` is usually fed by several publishers, each with its own frames (a
``robot_state_publisher``, the odometry, a localiser), so its messages hold different
transforms. ``frame: CHILD`` takes, from each message that holds it, the transform whose
``child_frame_id`` is ``CHILD`` (a ``geometry_msgs/TransformStamped``: the source's fields are
read from it, its ``header.stamp`` is the capture stamp); the other messages are not samples of
that stream. Names match with or without ROS1's leading ``/``.

With ``parent: P`` the sample is ``CHILD``'s pose in ``P``'s frame, composed through the tree
from the latest transform of every link between them (:class:`TfChain`), the recording's
``/tf_static`` included; a sample is taken at each message of the topic that moves a link of
that path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from frtc_data.convert.fields import get_member
from frtc_data.errors import MappingError, closest
from frtc_data.readers.base import capture_stamp_ns

MAX_LISTED = 64  # other frames remembered for the hint of a frame no message holds


class TfFrame:
    """Picks the transform to one child frame out of tf messages (``tf2_msgs/TFMessage``,
    ROS1's ``tf/tfMessage``)."""

    static: str | None = None  # (a composed pose's static topic; one frame reads none)

    def __init__(self, frame: str) -> None:
        self.frame = frame
        self._key = frame.strip("/ ")
        self.parent: str | None = None  # the frame's parent (header.frame_id) in its first message
        self._others: dict[str, None] = {}  # other child frames seen, in order

    def pick(self, message: Any, topic: str, log_ns: int) -> tuple[Any, int] | None:
        """``(the TransformStamped to the frame, its stamp in ns or 0)`` of ``message``, or None
        when it holds none."""
        found = None
        for transform in transforms_of(message, topic):
            child = str(get_member(transform, "child_frame_id") or "")
            if child.strip("/ ") == self._key:
                found = transform if found is None else found
            elif len(self._others) < MAX_LISTED:
                self._others[child] = None
        if found is None:
            return None
        self._check_parent(found, topic, log_ns)
        return found, capture_stamp_ns(found) or 0

    def _check_parent(self, transform: Any, topic: str, log_ns: int) -> None:
        """Refuse a frame whose parent changes: its values would switch reference frames."""
        parent = str(get_member(get_member(transform, "header"), "frame_id") or "")
        if self.parent is None:
            self.parent = parent
        elif parent.strip("/ ") != self.parent.strip("/ "):
            sec, nsec = divmod(log_ns, 1_000_000_000)
            raise MappingError(
                f"topic {topic}: frame '{self.frame}' is the child of '{self.parent}' and, at log "
                f"time {sec}.{nsec:09d} s, of '{parent}' (two publishers of one frame, or a tree "
                "that changed), so its values would switch reference frames; convert the two "
                "stretches as separate recordings, or map the pose the rig computes"
            )

    def absent_error(self, topic: str, where: str) -> str:
        """Why the frame cannot be mapped: no message of ``topic`` in ``where`` holds it."""
        others = list(self._others)
        near = closest(self._key, others, n=3)
        hint = f" (did you mean {' or '.join(repr(n) for n in near)}?)" if near else ""
        shown = ", ".join(others[:12]) + (", ..." if len(others) > 12 else "")
        return (
            f"topic {topic}: no message in {where} holds frame '{self.frame}' (a transform with "
            f"that child_frame_id){hint}; its messages hold the frames {shown or '(none)'}"
        )


def transforms_of(message: Any, topic: str) -> list[Any] | tuple[Any, ...]:
    """The ``transforms`` of a tf message; a message without them is a one-line error."""
    transforms = get_member(message, "transforms")
    if not isinstance(transforms, list | tuple):
        raise MappingError(
            f"topic {topic}: frame: picks a transform out of a tf message "
            "(tf2_msgs/TFMessage), but this topic's messages hold no 'transforms' list; "
            "drop frame: from this source"
        )
    return transforms


Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]  # (t, q xyzw)
IDENTITY: Pose = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
MAX_DEPTH = 256  # links walked from a frame to the root (a cycle in a broken tree ends there)


class TfChain:
    """``frame``'s pose in ``parent``'s frame, composed from the latest transform of each link
    of the tree between them (``tf2``'s lookup at the latest time, without interpolation).

    Messages of ``static`` (the recording's ``/tf_static``, when it is not the source's own
    topic) only update links; a sample is taken at each message of the source's topic that
    moves a link of the path, with that link's stamp.
    """

    def __init__(self, frame: str, parent: str, static: str | None) -> None:
        self.frame, self.parent, self.static = frame, parent, static
        self._child, self._root = frame.strip("/ "), parent.strip("/ ")
        self._links: dict[str, tuple[str, Pose]] = {}  # child -> (parent, pose in parent)

    def pick(self, message: Any, topic: str, log_ns: int) -> tuple[Any, int] | None:
        """``(the composed pose as a TransformStamped-like value, stamp)`` after ``message``,
        or None when it moves no link of the path (or the path is not complete yet)."""
        del log_ns  # (TfFrame.pick's signature)
        moved: dict[str, int] = {}
        for transform in transforms_of(message, topic):
            child = str(get_member(transform, "child_frame_id") or "").strip("/ ")
            parent = str(get_member(get_member(transform, "header"), "frame_id") or "")
            self._links[child] = (parent.strip("/ "), _pose_of(get_member(transform, "transform")))
            moved[child] = capture_stamp_ns(transform) or 0
        if topic == self.static or not moved:
            return None
        path = self._path()
        if path is None:
            return None
        stamps = [moved[f] for f in path[0] + path[1] if f in moved]
        if not stamps:
            return None
        pose = compose(invert(self._down(path[1])), self._down(path[0]))
        return ComposedTransform(Transform.of(pose)), max(stamps)

    def _path(self) -> tuple[list[str], list[str]] | None:
        """The links from the common ancestor down to ``frame`` and down to ``parent`` (each
        listed by child frame, nearest the ancestor last), or None when they do not meet."""
        up_child, up_parent = self._ancestors(self._child), self._ancestors(self._root)
        above_parent = set(up_parent)
        common = next((f for f in up_child if f in above_parent), None)
        if common is None:
            return None
        return up_child[: up_child.index(common)], up_parent[: up_parent.index(common)]

    def _ancestors(self, frame: str) -> list[str]:
        """``frame`` and the frames above it, up to the root of what is known."""
        out = [frame]
        while out[-1] in self._links and len(out) < MAX_DEPTH:
            above = self._links[out[-1]][0]
            if above in out:
                break
            out.append(above)
        return out

    def _down(self, links: list[str]) -> Pose:
        """The pose of ``links[0]`` in the frame above ``links[-1]`` (identity for none)."""
        pose = IDENTITY
        for child in links:  # nearest the frame first: pose = link * pose
            pose = compose(self._links[child][1], pose)
        return pose

    def absent_error(self, topic: str, where: str) -> str:
        """Why no sample was taken: the two frames never met in one tree, or never moved."""
        known = sorted(self._links)
        if self._child not in self._links and self._child not in {
            p for p, _ in self._links.values()
        }:
            near = closest(self._child, known, n=3)
            hint = f" (did you mean {' or '.join(repr(n) for n in near)}?)" if near else ""
            return (
                f"topic {topic}: no message in {where} holds frame '{self.frame}'{hint}; the "
                f"tree's frames: {', '.join(known[:12]) or '(none)'}"
            )
        if self._path() is None:
            chain = " -> ".join(reversed(self._ancestors(self._child)))
            other = " -> ".join(reversed(self._ancestors(self._root)))
            return (
                f"topic {topic}: frames '{self.parent}' and '{self.frame}' are in no common tree "
                f"in {where} ({chain}; {other}), so no pose of one in the other exists; name a "
                "parent above the frame"
            )
        return (
            f"topic {topic}: no message in {where} moves the links from '{self.parent}' to "
            f"'{self.frame}' (all of them are static): map it from the static topic with "
            "latched: true"
        )


def _pose_of(transform: Any) -> Pose:
    """``(translation, unit quaternion xyzw)`` of a ``geometry_msgs/Transform``."""
    t, q = get_member(transform, "translation"), get_member(transform, "rotation")
    x, y, z, w = (float(get_member(q, a) or 0.0) for a in ("x", "y", "z", "w"))
    norm = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    trans = (float(get_member(t, "x")), float(get_member(t, "y")), float(get_member(t, "z")))
    return trans, (x / norm, y / norm, z / norm, w / norm)


def compose(a: Pose, b: Pose) -> Pose:
    """``a * b``: pose ``b`` (in ``a``'s child frame) in ``a``'s parent frame."""
    (ta, qa), (tb, qb) = a, b
    rx, ry, rz = _rotate(qa, tb)
    return (ta[0] + rx, ta[1] + ry, ta[2] + rz), _multiply(qa, qb)


def invert(a: Pose) -> Pose:
    """The inverse transform of ``a``."""
    t, (x, y, z, w) = a
    conj = (-x, -y, -z, w)
    rx, ry, rz = _rotate(conj, t)
    return (-rx, -ry, -rz), conj


def _multiply(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _rotate(q: tuple[float, ...], v: tuple[float, ...]) -> tuple[float, float, float]:
    """``v`` rotated by unit quaternion ``q`` (xyzw)."""
    x, y, z, _ = _multiply(_multiply(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return x, y, z


@dataclass(frozen=True)
class Vector3:
    x: float
    y: float
    z: float


@dataclass(frozen=True)
class Quaternion:
    x: float
    y: float
    z: float
    w: float


@dataclass(frozen=True)
class Transform:
    """A composed ``geometry_msgs/Transform``."""

    translation: Vector3
    rotation: Quaternion

    @classmethod
    def of(cls, pose: Pose) -> Transform:
        return cls(Vector3(*pose[0]), Quaternion(*pose[1]))


@dataclass(frozen=True)
class ComposedTransform:
    """What a composed sample reads like: a ``TransformStamped`` without a header (its fields
    are ``transform.translation``, ``transform.rotation``)."""

    transform: Transform
