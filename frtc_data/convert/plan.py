"""From pass-1 times to episodes: ticks, the sample each source takes per tick, staleness.

Episodes: one per input, or, with ``episodes: {split_on: TOPIC}``, one per marker message
(each marker starts an episode that runs until the next marker or the end of the recording;
the part before the first marker is not converted and its messages are counted as unused).
A marker topic published all along (most of its episodes shorter than
:data:`MIN_MARKER_EPISODE_S`) is refused: see :func:`check_markers`.
Derived features (``{from: F, shift: k}``) take ``F`` at tick ``f + k``; an episode loses the
``|k|`` ticks at its end (``k > 0``) or start (``k < 0``) that have no such tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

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
from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.scan import Scan, SourceRef, TopicScan, source_refs
from frtc_data.errors import FrtcUserError, MappingError


@dataclass
class EpisodePlan:
    """One episode of one input: ticks and, per source, the chosen sample of every tick."""

    position: int  # episode number within its input
    task: str
    ticks: np.ndarray  # int64 [F] tick times (ns, the grid's clock)
    picks: dict[SourceRef, np.ndarray]  # intp [lo + F + hi]: log-order message index per grid tick
    stale: dict[SourceRef, int]  # stale ticks per source
    stale_any: int = 0  # ticks stale in at least one source
    dropped: str = ""  # why the episode is not written ("" = written)
    window: tuple[int, int] = (0, 0)  # [start, end) of the episode's segment (ns)
    after_gap_ns: int = 0  # the silence this episode follows, when a gap split the input
    segment: int = 0  # the input's segment (one per split_on marker) it belongs to
    pad: tuple[int, int] = (0, 0)  # picks cover lo ticks before and hi after the frames
    grid: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # int64 [lo + F + hi]
    nonfinite: dict[str, int] = field(default_factory=dict)  # NaN/inf values per feature (pass 2)

    @property
    def frames(self) -> int:
        """Number of ticks (frames)."""
        return int(self.ticks.size)

    @property
    def span_s(self) -> float:
        """First to last tick in seconds (the dataset's duration is ``frames / fps``)."""
        return float((self.ticks[-1] - self.ticks[0]) / NS) if self.ticks.size else 0.0


@dataclass
class InputPlan:
    """All episodes of one input."""

    episodes: list[EpisodePlan] = field(default_factory=list)
    t_start: int = 0
    t_end: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  # silences split at (ns)


MAX_UPSAMPLING = 4
"""``fps`` may be at most this many times the fastest mapped (non-latched) stream's rate."""


def stream_rates(scan: Scan, mapping: MappingSpec) -> dict[str, float]:
    """Measured rate (Hz) of every mapped non-latched topic with two or more distinct stamps.

    A topic's rate is ``(messages - 1) / (last - first stamp)`` on the grid's clock (the rate
    ``frtc-data inspect`` shows) or, where higher, one over its median interval between
    distinct stamps, so a pause in the recording does not lower it. Latched topics and the
    episode marker do not count.
    """
    rates: dict[str, float] = {}
    for ref in source_refs(mapping):
        topic = ref.source.stream
        times = scan.topics[topic].times
        if ref.source.latched or times is None or topic in rates:
            continue
        gaps = np.diff(times.sorted)
        gaps = gaps[gaps > 0]
        if gaps.size:
            mean = (times.count - 1) * NS / (times.last - times.first)
            rates[topic] = max(mean, NS / float(np.median(gaps)))
    return rates


def check_fps(scan: Scan, mapping: MappingSpec, where: str) -> None:
    """Refuse an ``fps`` above ``MAX_UPSAMPLING`` times the fastest mapped stream's rate.

    Such a grid holds each sample for many identical frames (``fps: 100000`` on a 16 s
    recording is 1.6 million frames from about 1,400 messages); 30 fps from 15 Hz cameras and
    100 Hz joints is fine, since only the fastest stream is compared.
    """
    rates = stream_rates(scan, mapping)
    if not rates:
        return
    limit = max(1, math.floor(MAX_UPSAMPLING * max(rates.values())))
    if mapping.fps <= limit:
        return
    listed = ", ".join(
        f"{topic} {rate:.1f} Hz" for topic, rate in sorted(rates.items(), key=lambda i: -i[1])
    )
    raise MappingError(
        f"{where}: fps {mapping.fps} is far above every mapped stream's rate ({listed}): "
        f"set fps to at most {limit} ({MAX_UPSAMPLING}x the fastest stream), or map a faster "
        "stream"
    )


MIN_MARKER_EPISODE_S = 1.0
"""A ``split_on`` marker is refused when more than half of its episodes (and at least
``MIN_MARKERS`` of them) would be shorter than this many seconds: a topic published all along,
not once per episode start."""

MIN_MARKERS = 5
"""Fewer markers are never refused (a double press of a start button is not a stream)."""


def check_markers(scan: Scan, mapping: MappingSpec, t_start: int, t_end: int, where: str) -> None:
    """Refuse a ``split_on`` topic that is published continuously (a ``sensor_msgs/Joy`` at
    20 Hz, a ``std_msgs/Bool`` "recording" flag at 10 Hz): each of its messages would start an
    episode of a frame or two, not one per take. Its values are not read, so the takes cannot
    be recovered from it; the error says what to map instead."""
    if mapping.episodes is None:
        return
    windows = np.array([(a, b) for a, b, _ in _segments(scan, mapping, t_start, t_end)])
    if len(windows) < MIN_MARKERS:
        return
    lengths = np.minimum(windows[:, 1], t_end + 1) - np.maximum(windows[:, 0], t_start)
    short = int((lengths < MIN_MARKER_EPISODE_S * NS).sum())
    if 2 * short <= len(windows):
        return
    topic = mapping.episodes.split_on
    marker = scan.topics[topic]
    times = marker.times
    assert times is not None
    span = (times.last - times.first) / NS
    rate = (
        f"at {(times.count - 1) / span:.1f} Hz" if span > 0 else f"all at {times.first / NS:.3f} s"
    )
    a, b = windows[np.argsort(lengths)[len(lengths) // 2]]
    frames = tick_times(max(int(a), t_start), min(int(b), t_end + 1) - 1, mapping.fps).size
    key, field = _MARKER_FEATURES.get(marker.msgtype.split("/")[-1], ("next.success", "data"))
    raise MappingError(
        f"{where}: episodes.split_on {topic} ({marker.msgtype}) has {times.count} messages "
        f"{rate}, so {short} of its {len(windows)} episodes would be shorter than "
        f"{MIN_MARKER_EPISODE_S:g} s (typically {frames} frame(s) at fps {mapping.fps}): a "
        "marker starts an episode at each message and its value is not read, so it must be "
        "published once per episode start, not all along; map the topic as a feature instead "
        f"(e.g. `{key}: {{topic: {topic}, field: {field}}}`) and split the dataset afterwards, "
        "drop episodes: to convert each INPUT as one episode, or record a marker at each start"
    )


_MARKER_FEATURES = {"Joy": ("teleop.buttons", "buttons")}
"""Message type name -> (feature, field) the marker refusal suggests (else next.success, data)."""


def plan_input(scan: Scan, mapping: MappingSpec, where: str) -> InputPlan:
    """Cut ``scan``'s recording into episodes on the ``mapping.fps`` grid."""
    check_fps(scan, mapping, where)
    refs = source_refs(mapping)
    topics = dict.fromkeys(r.source.stream for r in refs if not r.source.latched)
    bounding = [scan.topics[t] for t in topics]
    streams = [t.times for t in bounding if t.times is not None]
    if not streams:
        raise FrtcUserError(f"{where}: every source is latched; at least one must bound the grid")
    check_spans(bounding, where)
    check_jumps(_publishers(scan, refs), where)
    t_start, t_end = bounds(streams)
    if t_end < t_start:
        raise no_overlap_error(bounding, where)
    for ref in refs:  # a merged topic: each selected joint bounds the grid as a stream
        merged = scan.values[ref].merged if ref in scan.values else None
        if merged is not None and not ref.source.latched:
            first, last = merged.bounds()
            if last < first:
                raise merged.overlap_error(
                    ref.source.stream, where, scan.topics[ref.source.stream].clock
                )
            t_start, t_end = max(t_start, first), min(t_end, last)
    if t_end < t_start:
        raise no_overlap_error(bounding, where)
    check_markers(scan, mapping, t_start, t_end, where)
    pieces, gaps = split_at_gaps(streams, t_start, t_end, mapping.max_gap_ns)
    plan = InputPlan(t_start=t_start, t_end=t_end, gaps=gaps)
    for segment, (start, stop, task) in enumerate(_segments(scan, mapping, t_start, t_end)):
        parts = [(max(start, lo), min(stop - 1, hi), lo, gap) for lo, hi, gap in pieces]
        for first, last, lo, gap in [p for p in parts if p[1] >= p[0]] or parts[:1]:
            grid = tick_times(first, last, mapping.fps)
            episode = _pick(scan, mapping, refs, grid, len(plan.episodes), task)
            episode.window = (start, stop) if len(pieces) == 1 else (first, last + 1)
            episode.segment = segment
            episode.after_gap_ns = gap if first == lo else 0
            plan.episodes.append(episode)
    return plan


def _publishers(scan: Scan, refs: list[SourceRef]) -> list[TopicScan]:
    """The streams of ``refs``' topics, without repeats: a topic merged from several
    publishers' joint sets as one stream per set (whose times are checked on their own)."""
    out: dict[str, list[TopicScan]] = {}
    for ref in refs:
        topic = ref.source.stream
        value = scan.values.get(ref)
        if value is not None and value.streams:
            out[topic] = [*(s for s in out.get(topic, []) if s is not scan.topics[topic])]
            out[topic] += [s for s in value.streams if s not in out[topic]]
        elif topic not in out:
            out[topic] = [scan.topics[topic]]
    return [s for streams in out.values() for s in streams]


def split_at_gaps(
    streams: list[StreamTimes], t_start: int, t_end: int, max_gap_ns: float
) -> tuple[list[tuple[int, int, int]], list[tuple[int, int]]]:
    """Cut ``[t_start, t_end]`` where every stream is silent for longer than ``max_gap_ns``.

    A recording that was paused, or whose clock stepped ahead, has such a silence in all its
    streams at once; on the grid every tick in it would hold the last samples from before.
    Returns the pieces ``[(first, last, gap_before_ns)]`` (inclusive, each bounded like the
    whole input: from the latest first sample after a silence to the earliest last sample
    before the next) and the silences ``[(from_ns, to_ns)]``.
    """
    if not np.isfinite(max_gap_ns):
        return [(t_start, t_end, 0)], []
    every = np.unique(np.concatenate([s.sorted for s in streams]))
    every = every[(every >= t_start) & (every <= t_end)]
    holes = np.flatnonzero(np.diff(every) > max_gap_ns)
    if holes.size == 0:
        return [(t_start, t_end, 0)], []
    gaps = [(int(every[i]), int(every[i + 1])) for i in holes]
    pieces: list[tuple[int, int, int]] = []
    first, gap = t_start, 0
    for before, after in gaps:  # every stream is silent from just after `before` to `after`
        last = min(int(s.sorted[np.searchsorted(s.sorted, before, "right") - 1]) for s in streams)
        pieces.append((first, last, gap))
        first = max(int(s.sorted[np.searchsorted(s.sorted, after, "left")]) for s in streams)
        gap = after - before
    pieces.append((first, t_end, gap))
    return pieces, gaps


def check_spans(streams: list[TopicScan], where: str) -> None:
    """Refuse a stream whose samples all sit at one time while another stream spans longer.

    The grid runs from the latest first sample to the earliest last one, so such a stream
    (a topic published once but not marked ``latched``) would make every episode one frame.
    """
    timed = [s for s in streams if s.times is not None]
    if all(s.times.first == s.times.last for s in timed if s.times is not None):
        return  # a recording this short everywhere: one frame is all there is
    for scan in timed:
        times = scan.times
        if times is not None and times.first == times.last:
            lost = f" ({scan.first_good} before it cannot be decoded)" if scan.first_good else ""
            raise MappingError(
                f"{where}: {scan.name} has {times.count} message(s){lost}, all at "
                f"{times.first / NS:.3f} s ({scan.clock} clock), so every episode would be one "
                "frame: mark its source `latched: true` if it is published once (a "
                "calibration, an initial state), or map a topic that runs through the recording"
            )


def check_jumps(streams: list[TopicScan], where: str) -> None:
    """Refuse a stream on the header clock whose capture stamps jump back, and one whose
    time goes back in the order it was written (see
    :data:`~frtc_data.convert.scan.MAX_BACKWARD_JUMP_NS`)."""
    for stream in streams:
        jump = stream.backward_jump() if stream.clock == "header" else None
        if jump is None:
            continue
        index, log_ns, back = jump
        sec, nsec = divmod(log_ns, NS)
        raise FrtcUserError(
            f"{where}: the header stamps of {stream.name} jump back {back / NS:.3f} s at its "
            f"message {index} (log time {sec}.{nsec:09d} s), a simulator reset or a clock "
            "step: on the header clock the samples from before and after it would interleave; "
            "convert with clock: log, or split the recording at that time"
        )
    for stream in streams:
        reset = stream.reset_in_file()
        if reset is None:
            continue
        index, log_ns, back = reset
        sec, nsec = divmod(log_ns, NS)
        raise FrtcUserError(
            f"{where}: the {'header stamps' if stream.clock == 'header' else 'log times'} of "
            f"{stream.name} go back {back / NS:.3f} s "
            f"where its message at log time {sec}.{nsec:09d} s was written, and run on over "
            "times already recorded: the recorder's clock was reset mid-recording (a "
            "simulator reset under use_sim_time), so the samples from before and after the "
            "reset interleave on the header and the log clock alike; split the recording "
            "at the reset into two recordings, or record on wall-clock time"
        )


def no_overlap_error(streams: list[TopicScan], where: str) -> FrtcUserError:
    """The error for streams that miss each other: which starts latest, which ends earliest,
    on which clock, and why a stream left the header clock (its ``clock_note``)."""
    timed = [(s, s.times) for s in streams if s.times is not None]
    late, late_times = max(timed, key=lambda pair: pair[1].first)
    early, early_times = min(timed, key=lambda pair: pair[1].last)
    notes = "".join(f"; {s.name}: {s.clock_note}" for s in (late, early) if s.clock_note)
    hint = "check clock: header vs log"
    if late.clock != early.clock:
        hint += " (header stamps that are not wall-clock time, e.g. sim time, never meet log time)"
    return FrtcUserError(
        f"{where}: the mapped streams do not overlap in time: {late.name} starts at "
        f"{late_times.first / NS:.3f} s ({late.clock} clock), after {early.name} ends at "
        f"{early_times.last / NS:.3f} s ({early.clock} clock){notes}; {hint}"
    )


def _segments(
    scan: Scan, mapping: MappingSpec, t_start: int, t_end: int
) -> list[tuple[int, int, str]]:
    """``[(start, stop, task)]`` windows in the grid's clock."""
    if mapping.episodes is None:
        return [(t_start, t_end + 1, mapping.task)]
    marker = scan.topics[mapping.episodes.split_on]
    assert marker.times is not None
    order = marker.times.order
    starts = marker.times.stamps[order].tolist()
    texts = [marker.texts[i] if marker.texts else "" for i in order]
    stops = [*starts[1:], max(t_end + 1, starts[-1] + 1)]
    return [(a, b, text or mapping.task) for a, b, text in zip(starts, stops, texts, strict=True)]


def shift_pad(mapping: MappingSpec) -> tuple[int, int]:
    """Grid ticks kept before / after an episode's frames so every derived feature has its tick."""
    shifts = [f.derived.shift for f in mapping.features if f.derived is not None]
    return max([0, *(-s for s in shifts)]), max([0, *shifts])


def _pick(
    scan: Scan,
    mapping: MappingSpec,
    refs: list[SourceRef],
    grid: np.ndarray,
    position: int,
    task: str,
) -> EpisodePlan:
    """Choose samples on ``grid`` (int64 ``[G]``); frames are ``grid[lo : G - hi]``."""
    lo, hi = shift_pad(mapping)
    short = ""
    if grid.size <= lo + hi:
        if grid.size:
            short = (
                f"its {grid.size} ticks leave no frame once the derived features' shifts "
                f"({lo} before, {hi} after) are taken off"
            )
        grid = grid[:0]
        lo = hi = 0
    frames = slice(lo, grid.size - hi)
    picks: dict[SourceRef, np.ndarray] = {}
    stale: dict[SourceRef, int] = {}
    any_stale = np.zeros(grid[frames].shape, dtype=bool)
    for ref in refs:
        topic = scan.topics[ref.source.stream]
        times = topic.selectable() if topic.image else topic.times
        assert times is not None
        idx = (select_latched if ref.source.latched else select)(times, grid)
        merged = scan.values[ref].merged if ref in scan.values else None
        if merged is None:
            mask = stale_mask(times, grid, idx, mapping.max_age_ns(ref.source))[frames]
            idx[idx < 0] = times.order[0]  # before every decodable frame: the first, stale
        else:  # each joint's own sample: the tick is as stale as the oldest
            idx = merged.fill(idx) if ref.source.latched else idx
            mask = merged.stale(grid, idx, mapping.max_age_ns(ref.source))[frames]
        picks[ref] = idx
        stale[ref] = int(mask.sum())
        any_stale |= mask
    return EpisodePlan(
        position,
        task,
        grid[frames],
        picks,
        stale,
        int(any_stale.sum()),
        short,
        pad=(lo, hi),
        grid=grid,
    )


def repick(episode: EpisodePlan, scan: Scan, mapping: MappingSpec) -> None:
    """Choose ``episode``'s samples again on its grid (after pass 2 found image messages
    that cannot be decoded: ``TopicScan.bad``), updating its picks and stale counts."""
    fresh = _pick(scan, mapping, source_refs(mapping), episode.grid, episode.position, episode.task)
    episode.picks, episode.stale, episode.stale_any = fresh.picks, fresh.stale, fresh.stale_any


def apply_stale_policy(plan: InputPlan, mapping: MappingSpec, where: str) -> None:
    """``drop_episode`` marks episodes with stale ticks dropped; ``error`` raises on the first."""
    for episode in plan.episodes:
        if episode.frames == 0:
            episode.dropped = episode.dropped or "no ticks (the episode is shorter than one frame)"
            continue
        stale_verdict(episode, mapping, where)


def stale_verdict(
    episode: EpisodePlan, mapping: MappingSpec, where: str, scan: Scan | None = None
) -> None:
    """``on_stale`` for one episode: ``drop_episode`` marks it dropped when it has stale
    ticks, ``error`` raises. With ``scan``, a stream whose undecodable frames (pass 2) made
    the ticks stale is named with its first such frame."""
    if episode.stale_any == 0 or mapping.on_stale == "hold":
        return
    worst = max(episode.stale, key=lambda r: episode.stale[r])
    detail = f"{episode.stale[worst]} stale ticks in {worst.label}"
    topic = scan.topics[worst.source.stream] if scan is not None else None
    if topic is not None and topic.bad:
        detail += f", which has {topic.bad_note()}"
    if mapping.on_stale == "error":
        age = mapping.max_age_ns(worst.source) / 1e9
        raise FrtcUserError(
            f"{where}: episode {episode.position}: {detail} (newest sample older than "
            f"max_age {age if math.isfinite(age) else 'inf'} s); raise max_age or use "
            "on_stale: hold / drop_episode"
        )
    episode.dropped = f"on_stale: drop_episode ({detail})"
