"""One frame of a tf topic as a stream of its own (a mapping source's ``frame:``).

A ``/tf`` is usually fed by several publishers, each with its own frames (a
``robot_state_publisher``, the odometry, a localiser), so its messages hold different
transforms. ``frame: CHILD`` takes, from each message that holds it, the transform whose
``child_frame_id`` is ``CHILD`` (a ``geometry_msgs/TransformStamped``: the source's fields are
read from it, its ``header.stamp`` is the capture stamp); the other messages are not samples of
that stream. Names match with or without ROS1's leading ``/``.
"""

from __future__ import annotations

from typing import Any

from frtc_data.convert.fields import get_member
from frtc_data.errors import MappingError, closest

MAX_LISTED = 64  # other frames remembered for the hint of a frame no message holds


class TfFrame:
    """Picks the transform to one child frame out of tf messages (``tf2_msgs/TFMessage``,
    ROS1's ``tf/tfMessage``)."""

    def __init__(self, frame: str) -> None:
        self.frame = frame
        self._key = frame.strip("/ ")
        self.parent: str | None = None  # the frame's parent (header.frame_id) in its first message
        self._others: dict[str, None] = {}  # other child frames seen, in order

    def pick(self, message: Any, topic: str, log_ns: int) -> Any | None:
        """The ``TransformStamped`` to the frame in ``message``, or None when it holds none."""
        transforms = get_member(message, "transforms")
        if not isinstance(transforms, list | tuple):
            raise MappingError(
                f"topic {topic}: frame: picks a transform out of a tf message "
                "(tf2_msgs/TFMessage), but this topic's messages hold no 'transforms' list; "
                "drop frame: from this source"
            )
        found = None
        for transform in transforms:
            child = str(get_member(transform, "child_frame_id") or "")
            if child.strip("/ ") == self._key:
                found = transform if found is None else found
            elif len(self._others) < MAX_LISTED:
                self._others[child] = None
        if found is not None:
            self._check_parent(found, topic, log_ns)
        return found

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
