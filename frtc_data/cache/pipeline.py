"""Decode-ahead and write-behind: threads decode batches and store latents while the encoder runs.

Batches never span two episodes, so the batches of an episode are the same whatever the
run's sharding or resume point (and so are the latents computed from them). Buffers are
reused from a small pool; on CUDA they are pinned so the host-to-device copy is one
asynchronous transfer per batch.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from frtc_data.cache.format import EpisodeSpan
from frtc_data.cache.source import SourceEpisode
from frtc_data.cache.store import CacheStore
from frtc_data.video import VideoDecoders


@dataclass
class FrameBatch:
    """``count`` frames of one camera of one episode, for cache rows ``[row, row + count)``."""

    episode: SourceEpisode
    camera: str
    row: int  # first cache row
    count: int
    buffer: torch.Tensor  # uint8 [capacity, H, W, 3]; rows [:count] are valid
    episode_done: bool  # the last batch of the episode (all cameras)

    @property
    def frames(self) -> torch.Tensor:
        """uint8 ``[count, H, W, 3]``."""
        return self.buffer[: self.count]


class BufferPool:
    """Reusable uint8 frame buffers, keyed by shape (pinned when ``pin``)."""

    def __init__(self, pin: bool) -> None:
        self.pin = pin
        self._free: dict[tuple[int, ...], list[torch.Tensor]] = {}
        self._lock = threading.Lock()

    def take(self, shape: tuple[int, ...]) -> torch.Tensor:
        """A buffer of ``shape`` (contents undefined)."""
        with self._lock:
            free = self._free.get(shape)
            if free:
                return free.pop()
        return torch.empty(shape, dtype=torch.uint8, pin_memory=self.pin)

    def give(self, buffer: torch.Tensor) -> None:
        """Return ``buffer`` once nothing reads it any more."""
        with self._lock:
            self._free.setdefault(tuple(buffer.shape), []).append(buffer)


@contextmanager
def core_budget(device: torch.device, encoder_threads: int | None = None) -> Iterator[int]:
    """Split the cores between the encoder and the decode thread; yields the codec threads.

    A CPU encoder gets ``encoder_threads`` torch threads (default: one core fewer than it
    would use; ``torch.set_num_threads``, restored on exit) and the decoder one thread: on a
    core it would otherwise steal from an intra-op thread, stalling that thread's whole
    parallel region. A CUDA encoder leaves the cores to the decoder (FFmpeg's thread count).
    """
    if device.type != "cpu":
        yield 0
        return
    before = torch.get_num_threads()
    if encoder_threads is None:
        encoder_threads = max(1, min(before, len(os.sched_getaffinity(0)) - 1))
    torch.set_num_threads(encoder_threads)
    try:
        yield 1
    finally:
        torch.set_num_threads(before)


def episode_batches(
    episodes: list[SourceEpisode],
    cameras: list[str],
    rows: dict[int, int],
    fps: float,
    batch_size: int,
    pool: BufferPool,
    decode_threads: int = 1,
) -> Iterator[FrameBatch]:
    """Decode ``episodes`` in order, camera by camera, as batches of at most ``batch_size``.

    ``rows`` maps an episode index to its first cache row; ``decode_threads`` is the codec's
    thread count (:class:`~frtc_data.video.VideoFileDecoder`). Frames are copied once,
    from the decoder's rgb24 frame into the batch buffer, by numpy (a torch copy of a large
    frame would start intra-op threads on this thread too).
    """
    decoders = VideoDecoders(decode_threads)
    try:
        for episode in episodes:
            for cam_pos, camera in enumerate(cameras):
                span = episode.videos[camera]
                buffer: torch.Tensor | None = None
                rows_np: np.ndarray | None = None  # numpy view of ``buffer``
                filled, first = 0, 0
                frames = decoders.episode(camera, span.path, span.from_ts, episode.length, fps)
                for frame in frames:
                    if buffer is None or rows_np is None:
                        buffer = pool.take((batch_size, *frame.shape))
                        rows_np = buffer.numpy()
                    rows_np[filled] = frame
                    filled += 1
                    if filled == batch_size or first + filled == episode.length:
                        last = first + filled == episode.length and cam_pos == len(cameras) - 1
                        row = rows[episode.index] + first
                        yield FrameBatch(episode, camera, row, filled, buffer, last)
                        first, filled, buffer, rows_np = first + filled, 0, None, None
    finally:
        decoders.close()


_END = object()


class Prefetcher:
    """Runs an iterator of batches in a thread, ``depth`` batches ahead of the consumer."""

    def __init__(self, batches: Iterator[FrameBatch], depth: int = 4) -> None:
        self._queue: queue.Queue[object] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._batches = batches
        self._thread = threading.Thread(target=self._run, name="frtc-decode", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for batch in self._batches:
                while not self._stop.is_set():
                    try:
                        self._queue.put(batch, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
            self._put_final(_END)
        except BaseException as err:  # handed to the consumer, raised there
            self._put_final(err)

    def _put_final(self, item: object) -> None:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self) -> Iterator[FrameBatch]:
        while True:
            item = self._queue.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            assert isinstance(item, FrameBatch)
            yield item

    def close(self) -> None:
        """Stop the thread (also when the consumer failed midway)."""
        self._stop.set()
        self._thread.join(timeout=10)
        close = getattr(self._batches, "close", None)
        if close is not None and not self._thread.is_alive():
            close()


class BackgroundWriter:
    """Stores rows and completion markers in a thread, in the order they were submitted.

    ``CacheStore.write`` (``pwrite`` plus the rows' latent moments in numpy, which releases
    the GIL) then overlaps with the next encoder call. A marker is written only after every
    row submitted before it, so a killed run never marks an episode it did not store. An
    error in the thread (a full disk) is raised in the caller at its next call or
    :meth:`flush`.
    """

    def __init__(self, store: CacheStore, depth: int = 4) -> None:
        self._store = store
        self._queue: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="frtc-write", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            try:
                if job is None:
                    return
                if self._error is None:  # after a failure the rest is skipped
                    job()
            except BaseException as err:  # raised in the caller
                self._error = err
            finally:
                self._queue.task_done()

    def _submit(self, job: Callable[[], None]) -> None:
        self._raise()
        self._queue.put(job)

    def write(self, episode: int, camera: str, row: int, values: np.ndarray) -> None:
        """Queue ``store.write(episode, camera, row, values)`` (``values`` ``[B, T, D]``)."""
        self._submit(lambda: self._store.write(episode, camera, row, values))

    def mark_complete(self, episode: EpisodeSpan) -> None:
        """Queue the episode's completion marker (after its rows)."""
        self._submit(lambda: self._store.mark_complete(episode))

    def flush(self) -> None:
        """Wait until everything queued is stored; raise the thread's error if any."""
        self._queue.join()
        self._raise()

    def close(self) -> None:
        """Store what is queued and stop the thread (errors are left to :meth:`flush`)."""
        self._queue.put(None)
        self._thread.join()

    def _raise(self) -> None:
        if self._error is not None:  # sticky: the thread skips everything after a failure
            raise self._error
