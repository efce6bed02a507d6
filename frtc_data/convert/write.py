"""Pass 2: decode only the image samples the grid selects and write frames in tick order.

Images are read in log order. A tick is written once every camera's sample for it is decoded;
samples that arrive before their tick (stamps out of log order, cameras with different
latencies) wait in a small reorder buffer, and a decoded sample is freed after the last tick
that uses it, so memory stays bounded by the reordering, never by the recording's length.
Decoding runs on a few threads (OpenCV releases the GIL) a bounded number of samples ahead.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from frtc_data.convert.frames import (
    feature_refs,
    is_image_feature,
    nonfinite_counts,
    numeric_columns,
)
from frtc_data.convert.heap import frozen_heap
from frtc_data.convert.images import decode_message
from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.plan import EpisodePlan, InputPlan
from frtc_data.convert.scan import Scan, SourceRef
from frtc_data.convert.sink import DatasetSink
from frtc_data.errors import RecordingError
from frtc_data.readers.base import Recording

MAX_IN_FLIGHT = 8
"""Decodes allowed to run ahead of the tick being written (one decode thread each: on a
busy machine more runnable decode threads keep the video encoders fed)."""


@dataclass
class _Camera:
    """One image source to fill: its feature, topic and per-tick sample index."""

    feature: str
    ref: SourceRef
    topic: str  # the recording's topic name
    needs: np.ndarray  # intp [T] sample index per written tick (all kept episodes, in order)
    last_use: dict[int, int]  # sample index -> last tick that uses it


def write_input(
    rec: Recording,
    scan: Scan,
    plan: InputPlan,
    mapping: MappingSpec,
    sink: DatasetSink,
    progress: Callable[[int], object] | None = None,
) -> dict[str, int]:
    """Write every kept episode of one input into ``sink`` (one LeRobot episode each).

    Returns ``{"decoded_images", "max_buffered_images"}``: image samples decoded, and the most
    decoded samples held at once (the reorder buffer's high-water mark).
    """
    with frozen_heap():
        return _write_input(rec, scan, plan, mapping, sink, progress)


def _write_input(
    rec: Recording,
    scan: Scan,
    plan: InputPlan,
    mapping: MappingSpec,
    sink: DatasetSink,
    progress: Callable[[int], object] | None,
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
    return _stream_images(rec, cameras, writer, total)


class _TickWriter:
    """Adds frames in global tick order, closing each episode at its last tick."""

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
            self.sink.save_episode()
            self.offset = self.tick
            self.episode += 1


def _cameras(kept: list[EpisodePlan], mapping: MappingSpec, scan: Scan) -> list[_Camera]:
    cams = []
    for feat in mapping.features:
        if not is_image_feature(feat, scan):
            continue
        ref = feature_refs(feat)[0]
        parts = [e.picks[ref][e.pad[0] : e.pad[0] + e.frames] for e in kept]
        needs = np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)
        last_use: dict[int, int] = {}
        for tick, sample in enumerate(needs.tolist()):
            last_use[sample] = tick
        cams.append(_Camera(feat.key, ref, scan.topics[ref.source.topic].name, needs, last_use))
    return cams


def _stream_images(
    rec: Recording, cameras: list[_Camera], writer: _TickWriter, total: int
) -> dict[str, int]:
    by_topic: dict[str, list[_Camera]] = {}
    for cam in cameras:
        by_topic.setdefault(cam.topic, []).append(cam)
    counters = dict.fromkeys(by_topic, 0)
    buffer: dict[tuple[str, int], Future[np.ndarray]] = {}
    decoded = high = 0
    with ThreadPoolExecutor(max_workers=MAX_IN_FLIGHT) as pool:
        for msg in rec.messages(list(by_topic)):
            sample = counters[msg.topic]
            counters[msg.topic] += 1
            for cam in by_topic[msg.topic]:
                if sample in cam.last_use:
                    resize = cam.ref.source.resize
                    buffer[(cam.feature, sample)] = pool.submit(
                        decode_message, msg, index=sample, resize=resize
                    )
                    decoded += 1
            high = max(high, len(buffer))
            _drain(writer, cameras, buffer, total, final=False)
            if writer.tick == total:
                break
        _drain(writer, cameras, buffer, total, final=True)
    if writer.tick < total:
        raise RecordingError(
            f"{rec.path}: the second pass found fewer image messages than the first "
            f"({writer.tick} of {total} frames written); the recording changed or is damaged"
        )
    return {"decoded_images": decoded, "max_buffered_images": high}


def _drain(
    writer: _TickWriter,
    cameras: list[_Camera],
    buffer: dict[tuple[str, int], Future[np.ndarray]],
    total: int,
    *,
    final: bool,
) -> None:
    """Write every tick whose images are decoded (or, past the in-flight limit, being decoded)."""
    while writer.tick < total:
        tick = writer.tick
        keys = [(cam.feature, int(cam.needs[tick])) for cam in cameras]
        if any(k not in buffer for k in keys):
            return
        busy = sum(1 for f in buffer.values() if not f.done())
        if not final and busy and busy <= MAX_IN_FLIGHT and not all(buffer[k].done() for k in keys):
            return
        images = {cam.feature: buffer[k].result() for cam, k in zip(cameras, keys, strict=True)}
        writer.write(images)
        for cam, (feature, sample) in zip(cameras, keys, strict=True):
            if cam.last_use[sample] == tick:
                del buffer[(feature, sample)]
