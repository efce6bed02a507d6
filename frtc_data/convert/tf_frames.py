"""One frame of a tf topic as a stream of its own (a mapping source's ``frame:``).

A ``/tf`` is usually fed by several publishers, each with its own frames (a
``robot_state_publisher``, the odometry, a localiser), so its messages hold different
transforms. ``frame: CHILD`` takes, from each message that holds it, the transform whose
``child_frame_id`` is ``CHILD`` (a ``geometry_msgs/TransformStamped``: the source's fields are
read from it, its ``header.stamp`` is the capture stamp); the other messages are not samples of
that stream. Names match with or without ROS1's leading ``/``.

With ``parent: P`` the sample is ``CHILD``'s pose in ``P``'s frame, composed through the tree
(the recording's ``/tf_static`` included) at the latest time every moving link of the path
knows, each link interpolated there, as ``tf2``'s lookup does (:class:`TfChain`).
"""

from __future__ import annotations

import bisect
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
HOLD_NS = 1_000_000_000  # a moving link this far behind the path's newest holds its last pose
MAX_HISTORY = 4096  # transforms kept per link at most (a link faster than 4 kHz)


class _LinkHistory:
    """One moving link's transforms (``TransformStamped``, read into poses only when a lookup
    needs them) by stamp (ns, ascending), back to the last sample's time; a transform without a
    header stamp is placed at its message's log time."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.transforms: list[Any] = []
        self.stamped = True  # every transform carried a header stamp

    @property
    def first(self) -> int:
        return self.stamps[0]

    @property
    def latest(self) -> int:
        return self.stamps[-1]

    def add(self, stamp: int | None, log_ns: int, transform: Any) -> None:
        """Insert a transform in stamp order (one at a stamp already held replaces it)."""
        if stamp is None:
            self.stamped, stamp = False, log_ns
        stamps = self.stamps
        if not stamps or stamp > stamps[-1]:  # the usual case: the newest
            stamps.append(stamp)
            self.transforms.append(transform)
        else:
            at = bisect.bisect_left(stamps, stamp)
            if stamps[at] == stamp:
                self.transforms[at] = transform
                return
            stamps.insert(at, stamp)
            self.transforms.insert(at, transform)
        if len(stamps) > 2 and stamps[1] < stamps[-1] - HOLD_NS:  # no common time falls back there
            self.forget_before(stamps[-1] - HOLD_NS)
        if len(stamps) > MAX_HISTORY:
            del stamps[0], self.transforms[0]

    def forget_before(self, stamp: int) -> None:
        """Drop the transforms no lookup at ``stamp`` or later needs (keeps one at or before)."""
        keep = max(bisect.bisect_right(self.stamps, stamp) - 1, 0)
        if keep:
            del self.stamps[:keep], self.transforms[:keep]

    def at(self, stamp: int) -> Pose:
        """The link's pose at ``stamp``: interpolated between the transforms around it, the
        nearest one outside them."""
        after = bisect.bisect_left(self.stamps, stamp)
        if after >= len(self.stamps):
            return _pose_of(self.transforms[-1])
        if after == 0 or self.stamps[after] == stamp:
            return _pose_of(self.transforms[after])
        t0, t1 = self.stamps[after - 1], self.stamps[after]
        before, later = _pose_of(self.transforms[after - 1]), _pose_of(self.transforms[after])
        return interpolate(before, later, (stamp - t0) / (t1 - t0))


class TfChain:
    """``frame``'s pose in ``parent``'s frame, composed through the tree as ``tf2``'s lookup at
    the latest time does: at the latest time every moving link of the path knows (its *latest
    common time*), each link interpolated there between its two nearest transforms (positions
    linearly, rotations by slerp).

    Messages of ``static`` (the recording's ``/tf_static``, when it is not the source's own
    topic) hold the fixed links, valid at every time. A sample is taken at each message of the
    source's topic that moves a link of the path and advances the common time; it is stamped
    with that time. A moving link silent for more than :data:`HOLD_NS` behind the path's newest
    holds its last transform (where ``tf2`` would refuse to extrapolate), so a link that stops
    being published does not stop the stream.
    """

    def __init__(self, frame: str, parent: str, static: str | None) -> None:
        self.frame, self.parent, self.static = frame, parent, static
        self._child, self._root = frame.strip("/ "), parent.strip("/ ")
        self._links: dict[str, tuple[str, _LinkHistory | Pose]] = {}  # child -> (parent, link)
        self._sampled = -1  # the common time of the last sample (ns)

    def pick(self, message: Any, topic: str, log_ns: int) -> tuple[Any, int] | None:
        """``(the composed pose as a TransformStamped-like value, stamp)`` after ``message``,
        or None when it moves no link of the path, the path is not complete yet or the common
        time did not advance."""
        moved = False
        for transform in transforms_of(message, topic):
            child = str(get_member(transform, "child_frame_id") or "").strip("/ ")
            parent = str(get_member(get_member(transform, "header"), "frame_id") or "")
            if topic == self.static:
                self._links[child] = (parent.strip("/ "), _pose_of(transform))
                continue
            known = self._links.get(child)
            history = known[1] if known is not None and known[0] == parent.strip("/ ") else None
            if not isinstance(history, _LinkHistory):  # a new link, or one moved to another parent
                history = _LinkHistory()
            history.add(capture_stamp_ns(transform), log_ns, transform)
            self._links[child] = (parent.strip("/ "), history)
            moved = True
        if not moved:
            return None
        path = self._path()
        if path is None:
            return None
        links = path[0] + path[1]
        histories = [h for f in links if isinstance(h := self._links[f][1], _LinkHistory)]
        if not histories:
            return None
        newest = max(h.latest for h in histories)
        live = [h for h in histories if newest - h.latest <= HOLD_NS]
        common = min(h.latest for h in live)
        if common <= self._sampled or any(h.first > common for h in live):
            return None
        self._sampled = common
        for h in histories:
            h.forget_before(common)
        pose = compose(invert(self._down(path[1], common)), self._down(path[0], common))
        stamped = all(h.stamped for h in histories)
        return ComposedTransform(Transform.of(pose)), common if stamped else 0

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

    def _down(self, links: list[str], at_ns: int) -> Pose:
        """The pose of ``links[0]`` in the frame above ``links[-1]`` at ``at_ns`` (identity
        for none)."""
        pose = IDENTITY
        for child in links:  # nearest the frame first: pose = link * pose
            link = self._links[child][1]
            pose = compose(link.at(at_ns) if isinstance(link, _LinkHistory) else link, pose)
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


def _pose_of(stamped: Any) -> Pose:
    """``(translation, unit quaternion xyzw)`` of a ``geometry_msgs/TransformStamped``."""
    transform = get_member(stamped, "transform")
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


def interpolate(a: Pose, b: Pose, fraction: float) -> Pose:
    """The pose ``fraction`` (0..1) of the way from ``a`` to ``b``: positions linearly,
    rotations along the shorter great arc (slerp)."""
    (ta, qa), (tb, qb) = a, b
    trans = [x + fraction * (y - x) for x, y in zip(ta, tb, strict=True)]
    dot = sum(x * y for x, y in zip(qa, qb, strict=True))
    sign = -1.0 if dot < 0.0 else 1.0  # q and -q are one rotation: take the near one
    qb_near, dot = [sign * x for x in qb], sign * dot
    if dot > 1.0 - 1e-12:  # equal to rounding: linear, then normalised
        q = [x + fraction * (y - x) for x, y in zip(qa, qb_near, strict=True)]
    else:
        angle = math.acos(dot)
        wa = math.sin((1.0 - fraction) * angle) / math.sin(angle)
        wb = math.sin(fraction * angle) / math.sin(angle)
        q = [wa * x + wb * y for x, y in zip(qa, qb_near, strict=True)]
    norm = math.sqrt(sum(x * x for x in q))
    return (trans[0], trans[1], trans[2]), (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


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
