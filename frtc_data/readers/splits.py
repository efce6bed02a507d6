"""ROS1 split bags: the files ``rosbag record --split`` writes for one recording.

``rosbag record --split --size=...`` (or ``--duration=...``) writes one recording as
``PREFIX_0.bag``, ``PREFIX_1.bag``, ... (``-o name``: ``PREFIX`` is
``name_YYYY-MM-DD-HH-MM-SS``; ``-O name``: ``name``); with ``--max-splits`` only the
last parts are kept. Each part holds what was received while it was open, so a latched
topic (``/tf_static``, ``/sim/initial_state``) is in the first part only.

:func:`split_groups` finds, among the inputs, the parts of one split recording (see
:data:`SPLIT_GAP_S` for the rule); :func:`open_split_bag` reads them as one recording.
Bags named alike on purpose (``ep_0.bag``, ``ep_1.bag``: separate episodes) are never
contiguous in time and stay separate.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from frtc_data.errors import FrtcUserError, RecordingError
from frtc_data.readers import ros1
from frtc_data.readers.merge import MergedRecording

SPLIT_GAP_S = 1.0
"""Part N+1 continues part N when its first message is logged at most this many seconds
after part N's last one (or up to :data:`SPLIT_OVERLAP_S` before it). rosbag opens the
next part for the message that overflowed the last one, so the gap is one message
interval; a bag recorded separately starts seconds later (recorder start, subscription,
reset of the scene), and bags recorded at the same time (one per robot) overlap. Names
must be ``PREFIX_N.bag`` with the same ``PREFIX`` in one folder and consecutive ``N``
written without leading zeros (``episode_000001.bag``, as ``frtc-sim`` names its
episodes, is not a part)."""

SPLIT_OVERLAP_S = 0.1
"""How far part N+1 may start before part N's last message: rosbag stamps messages as its
subscriber threads receive them, so stamps across topics are slightly out of order."""

_PART_NAME = re.compile(r"(.+)_(0|[1-9][0-9]*)\.bag")


def split_part(path: Path) -> tuple[str, int] | None:
    """``(PREFIX, N)`` of a file named like a split part ``PREFIX_N.bag``, else None."""
    match = _PART_NAME.fullmatch(path.name)
    return (match.group(1), int(match.group(2))) if match else None


def split_groups(paths: Sequence[Path], *, salvage: bool = False) -> list[tuple[Path, ...]]:
    """``paths`` grouped into recordings: the parts of one split bag (in part order) form a
    group, every other path is a group of its own. Groups keep the place of their first
    given path, so a shell glob's order (``_10`` before ``_2``) does not matter.

    Only bags that open are considered (a damaged part stays alone and fails, or is
    salvaged, on its own); reading a part's times reads its index, not its messages.
    """
    candidates: dict[tuple[Path, str], list[tuple[int, Path]]] = {}
    for path in paths:
        part = split_part(path)
        if part is not None and path.is_file():
            key = (path.expanduser().resolve().parent, part[0])
            candidates.setdefault(key, []).append((part[1], path))
    group_of: dict[Path, tuple[Path, ...]] = {}
    for parts in candidates.values():
        if len(parts) < 2:
            continue
        for group in _contiguous_runs(sorted(parts), salvage):
            for path in group:
                group_of[path] = group
    out: list[tuple[Path, ...]] = []
    placed: set[tuple[Path, ...]] = set()
    for path in paths:
        group = group_of.get(path, (path,))
        if group not in placed:
            placed.add(group)
            out.append(group)
    return out


def _contiguous_runs(parts: list[tuple[int, Path]], salvage: bool) -> list[tuple[Path, ...]]:
    """Runs of two or more parts with consecutive numbers whose times follow on."""
    runs: list[list[Path]] = []
    last: tuple[int, int] | None = None  # (number, end_ns) of the previous part
    for number, path in parts:
        span = _span(path, salvage)
        follows = (
            last is not None
            and span is not None
            and number == last[0] + 1
            and -SPLIT_OVERLAP_S * 1e9 <= span[0] - last[1] <= SPLIT_GAP_S * 1e9
            and span[1] >= last[1]
        )
        if follows:
            runs[-1].append(path)
        else:
            runs.append([path])
        last = (number, span[1]) if span is not None else None
    return [tuple(run) for run in runs if len(run) > 1]


def _span(path: Path, salvage: bool) -> tuple[int, int] | None:
    """(first, last) log time of a ROS1 bag, None when it is empty or does not open."""
    try:
        bag = ros1.Ros1Bag(path, salvage=salvage)
    except (RecordingError, OSError):
        return None
    try:
        start, end = bag.start_ns(), bag.end_ns()
    finally:
        bag.close()
    return (start, end) if start is not None and end is not None else None


def open_split_bag(
    parts: Sequence[Path], *, msg_dirs: Iterable[str | Path] = (), salvage: bool = False
) -> MergedRecording:
    """The parts of one split ROS1 bag (in part order) as one recording; its ``path`` is
    the first part's."""
    bags: list[ros1.Ros1Bag] = []
    try:
        for index, part in enumerate(parts):
            try:
                bags.append(ros1.Ros1Bag(part, salvage=salvage, file_index=index))
            except PermissionError as err:
                raise FrtcUserError(f"cannot read {part}: permission denied") from err
        detail = f"split bag of {len(parts)} parts"
        return MergedRecording(Path(parts[0]), "ros1", bags, msg_dirs, detail=detail)
    except BaseException:
        for bag in bags:
            bag.close()
        raise


def part_names(parts: Sequence[Path]) -> str:
    """``a_0.bag, a_1.bag, a_2.bag`` (the first two and the last of a longer list)."""
    names = [p.name for p in parts]
    return ", ".join(names if len(names) <= 4 else [names[0], names[1], "...", names[-1]])
