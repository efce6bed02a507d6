"""One JointState topic fed by several publishers: each selected joint from its latest sample.

A common rig publishes one ``/joint_states`` from several drivers: the arm's driver with the
arm joints at 100-1000 Hz, the gripper's driver with the finger joint(s) at another rate. A
source that ``select``s joints by name from more than one of these *joint sets* (the joint
names a message lists) is merged per joint: at every tick each selected joint takes its value
from the latest message at or before the tick that names it, and the tick is stale for the
source when the oldest of those samples is older than ``max_age``, exactly as if every joint
set were a stream of its own.

Pass 1 (:class:`MergedJoints`) reads each message's selected joints (zeros where it names
none) and which joint set it holds; :func:`merge` then forward-fills every joint in the
stream's time order, so that the row of the message a tick selects (the latest of the topic)
holds every joint's latest sample. A selected name that no message carries, and a joint that
two joint sets carry with values that disagree (see :data:`AGREE_TOLERANCE`), are refused.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass
from typing import Any

import numpy as np

from frtc_data.errors import MappingError, did_you_mean


def float_values(raw: Any) -> np.ndarray:
    """A message's array field (a numpy array, a sequence, or None: empty) as float32 ``[N]``."""
    items = raw if isinstance(raw, np.ndarray) else list(raw if raw is not None else ())
    return np.asarray(items, dtype=np.float32).reshape(-1)


AGREE_TOLERANCE = 1e-3
"""A joint named by two joint sets (two publishers) must agree between them: each sample of
one set lies within the range of the other set's samples just before and just after it, give
or take this much (in the joint's units: rad or m). One that does not (a ``joint_state_publisher``
publishing zeros for a joint a driver reports) is refused: which publisher's value a frame held
would depend on which one published last."""

NO_STAMP = np.iinfo(np.int64).min
"""The stamp of a row that does not yet hold every selected joint (never fresh)."""


@dataclass
class JointSet:
    """The joints one publisher's messages list (one entry per field) and what it gives."""

    names: tuple[tuple[str, ...], ...]  # per field, in the first such message's order
    columns: tuple[int, ...]  # the source's values this set carries
    messages: int = 0  # messages with this joint set

    def label(self) -> str:
        """``[a, b, c]``: the set's joint names."""
        return "[" + ", ".join(dict.fromkeys(n for names in self.names for n in names)) + "]"


@dataclass
class _Layout:
    """How to read one message layout (joint names per field) into the source's row."""

    set_index: int
    src: np.ndarray  # intp: positions in the message's concatenated field arrays
    dst: np.ndarray  # intp: the source's columns they fill


class MergedJoints:
    """Pass-1 extraction of a source whose ``select`` by name spans several joint sets.

    ``extract(payload) -> float32 [n]`` (zeros for the joints the message does not name);
    ``set_ids`` records each message's joint set. Messages read before the switch to merging
    (``prior``: the first message's joint names, which every such message held) are set 0.
    """

    def __init__(
        self,
        topic: str,
        paths: tuple[str, ...],
        labels: tuple[str, ...],
        prior: tuple[tuple[str, ...], ...] | None = None,
    ) -> None:
        self.topic = topic
        self.paths = paths
        self.labels = labels  # the source's value names, in select order
        self.names = list(labels)
        self.sets: list[JointSet] = []
        self.set_ids = array("i")
        self.prior = 0  # rows read before merging began (set 0); filled in by :func:`merge`
        self._layouts: dict[tuple[tuple[str, ...], ...], _Layout] = {}
        self._by_joints: dict[frozenset[str], int] = {}
        self._parents = tuple(tuple(p for p in f.rpartition(".")[0].split(".") if p) for f in paths)
        self._leaves = tuple(f.rpartition(".")[2] for f in paths)
        if prior is not None:
            self._layout(prior)

    def extract(self, payload: Any) -> np.ndarray:
        """The selected joints this message names (zeros for the others) -> float32 ``[n]``."""
        parents = []
        for parts in self._parents:
            parent = payload
            for part in parts:
                parent = _member(parent, part)
            parents.append(parent)
        key = tuple(tuple(str(n) for n in _member(p, "name") or ()) for p in parents)
        layout = self._layouts.get(key) or self._layout(key)
        row = np.zeros(len(self.labels), dtype=np.float32)
        if layout.src.size:
            arrays = [
                self._array(p, leaf, names)
                for p, leaf, names in zip(parents, self._leaves, key, strict=True)
            ]
            flat = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
            row[layout.dst] = flat[layout.src]
        self.set_ids.append(layout.set_index)
        self.sets[layout.set_index].messages += 1
        return row

    def _array(self, parent: Any, leaf: str, names: tuple[str, ...]) -> np.ndarray:
        arr = float_values(_member(parent, leaf))
        if arr.size != len(names):
            raise MappingError(
                f"topic {self.topic}: a message lists {len(names)} joints but '{leaf}' has "
                f"{arr.size} values; drop '{leaf}' from the mapping's field list if the driver "
                "leaves it empty"
            )
        return arr

    def _layout(self, key: tuple[tuple[str, ...], ...]) -> _Layout:
        """Register a message layout (joint names per field) and its joint set."""
        labels = _labels(self.paths, key)
        where = {label: pos for pos, label in enumerate(labels)}
        if len(where) != len(labels):
            raise MappingError(
                f"topic {self.topic}: a message names a joint twice "
                f"({', '.join(_repeated(labels))}), so its joints cannot be read by name"
            )
        dst = [col for col, label in enumerate(self.labels) if label in where]
        joints = frozenset(n for names in key for n in names)
        index = self._by_joints.get(joints)
        if index is None:
            index = self._by_joints[joints] = len(self.sets)
            self.sets.append(JointSet(key, tuple(dst)))
        src = np.asarray([where[self.labels[c]] for c in dst], dtype=np.intp)
        layout = self._layouts[key] = _Layout(index, src, np.asarray(dst, dtype=np.intp))
        return layout


def _member(obj: Any, name: str) -> Any:
    return obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)


def _labels(paths: tuple[str, ...], names: tuple[tuple[str, ...], ...]) -> list[str]:
    """Value names as :meth:`~frtc_data.convert.fields.JointOrder.labels` gives them."""
    return [f"{n}{end}" for end, joint in zip(label_ends(paths), names, strict=True) for n in joint]


def label_ends(paths: tuple[str, ...]) -> list[str]:
    """What follows a joint's name in its value names, per field: nothing for one field, else
    the array's name (``.velocity``), or its whole path where two fields' arrays share a name
    (``.desired.positions`` beside ``.actual.positions``)."""
    if len(paths) == 1:
        return [""]
    leaves = [path.rpartition(".")[2] for path in paths]
    whole = len(set(leaves)) < len(leaves)
    return [f".{path}" if whole else f".{leaf}" for path, leaf in zip(paths, leaves, strict=True)]


def _repeated(labels: list[str]) -> list[str]:
    seen: set[str] = set()
    return [n for n in labels if n in seen or seen.add(n)]  # type: ignore[func-returns-value]


@dataclass
class MergedValues:
    """A merged source after pass 1: forward-filled rows and where each joint came from.

    Arrays are in the topic's log order (one row per message); ``positions[i, k]`` is the
    place, in the stream's time order, of the latest message of contributing joint set ``k``
    at or before message ``i`` (-1 for none, and for messages not on the clock).
    """

    sets: list[JointSet]  # every joint set seen on the topic
    contributing: list[int]  # the sets that carry a selected joint
    carriers: list[list[int]]  # per column: indices into ``contributing``
    order: np.ndarray  # intp [k]: the stream's placed messages in time order
    positions: np.ndarray  # intp [n, len(contributing)]
    stamps: np.ndarray  # int64 [n]: the oldest sample a row holds (NO_STAMP: incomplete)
    first_complete: int  # log index of the earliest message whose row holds every joint
    set_ids: np.ndarray  # int32 [n]: each message's joint set (index into ``sets``)
    spans: list[tuple[int, int]]  # per column: first and last stamp of a message naming it
    labels: tuple[str, ...] = ()  # the source's value names

    def bounds(self) -> tuple[int, int]:
        """The latest first and the earliest last sample over the selected joints: the grid
        runs where every joint has been named, as over a feature's streams."""
        return max(a for a, _ in self.spans), min(b for _, b in self.spans)

    def overlap_error(self, topic: str, where: str, clock: str) -> MappingError:
        """The error for joints of one topic that are never named at once."""
        late = max(range(len(self.spans)), key=lambda c: self.spans[c][0])
        early = min(range(len(self.spans)), key=lambda c: self.spans[c][1])
        return MappingError(
            f"{where}: the selected joints of {topic} are never all published at once: "
            f"'{self.labels[late]}' is first named at {self.spans[late][0] / 1e9:.3f} s, "
            f"after '{self.labels[early]}' is last named at {self.spans[early][1] / 1e9:.3f} "
            f"s ({clock} clock); select joints that are published together"
        )

    def fill(self, idx: np.ndarray) -> np.ndarray:
        """Selected rows ``idx`` (intp ``[F]``), rows that do not yet hold every joint (ticks
        of a latched source before it did) replaced by the first one that does."""
        out = idx.copy()
        out[(idx < 0) | (self.stamps[np.maximum(idx, 0)] == NO_STAMP)] = self.first_complete
        return out

    def stale(self, ticks: np.ndarray, idx: np.ndarray, max_age_ns: float) -> np.ndarray:
        """Bool ``[F]``: some selected joint's sample at rows ``idx`` is older than
        ``max_age_ns``, or missing (no row, or a row before every joint was seen)."""
        stamps = self.stamps[np.maximum(idx, 0)]
        missing = (idx < 0) | (stamps == NO_STAMP)
        if np.isinf(max_age_ns):
            return missing
        return missing | (ticks - np.where(missing, ticks, stamps) > max_age_ns)

    def sources(self, idx: np.ndarray) -> np.ndarray:
        """Log indices of the messages whose values rows ``idx`` hold -> intp ``[m]``, unique."""
        pos = self.positions[idx[idx >= 0]]
        used = pos[pos >= 0]
        return np.unique(self.order[used]) if used.size else np.zeros(0, dtype=np.intp)

    def note(self) -> str:
        """One line for the report: how many joint sets were merged, and which."""
        sets = [self.sets[k] for k in self.contributing]
        listed = "; ".join(f"{s.label()} {s.messages} messages" for s in sets)
        other = [s for i, s in enumerate(self.sets) if i not in self.contributing]
        left = (
            f"; {sum(s.messages for s in other)} messages of "
            f"{', '.join(s.label() for s in other)} hold no selected joint"
            if other
            else ""
        )
        return f"merged from {len(sets)} publishers' joint sets: {listed}{left}"

    def report(self) -> dict[str, Any]:
        """The stream's ``joint_sets`` entry in the report."""
        return {
            "merged_from": len(self.contributing),
            "note": self.note(),
            "sets": [
                {
                    "joints": [n for names in s.names for n in names],
                    "messages": s.messages,
                    "selected": i in self.contributing,
                }
                for i, s in enumerate(self.sets)
            ],
        }


def merge(
    joints: MergedJoints,
    values: np.ndarray,
    stamps: np.ndarray,
    order: np.ndarray,
    log_ns: np.ndarray,
) -> MergedValues:
    """Forward-fill ``values`` (float32 ``[n, d]``, log order, modified in place) per joint.

    ``stamps`` (int64 ``[n]``) are the stream's clock times and ``order`` (intp) its placed
    messages in time order; ``log_ns`` serves the error messages.
    """
    n = values.shape[0]
    joints.prior = n - len(joints.set_ids)
    set_ids = np.concatenate(
        [np.zeros(joints.prior, np.int32), np.frombuffer(joints.set_ids, np.int32)]
    )
    if joints.prior:
        joints.sets[0].messages += joints.prior
    placed_sets = set_ids[order]
    _check_carried(joints, placed_sets)
    contributing = [k for k, s in enumerate(joints.sets) if s.columns and (placed_sets == k).any()]
    carriers = [
        [j for j, k in enumerate(contributing) if col in joints.sets[k].columns]
        for col in range(len(joints.labels))
    ]
    steps = np.arange(order.size)
    latest = np.empty((order.size, len(contributing)), dtype=np.intp)  # time order
    for j, k in enumerate(contributing):
        latest[:, j] = np.maximum.accumulate(np.where(placed_sets == k, steps, -1))
    sorted_values = values[order]
    oldest = np.full(order.size, np.iinfo(np.int64).max, dtype=np.int64)
    complete = np.ones(order.size, dtype=bool)
    for col, held in enumerate(carriers):
        held_sets = [contributing[j] for j in held]
        _check_agree(joints, col, held_sets, placed_sets, sorted_values, order, log_ns)
        pos = latest[:, held].max(axis=1)
        ok = pos >= 0
        complete &= ok
        sorted_values[ok, col] = sorted_values[pos[ok], col]
        oldest = np.minimum(oldest, np.where(ok, stamps[order[np.maximum(pos, 0)]], oldest))
    values[order] = sorted_values
    row_stamps = np.full(n, NO_STAMP, dtype=np.int64)
    row_stamps[order] = np.where(complete, oldest, NO_STAMP)
    positions = np.full((n, len(contributing)), -1, dtype=np.intp)
    positions[order] = latest
    first = int(order[np.argmax(complete)]) if complete.any() else 0
    spans = []  # per column: its first and last sample (any set that names it)
    for held in carriers:
        mine = np.flatnonzero(np.isin(placed_sets, [contributing[j] for j in held]))
        spans.append((int(stamps[order[mine[0]]]), int(stamps[order[mine[-1]]])))
    return MergedValues(
        joints.sets,
        contributing,
        carriers,
        order,
        positions,
        row_stamps,
        first,
        set_ids,
        spans,
        joints.labels,
    )


def _check_carried(joints: MergedJoints, placed_sets: np.ndarray) -> None:
    """Refuse a selected name that no message (on the stream's clock) names."""
    have = {c for k, s in enumerate(joints.sets) if (placed_sets == k).any() for c in s.columns}
    missing = [label for col, label in enumerate(joints.labels) if col not in have]
    if not missing:
        return
    carried = list(
        dict.fromkeys(label for s in joints.sets for label in _labels(joints.paths, s.names))
    )
    shown = ", ".join(carried[:16]) + (", ..." if len(carried) > 16 else "")
    sets = "; ".join(f"{s.label()} ({s.messages} messages)" for s in joints.sets)
    unplaced = [label for label in missing if label in carried]
    why = (
        " (its messages that name it have no capture stamp and were left out on the header "
        "clock: convert with clock: log)"
        if unplaced
        else did_you_mean(missing[0], carried)
    )
    raise MappingError(
        f"topic {joints.topic}: select name '{missing[0]}' is in none of its messages{why}; "
        f"they name the joints {shown or '(none)'}, in {len(joints.sets)} joint set(s): {sets}"
    )


def _check_agree(
    joints: MergedJoints,
    col: int,
    sets: list[int],
    placed_sets: np.ndarray,
    sorted_values: np.ndarray,
    order: np.ndarray,
    log_ns: np.ndarray,
) -> None:
    """Refuse a joint that two joint sets carry with values that disagree (
    :data:`AGREE_TOLERANCE`): each set's samples must lie within the range of every other
    set's samples just before and after them."""
    if len(sets) < 2:
        return
    for a in sets:
        at_a = np.flatnonzero(placed_sets == a)
        for b in sets:
            if a == b:
                continue
            at_b = np.flatnonzero(placed_sets == b)
            after = np.searchsorted(at_a, at_b)  # a's first message after each b message
            inside = (after > 0) & (after < at_a.size)
            if not inside.any():
                continue
            mine = sorted_values[at_b[inside], col]
            before_v = sorted_values[at_a[after[inside] - 1], col]
            after_v = sorted_values[at_a[after[inside]], col]
            low = np.minimum(before_v, after_v) - AGREE_TOLERANCE
            high = np.maximum(before_v, after_v) + AGREE_TOLERANCE
            bad = np.flatnonzero((mine < low) | (mine > high))
            if bad.size == 0:
                continue
            i = int(bad[0])
            message = int(order[at_b[inside][i]])
            sec, nsec = divmod(int(log_ns[message]), 1_000_000_000)
            raise MappingError(
                f"topic {joints.topic}: '{joints.labels[col]}' is named by two publishers' "
                f"joint sets that disagree: {mine[i]:.6g} in the message at log time "
                f"{sec}.{nsec:09d} s of {joints.sets[b].label()}, while "
                f"{joints.sets[a].label()} gave {before_v[i]:.6g} just before and "
                f"{after_v[i]:.6g} just after, so a frame's value would depend on which "
                "published last; select that joint from a topic one publisher feeds (record "
                "the drivers on separate topics, e.g. remap one driver's joint_states)"
            )
