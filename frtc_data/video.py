"""Sequential per-episode frame decoding of LeRobot v3 videos (PyAV, no random seeks).

LeRobot v3 packs consecutive episodes of one camera into shared mp4 files; an episode's
frames are the ones with presentation times ``from_timestamp + k / fps`` (``k`` in
``[0, length)``), times measured the way LeRobot's own decoder measures them
(``frame.pts * stream.time_base``). :class:`VideoFileDecoder` keeps one file open and
decodes forward: reading episodes in file order never seeks, and a jump seeks once to the
keyframe before the episode.

Decoding is cheap per frame (96x96 h264: about 0.05 ms of one core), so its fixed costs
matter: by default a file is decoded on the calling thread only (``threads=1``; codec
threads would compete with an encoder for the same cores), and one
:class:`~av.video.reformatter.VideoReformatter` per file converts every frame to rgb24
(PyAV's ``to_ndarray`` builds a new one, with a new scaler context, per frame). Frames are
yielded as zero-copy views of the converted frame, bit-identical to
``frame.to_ndarray(format="rgb24")``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np
from av.video.reformatter import VideoReformatter

from frtc_data.errors import FrtcUserError

# a request this far ahead of the decoder's position seeks instead of decoding through
_SEEK_AHEAD_S = 2.0


@contextlib.contextmanager
def quiet_ffmpeg() -> Iterator[None]:
    """Drop FFmpeg's own log lines below ERROR while the block runs (LeRobot's video writer
    has FFmpeg print a line for every mp4 file it rewrites)."""
    import av.logging

    before = av.logging.get_level()
    av.logging.set_level(av.logging.ERROR)
    av.logging.set_libav_level(av.logging.ERROR)  # LeRobot restores FFmpeg's own callback
    try:
        yield
    finally:
        av.logging.set_libav_level(av.logging.INFO)  # FFmpeg's default level
        av.logging.set_level(before)


def ffmpeg_reason(err: BaseException) -> str:
    """FFmpeg's reason for ``err`` without PyAV's ``[Errno 1094995529] ...: 'path'`` dressing
    (the path is named by the message around it)."""
    reason = getattr(err, "strerror", None)
    return str(reason) if reason else str(err)


class VideoFileDecoder:
    """Forward decoder of one video file, shared by the episodes stored in it."""

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        """Open ``path``; ``threads`` > 1 lets the codec decode with that many threads
        (0: FFmpeg's choice, one per core)."""
        self.path = Path(path)
        try:
            self._container = av.open(str(self.path))
        except (av.FFmpegError, OSError) as err:
            raise FrtcUserError(
                f"cannot open video {self.path} ({ffmpeg_reason(err)}): is the dataset complete?"
            ) from err
        self._stream = self._container.streams.video[0]
        if threads == 1:
            self._stream.thread_count = 1
        else:
            self._stream.thread_type = "AUTO"
            self._stream.thread_count = max(threads, 0)
        self._rgb = VideoReformatter()
        if self._stream.time_base is None:
            raise FrtcUserError(f"video {self.path} has no time base: the file is corrupt")
        self._time_base = self._stream.time_base
        self._frames: Iterator[av.VideoFrame] | None = None
        self._pending: av.VideoFrame | None = None  # decoded but not yet consumed

    def close(self) -> None:
        """Release the file."""
        self._container.close()

    def _rgb_view(self, frame: av.VideoFrame) -> np.ndarray:
        """uint8 ``[H, W, 3]`` view of ``frame`` converted to rgb24 (row padding skipped)."""
        rgb = self._rgb.reformat(frame, format="rgb24")
        plane = rgb.planes[0]
        shape, strides = (rgb.height, rgb.width, 3), (plane.line_size, 3, 1)
        return np.ndarray(shape, np.uint8, buffer=memoryview(plane), strides=strides)

    def _time(self, frame: av.VideoFrame) -> float:
        return float(frame.pts * self._time_base)

    def _next(self) -> av.VideoFrame | None:
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        assert self._frames is not None
        for frame in self._frames:
            if frame.pts is not None:
                return frame
        return None

    def _position(self, from_ts: float, tolerance: float) -> None:
        """Make the next decoded frame the first one at or before ``from_ts`` when possible."""
        if self._frames is not None:
            if self._pending is None:
                self._pending = self._next()
            pending = self._pending
            if pending is not None:
                ahead = from_ts - self._time(pending)
                if -tolerance <= ahead <= _SEEK_AHEAD_S:
                    return
        offset = round(from_ts / self._time_base)
        self._container.seek(
            max(offset - 1, 0), backward=True, any_frame=False, stream=self._stream
        )
        self._frames = self._container.decode(self._stream)
        self._pending = None

    def episode(self, from_ts: float, length: int, fps: float) -> Iterator[np.ndarray]:
        """Yield the ``length`` uint8 RGB frames ``[H, W, 3]`` starting at ``from_ts``.

        Frame ``k`` is the decoded frame nearest to ``from_ts + k / fps`` among those within
        half a frame of it (LeRobot's reader takes the nearest frame too): a video with more
        frames than the dataset's fps (a 20 fps file in a 10 fps dataset) gives the frames at
        the dataset's timestamps, not the ones in between. The nearest is known once the next
        frame is decoded; that frame is kept for the next episode of the file.
        """
        tolerance = 0.5 / fps
        self._position(from_ts, tolerance)
        wanted = 0
        best: av.VideoFrame | None = None  # nearest frame to ``wanted`` so far
        best_distance = 0.0
        while wanted < length:
            try:
                frame = self._next()
            except av.FFmpegError as err:
                raise FrtcUserError(
                    f"video {self.path} is corrupt near {from_ts + wanted / fps:.4f} s "
                    f"({ffmpeg_reason(err)}): "
                    "re-convert the dataset"
                ) from err
            if frame is None:
                break
            offset = self._time(frame) - from_ts
            while wanted < length:
                ahead = offset - wanted / fps  # of frame ``wanted``'s timestamp
                if ahead < tolerance:  # a candidate (or before it: earlier than the episode,
                    # or a later duplicate of a timestamp already taken)
                    if ahead >= -tolerance and (best is None or abs(ahead) < best_distance):
                        best, best_distance = frame, abs(ahead)
                    break
                if best is None:
                    raise FrtcUserError(
                        f"video {self.path} has no frame at {from_ts + wanted / fps:.4f} s "
                        f"(frame {wanted} of the episode starting at {from_ts:.4f} s; the next "
                        f"one is at {self._time(frame):.4f} s): the video is missing frames or "
                        f"its frames are not {1 / fps:g} s apart (the dataset's {fps:g} fps); "
                        "re-encode or re-convert the dataset"
                    )
                yield self._rgb_view(best)
                wanted, best = wanted + 1, None
            if wanted == length:
                self._pending = frame  # the first frame after the episode
        if best is not None:  # the file ended right after the episode's last frame
            yield self._rgb_view(best)
            wanted += 1
        if wanted < length:
            raise FrtcUserError(
                f"video {self.path} ends after {wanted} of {length} frames of the episode starting "
                f"at {from_ts:.4f} s: the video is truncated; re-convert the dataset"
            )


class VideoDecoders:
    """One :class:`VideoFileDecoder` per open file (a camera moves on file by file)."""

    def __init__(self, threads: int = 1) -> None:
        self.threads = threads  # codec threads per file (see VideoFileDecoder)
        self._open: dict[str, VideoFileDecoder] = {}  # camera -> decoder of its current file

    def episode(
        self, camera: str, path: Path, from_ts: float, length: int, fps: float
    ) -> Iterator[np.ndarray]:
        """Frames of one episode of ``camera`` in ``path`` (as :meth:`VideoFileDecoder.episode`)."""
        decoder = self._open.get(camera)
        if decoder is None or decoder.path != path:
            if decoder is not None:
                decoder.close()
            decoder = self._open[camera] = VideoFileDecoder(path, self.threads)
        return decoder.episode(from_ts, length, fps)

    def close(self) -> None:
        """Close every open file."""
        for decoder in self._open.values():
            decoder.close()
        self._open.clear()
