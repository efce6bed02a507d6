"""The time grid: integer-ns ticks, latest-at-or-before selection, stable ties, staleness."""

from __future__ import annotations

import math

import numpy as np

from frtc_data.convert.grid import (
    NS,
    StreamTimes,
    bounds,
    select,
    select_latched,
    stale_mask,
    tick_times,
)


def test_ticks_are_integer_ns_rounded_from_t_start() -> None:
    ticks = tick_times(1_000, 1_000 + NS, 30)
    assert ticks.dtype == np.int64 and ticks.size == 31
    expected = [1_000 + round(f * NS / 30) for f in range(31)]
    assert ticks.tolist() == expected
    assert ticks[1] - ticks[0] == 33_333_333 and ticks[2] - ticks[0] == 66_666_667


def test_ticks_stop_at_t_end_inclusive_and_empty_when_reversed() -> None:
    assert tick_times(0, 99, 10).tolist() == [0]
    assert tick_times(0, 100_000_000, 10).tolist() == [0, 100_000_000]
    assert tick_times(5, 4, 10).size == 0


def test_long_recordings_do_not_drift() -> None:
    # 10 hours at 30 fps: tick f is exactly t0 + round(f * 1e9 / 30), no accumulated error.
    t0 = 1_700_000_000 * NS
    ticks = tick_times(t0, t0 + 36_000 * NS, 30)
    assert ticks.size == 36_000 * 30 + 1
    assert int(ticks[-1]) == t0 + 36_000 * NS
    f = 1_000_001
    assert int(ticks[f]) == t0 + (f * NS + 15) // 30


def test_bounds_latest_first_and_earliest_last() -> None:
    a = StreamTimes.from_stamps(np.array([10, 20, 30, 40]))
    b = StreamTimes.from_stamps(np.array([15, 25, 35]))
    assert bounds([a, b]) == (15, 35)


def test_select_latest_at_or_before_never_later() -> None:
    s = StreamTimes.from_stamps(np.array([100, 200, 300]))
    ticks = np.array([99, 100, 150, 199, 200, 299, 300, 1_000])
    assert select(s, ticks).tolist() == [-1, 0, 0, 0, 1, 1, 2, 2]


def test_out_of_order_stamps_are_sorted_and_index_log_order() -> None:
    # logged in order 0..3 but stamps 2 and 1 swapped: log index 2 has stamp 200.
    s = StreamTimes.from_stamps(np.array([100, 300, 200, 400]))
    assert select(s, np.array([150, 250, 350, 450])).tolist() == [0, 2, 1, 3]


def test_duplicate_stamps_take_the_last_logged() -> None:
    s = StreamTimes.from_stamps(np.array([100, 200, 200, 200, 300]))
    assert select(s, np.array([200, 250])).tolist() == [3, 3]


def test_latched_holds_from_the_start() -> None:
    s = StreamTimes.from_stamps(np.array([500]))
    assert select_latched(s, np.array([0, 499, 500, 10**12])).tolist() == [0, 0, 0, 0]


def test_stale_when_newest_sample_is_older_than_max_age() -> None:
    s = StreamTimes.from_stamps(np.array([0, 100, 400]))
    ticks = np.array([50, 150, 200, 201, 399, 400])
    idx = select(s, ticks)
    assert stale_mask(s, ticks, idx, 100).tolist() == [False, False, False, True, True, False]
    assert not stale_mask(s, ticks, idx, math.inf).any()
    assert stale_mask(s, np.array([-1]), select(s, np.array([-1])), math.inf).tolist() == [True]
