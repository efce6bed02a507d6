"""Pass 2: decode only the image samples the grid selects and write frames in tick order.

Images are read in log order. A tick is written once every camera's sample for it is decoded;
samples that arrive before their tick (stamps out of log order, cameras with different
latencies) wait in a small reorder buffer, and a decoded sample is freed after the last tick
that uses it, so memory stays bounded by the reordering, never by the recording's length.
Decoding runs on a few threads (OpenCV releases the GIL) a bounded number of samples ahead.

A selected image that cannot be decoded (:class:`~frtc_data.convert.images.FrameDataError`:
an empty message, a torn JPEG) is a dropped frame: it is recorded in ``TopicScan.bad``, the
episodes from the current one on are picked again without it (:func:`plan.repick`, so its
ticks take the camera's latest decodable frame before it and may turn stale) and ``on_stale``
is applied to them again. The ticks written before are unchanged (none of them took it).
The replacement is usually at hand (the frame written last, or one of the last
``MAX_HELD_MESSAGES`` messages no tick took); otherwise the recording is read again from the
start, decoding only what the ticks from the current one on need.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from frtc_data.convert.frames import (
    feature_refs,
    is_image_feature,
    nonfinite_counts,
    numeric_columns,
)
from frtc_data.convert.heap import frozen_heap
from frtc_data.convert.images import FrameDataError, decode_message
from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.plan import EpisodePlan, InputPlan, repick, stale_verdict
from frtc_data.convert.scan import Scan, SourceRef, bad_reason
from frtc_data.convert.sink import DatasetSink
from frtc_data.errors import RecordingError
from frtc_data.readers.base import Recording

MAX_IN_FLIGHT = 8
"""Decodes allowed to run ahead of the tick being written (one decode thread each: on a
busy machine more runnable decode threads keep the video encoders fed)."""

MAX_HELD_MESSAGES = 16
"""Per camera topic, how many messages that no tick took, read after the frame written
last, are kept undecoded, so the frame just before an undecodable one (a camera faster than
``fps``) is at hand without reading the recording again."""


@dataclass
class _Camera:
    """One image source to fill: its feature, topic and per-tick sample index."""

    feature: str
    ref: SourceRef
    topic: str  # the recording's topic name
    needs: np.ndarray  # intp [T] sample index per written tick (all kept episodes, in order)
    last_use: dict[int, int]  # sample index -> last tick that uses it
    shown: tuple[int, np.ndarray] | None = None  # the sample written last, and its image

    def plan(self, kept: list[EpisodePlan]) -> None:
        """Take ``needs`` and ``last_use`` from the episodes' picks."""
        parts = [e.picks[self.ref][e.pad[0] : e.pad[0] + e.frames] for e in kept]
        self.needs = np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)
        self.last_use = {}
        for tick, sample in enumerate(self.needs.tolist()):
            self.last_use[sample] = tick


def write_input(
    rec: Recording,
    scan: Scan,
    plan: InputPlan,
    mapping: MappingSpec,
    sink: DatasetSink,
    progress: Callable[[int], object] | None = None,
    *,
    where: str = "",
) -> dict[str, int]:
    """Write every kept episode of one input into ``sink`` (one LeRobot episode each).

    Returns ``{"decoded_images", "max_buffered_images"}``: image samples decoded, and the most
    decoded samples held at once (the reorder buffer's high-water mark). Undecodable images
    update ``scan`` and ``plan`` (see the module docstring); ``where`` names the input in
    ``on_stale`` errors (default: the recording's path).
    """
    with frozen_heap():
        return _write_input(rec, scan, plan, mapping, sink, progress, where or str(rec.path))


def _write_input(
    rec: Recording,
    scan: Scan,
    plan: InputPlan,
    mapping: MappingSpec,
    sink: DatasetSink,
    progress: Callable[[int], object] | None,
    where: str,
) -> dict[str, int]:
    kept = [e for e in plan.episodes if not e.dropped]
    columns = [numeric_columns(e, mapping, scan) for e in kept]
    for episode, cols in zip(kept, columns, strict=True):
        episode.nonfinite = nonfinite_counts(cols)
    cameras = _cameras(kept, mapping, scan)
    ends = np.cumsum([e.frames for e in kept])
    total = int(ends[-1]) if kept else 0
    writer = _TickWriter(sink, kept, columns, ends, progress)
    if not cameras:
        for _ in range(total):
            writer.write({})
        return {"decoded_images": 0, "max_buffered_images": 0}
    return _Images(rec, scan, mapping, cameras, writer, total, where).run()


class _TickWriter:
    """Adds frames in global tick order, closing each episode at its last tick (an episode
    that ``on_stale: drop_episode`` dropped meanwhile is discarded instead of saved)."""

    def __init__(
        self,
        sink: DatasetSink,
        episodes: list[EpisodePlan],
        columns: list[dict[str, np.ndarray]],
        ends: np.ndarray,
        progress: Callable[[int], object] | None,
    ) -> None:
        self.sink, self.episodes, self.columns, self.ends = sink, episodes, columns, ends
        self.progress = progress
        self.tick = 0  # global tick index of the next frame
        self.episode = 0
        self.offset = 0  # first global tick of the current episode

    def write(self, images: dict[str, np.ndarray]) -> None:
        """Write the next tick's frame (numeric values come from the pass-1 columns)."""
        f = self.tick - self.offset
        frame = {key: col[f] for key, col in self.columns[self.episode].items()}
        frame.update(images)
        self.sink.add_frame(frame, self.episodes[self.episode].task)
        self.tick += 1
        if self.progress is not None:
            self.progress(1)
        if self.tick == self.ends[self.episode]:
            if self.episodes[self.episode].dropped:
                self.sink.discard_episode()
            else:
                self.sink.save_episode()
            self.offset = self.tick
            self.episode += 1


def _cameras(kept: list[EpisodePlan], mapping: MappingSpec, scan: Scan) -> list[_Camera]:
    cams = []
    for feat in mapping.features:
        if not is_image_feature(feat, scan):
            continue
        ref = feature_refs(feat)[0]
        cam = _Camera(feat.key, ref, scan.topics[ref.source.stream].name, np.zeros(0), {})
        cam.plan(kept)
        cams.append(cam)
    return cams


class _ReadAgainError(Exception):
    """A replacement for an undecodable frame was read and let go already."""


def _done(image: np.ndarray) -> Future[np.ndarray]:
    future: Future[np.ndarray] = Future()
    future.set_result(image)
    return future


class _Images:
    """Pass 2's image stream: read, decode ahead, write ticks, replace undecodable frames."""

    def __init__(
        self,
        rec: Recording,
        scan: Scan,
        mapping: MappingSpec,
        cameras: list[_Camera],
        writer: _TickWriter,
        total: int,
        where: str,
    ) -> None:
        self.rec, self.scan, self.mapping, self.where = rec, scan, mapping, where
        self.cameras, self.writer, self.total = cameras, writer, total
        self.by_topic: dict[str, list[_Camera]] = {}
        for cam in cameras:
            self.by_topic.setdefault(cam.topic, []).append(cam)
        self.buffer: dict[tuple[str, int], Future[np.ndarray]] = {}
        self.counters = dict.fromkeys(self.by_topic, 0)
        self.held: dict[str, dict[int, Any]] = {t: {} for t in self.by_topic}  # untaken
        self.decoded = self.high = 0
        self.pool: ThreadPoolExecutor | None = None

    def run(self) -> dict[str, int]:
        """Write every tick; returns pass 2's counters."""
        with ThreadPoolExecutor(max_workers=MAX_IN_FLIGHT) as pool:
            self.pool = pool
            while True:
                try:
                    self._read()
                    break
                except _ReadAgainError:
                    continue
        if self.writer.tick < self.total:
            raise RecordingError(
                f"{self.rec.path}: the second pass found fewer image messages than the first "
                f"({self.writer.tick} of {self.total} frames written); the recording changed "
                "or is damaged"
            )
        return {"decoded_images": self.decoded, "max_buffered_images": self.high}

    def _read(self) -> None:
        """One read of the recording from its start, for the ticks from ``writer.tick`` on."""
        self.buffer = {}
        self.counters = dict.fromkeys(self.by_topic, 0)
        self.held = {t: {} for t in self.by_topic}
        for cam in self.cameras:  # the frame written last may be a replacement again
            if cam.shown is not None and cam.last_use.get(cam.shown[0], -1) >= self.writer.tick:
                self.buffer[(cam.feature, cam.shown[0])] = _done(cam.shown[1])
        if self.writer.tick == self.total:
            return
        messages = self.rec.messages(list(self.by_topic))
        try:
            for msg in messages:
                self._submit(msg)
                self.high = max(self.high, len(self.buffer))
                self._drain(final=False)
                if self.writer.tick == self.total:
                    break
            self._drain(final=True)
        finally:
            close = getattr(messages, "close", None)  # a generator left mid-way: its file
            if close is not None:
                close()

    def _submit(self, msg: Any) -> None:
        sample = self.counters[msg.topic]
        self.counters[msg.topic] += 1
        taken = False
        for cam in self.by_topic[msg.topic]:
            key = (cam.feature, sample)
            if cam.last_use.get(sample, -1) >= self.writer.tick:
                taken = True
                if key not in self.buffer:
                    self._decode(cam, msg, sample)
        if not taken:
            self._hold(msg, sample)

    def _hold(self, msg: Any, sample: int) -> None:
        """Keep an untaken message read after the camera's frame written last (at most
        ``MAX_HELD_MESSAGES``; earlier ones cannot replace a later frame)."""
        held = self.held[msg.topic]
        shown = [c.shown[0] if c.shown else -1 for c in self.by_topic[msg.topic]]
        while held and next(iter(held)) < min(shown):
            del held[next(iter(held))]
        if len(held) < MAX_HELD_MESSAGES:
            held[sample] = msg

    def _decode(self, cam: _Camera, msg: Any, sample: int) -> None:
        assert self.pool is not None
        resize = cam.ref.source.resize
        self.buffer[(cam.feature, sample)] = self.pool.submit(
            decode_message, msg, index=sample, resize=resize
        )
        self.decoded += 1

    def _drain(self, *, final: bool) -> None:
        """Write every tick whose images are decoded (or, past the in-flight limit, being
        decoded)."""
        writer, buffer = self.writer, self.buffer
        while writer.tick < self.total:
            tick = writer.tick
            keys = [(cam.feature, int(cam.needs[tick])) for cam in self.cameras]
            if any(k not in buffer for k in keys):
                return
            busy = sum(1 for f in buffer.values() if not f.done())
            if (
                not final
                and busy
                and busy <= MAX_IN_FLIGHT
                and not all(buffer[k].done() for k in keys)
            ):
                return
            images: dict[str, np.ndarray] = {}
            for cam, key in zip(self.cameras, keys, strict=True):
                try:
                    images[cam.feature] = buffer[key].result()
                except FrameDataError as err:
                    self._undecodable(cam, key[1], err)
                    break
            else:
                writer.write(images)
                for cam, (feature, sample) in zip(self.cameras, keys, strict=True):
                    cam.shown = (sample, images[feature])
                    if cam.last_use[sample] == tick:
                        del buffer[(feature, sample)]

    def _undecodable(self, cam: _Camera, sample: int, err: FrameDataError) -> None:
        """Drop ``sample`` of ``cam``'s topic and pick the episodes from the current one on
        again; raises :class:`_ReadAgainError` when a replacement must be read again."""
        topic = self.scan.topics[cam.ref.source.stream]
        topic.bad[sample] = bad_reason(err)
        later = self.writer.episodes[self.writer.episode :]
        for episode in later:
            repick(episode, self.scan, self.mapping)
            if not episode.dropped:
                stale_verdict(episode, self.mapping, self.where, self.scan)
        for other in self.cameras:
            other.plan(self.writer.episodes)
        tick = self.writer.tick
        for key in [k for k in self.buffer if self._unneeded(k, tick)]:
            del self.buffer[key]
        for other in self.by_topic[cam.topic]:
            need = int(other.needs[tick])
            if (other.feature, need) in self.buffer:
                continue
            if other.shown is not None and other.shown[0] == need:
                self.buffer[(other.feature, need)] = _done(other.shown[1])
            elif need in self.held[other.topic]:
                self._decode(other, self.held[other.topic][need], need)
            elif need < self.counters[other.topic]:
                raise _ReadAgainError

    def _unneeded(self, key: tuple[str, int], tick: int) -> bool:
        cam = next(c for c in self.cameras if c.feature == key[0])
        return cam.last_use.get(key[1], -1) < tick
