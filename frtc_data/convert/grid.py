"""The time grid: integer-nanosecond ticks at ``fps`` and as-of sample selection (vectorised).

Tick ``f`` sits at ``t_start + round(f * 1e9 / fps)`` ns (computed in integers, halves round
up). ``t_start`` is the latest first-sample time over the bounding streams and the ticks run up
to the earliest last-sample time, so every bounding stream has a sample at or before every
tick. Each source takes the latest sample whose stamp is at or before the tick (never a later
one); equal stamps resolve to the one logged last (stable sort). A tick is *stale* for a source
when that sample is older than the source's ``max_age``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NS = 1_000_000_000


@dataclass(frozen=True)
class StreamTimes:
    """One stream's sample times in log order: ``stamps[i]`` is message ``i``'s clock time (ns).

    ``order`` sorts them stably (``stamps[order]`` is non-decreasing, ties keep log order). It
    holds only the messages placed on the clock: one left out (no capture stamp on the header
    clock) is never selected, and counts nowhere but in ``stamps``.
    """

    stamps: np.ndarray  # int64 [n], log order
    order: np.ndarray  # intp [k <= n]: the placed messages, in time order

    @classmethod
    def from_stamps(cls, stamps: np.ndarray, keep: np.ndarray | None = None) -> StreamTimes:
        """Build from int64 stamps ``[n]`` in log order; ``keep`` (bool ``[n]``) places only
        those messages on the clock (default: all)."""
        stamps = np.asarray(stamps, dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        if keep is not None:
            order = order[np.asarray(keep, dtype=bool)[order]]
        return cls(stamps, order)

    @property
    def count(self) -> int:
        """Number of messages placed on the clock."""
        return int(self.order.size)

    def placed(self) -> np.ndarray:
        """Bool ``[n]`` in log order: the message has a place on the clock."""
        mask = np.zeros(self.stamps.shape, dtype=bool)
        mask[self.order] = True
        return mask

    @property
    def sorted(self) -> np.ndarray:
        """Stamps in time order, int64 ``[n]``."""
        return self.stamps[self.order]

    @property
    def first(self) -> int:
        """Earliest stamp (ns)."""
        return int(self.stamps[self.order[0]])

    @property
    def last(self) -> int:
        """Latest stamp (ns)."""
        return int(self.stamps[self.order[-1]])


def tick_times(t_start: int, t_end: int, fps: int) -> np.ndarray:
    """Ticks ``t_start + round(f * 1e9 / fps)`` up to ``t_end`` (inclusive) -> int64 ``[F]``."""
    if t_end < t_start:
        return np.zeros(0, dtype=np.int64)
    span = t_end - t_start
    count = span * fps // NS + 2  # one past the last candidate
    f = np.arange(count, dtype=np.int64)
    offsets = (2 * f * NS + fps) // (2 * fps)
    ticks = t_start + offsets
    return ticks[ticks <= t_end]


def bounds(streams: list[StreamTimes]) -> tuple[int, int]:
    """``(t_start, t_end)``: latest first sample and earliest last sample over ``streams``."""
    return max(s.first for s in streams), min(s.last for s in streams)


def select(stream: StreamTimes, ticks: np.ndarray) -> np.ndarray:
    """Per tick, the log-order index of the latest sample at or before it -> intp ``[F]``.

    -1 where the stream has no sample at or before the tick.
    """
    pos = np.searchsorted(stream.sorted, ticks, side="right") - 1
    out = np.full(ticks.shape, -1, dtype=np.intp)
    ok = pos >= 0
    out[ok] = stream.order[pos[ok]]
    return out


def select_latched(stream: StreamTimes, ticks: np.ndarray) -> np.ndarray:
    """Like :func:`select`, but ticks before the first sample take the first sample.

    A latched topic (published once, e.g. the initial scene state) describes a fact that held
    before the recording saw it, so it is valid from the start.
    """
    idx = select(stream, ticks)
    idx[idx < 0] = stream.order[0]
    return idx


def stale_mask(
    stream: StreamTimes, ticks: np.ndarray, idx: np.ndarray, max_age_ns: float
) -> np.ndarray:
    """Bool ``[F]``: the selected sample is older than ``max_age_ns`` (or missing)."""
    if np.isinf(max_age_ns):
        return idx < 0
    age = ticks - stream.stamps[np.maximum(idx, 0)]
    return (idx < 0) | (age > max_age_ns)
