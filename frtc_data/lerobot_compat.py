"""Every place where frtc corrects LeRobot 0.6.1's dataset writer, in one module.

frtc writes datasets through LeRobot's own ``LeRobotDataset`` writer (so LeRobot reads them
unchanged) but changes four of its behaviours, each for a measured reason. Each workaround
below says which LeRobot behaviour it corrects; all of them touch LeRobot internals, so they
are written against **lerobot 0.6.1** (the version ``pyproject.toml`` pins):

1. :class:`BlockingStreamingEncoder` -- LeRobot's ``StreamingVideoEncoder.feed_frame`` drops a
   frame, with only a warning, when a camera's queue is full: a video then has fewer frames
   than its data rows. frtc's waits instead. (Private: ``_frame_queues``, ``_result_queues``,
   ``_threads``, ``_stop_events``, ``_video_paths``, ``_dropped_frames``, ``_episode_active``,
   ``_rgb_encoder``, ``_depth_encoder``, ``_encoder_threads``.)
2. :class:`CameraEncoderThread` -- LeRobot's per-camera encoder thread converts every frame
   through PIL and computes image statistics on every frame; this one hands arrays to PyAV and
   samples frames for the statistics (as LeRobot's non-streaming writer does), with the same
   container, codec options, timestamps and result protocol.
3. :class:`EmbeddingSkippingWriter` -- LeRobot's ``DatasetWriter._save_episode_data`` runs
   ``embed_images`` over the episode's table row by row (a few ms per frame) even when no
   column holds images, where it changes nothing; it is skipped then by swapping the module
   global ``dataset_writer.embed_images`` for the identity during that call. The writer object
   LeRobot builds gets this class by ``__class__`` assignment (LeRobot gives no hook for it).
4. :func:`depth_encoder_settings` -- LeRobot's default lossless HEVC depth encoding uses
   B-frames, with which the MP4 muxer intermittently fails on one-frame episodes ("pts/dts
   pair unsupported"); frtc adds ``bframes=0`` (still lossless).

:func:`create_streaming_dataset` is the one entry point that applies 1-3. Another LeRobot
version: :func:`check_lerobot_version` warns once on import, and every internal frtc relies
on is checked where it is used (:class:`LeRobotInternalsError` names it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
import logging
import queue
import tempfile
import threading
import warnings
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import datasets
import numpy as np
from datasets.features.features import require_storage_embed
from lerobot.configs import DepthEncoderConfig, RGBEncoderConfig, VideoEncoderConfig
from lerobot.datasets import dataset_writer
from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width
from lerobot.datasets.dataset_writer import DatasetWriter
from lerobot.datasets.depth_utils import quantize_depth
from lerobot.datasets.feature_utils import get_hf_features_from_features
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import StreamingVideoEncoder

logger = logging.getLogger(__name__)

LEROBOT_VERSION = "0.6.1"
"""The LeRobot release these workarounds are written against."""
STATS_ALL, STATS_STRIDE = 10, 10
"""Image statistics use frames 0..9 of each episode, then every 10th."""


class LeRobotVersionWarning(UserWarning):
    """The installed LeRobot is not the one frtc's dataset writer was written against."""


class LeRobotInternalsError(RuntimeError):
    """A LeRobot internal that frtc relies on is missing (another LeRobot version)."""


def installed_lerobot_version() -> str:
    """The installed ``lerobot`` distribution's version ("" when unknown)."""
    try:
        return importlib.metadata.version("lerobot")
    except importlib.metadata.PackageNotFoundError:
        return ""


def check_lerobot_version(found: str | None = None) -> bool:
    """Warn (:class:`LeRobotVersionWarning`) unless LeRobot is 0.6.1; True when it is."""
    found = installed_lerobot_version() if found is None else found
    if found == LEROBOT_VERSION:
        return True
    warnings.warn(
        f"frtc's dataset writer is written against lerobot=={LEROBOT_VERSION} but "
        f"{found or 'an unknown version'} is installed: install lerobot=={LEROBOT_VERSION} "
        "(frtc_data/lerobot_compat.py lists what depends on it)",
        LeRobotVersionWarning,
        stacklevel=2,
    )
    return False


def require(obj: object, names: tuple[str, ...], owner: str) -> None:
    """Raise :class:`LeRobotInternalsError` unless ``obj`` has every attribute in ``names``."""
    for name in names:
        if not hasattr(obj, name):
            raise LeRobotInternalsError(
                f"LeRobot's {owner} has no {name} (lerobot {installed_lerobot_version()} is "
                f"installed): install lerobot=={LEROBOT_VERSION}"
            )


check_lerobot_version()


# --- 2. the per-camera encoder thread ---------------------------------------------------


class CameraEncoderThread(threading.Thread):
    """Encode one camera's frames from a queue into an MP4, as LeRobot's encoder thread does.

    Same container, codec options, timestamps (``pts = i`` at ``1/fps``) and result protocol
    (``("ok", stats)`` or ``("error", message)`` on ``results``), with less work per frame:
    frames ``uint8 [H, W, 3]`` (or depth ``uint16 [H, W, 1]``) go to PyAV as arrays (no PIL
    round trip) and image statistics come from a sample of frames (the first ``STATS_ALL``
    and then every ``STATS_STRIDE``-th). ``None`` on ``frames`` ends the episode.
    """

    def __init__(
        self,
        path: Path,
        fps: int,
        config: VideoEncoderConfig,
        frames: queue.Queue,
        results: queue.Queue,
        stop: threading.Event,
        threads: int | None,
    ) -> None:
        super().__init__(daemon=True, name=f"frtc-encode-{path.stem}")
        self.path, self.fps, self.config, self.threads = path, fps, config, threads
        self.frames, self.results, self.stop = frames, results, stop
        self.depth = isinstance(config, DepthEncoderConfig)

    def run(self) -> None:
        try:
            self.results.put(("ok", self._encode_all()))
        except Exception as exc:
            logger.error("video encoder for %s failed: %s", self.path.name, exc)
            self.results.put(("error", str(exc)))

    def _encode_all(self) -> dict | None:
        container: Any = None
        stream: Any = None
        stats, sampled, count = RunningQuantileStats(), 0, 0
        try:
            while not self.stop.is_set():
                try:
                    image = self.frames.get(timeout=0.5)
                except queue.Empty:
                    continue
                if image is None:  # end of episode: flush
                    break
                if container is None:
                    container, stream = self._open(image.shape[0], image.shape[1])
                frame = self._video_frame(image)
                frame.pts, frame.time_base = count, Fraction(1, self.fps)
                for packet in stream.encode(frame):
                    container.mux(packet)
                if count < STATS_ALL or count % STATS_STRIDE == 0:
                    chw = auto_downsample_height_width(image.transpose(2, 0, 1))
                    stats.update(chw.transpose(1, 2, 0).reshape(-1, chw.shape[0]))
                    sampled += 1
                count += 1
            if stream is not None:  # end of stream even when cancelled: SVT-AV1 warns without
                packets = stream.encode()
                if not self.stop.is_set():
                    for packet in packets:
                        container.mux(packet)
        finally:
            if container is not None:
                container.close()
        return stats.get_statistics() if sampled >= 2 else None

    def _open(self, height: int, width: int) -> tuple[Any, Any]:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        container = av.open(str(self.path), "w")
        options = self.config.get_codec_options(self.threads, as_strings=True)
        stream = container.add_stream(self.config.vcodec, self.fps, options=options)
        stream.pix_fmt = self.config.pix_fmt
        stream.width, stream.height = width, height
        stream.time_base = Fraction(1, self.fps)
        return container, stream

    def _video_frame(self, image: np.ndarray) -> av.VideoFrame:
        if not self.depth:
            try:  # wraps the array, no copy; the encoder converts it to its pixel format
                return av.VideoFrame.from_numpy_buffer(image, format="rgb24")
            except ValueError:  # rows not contiguous
                return av.VideoFrame.from_ndarray(image, format="rgb24")
        cfg = self.config
        assert isinstance(cfg, DepthEncoderConfig)
        frame = quantize_depth(
            image,
            depth_min=cfg.depth_min,
            depth_max=cfg.depth_max,
            shift=cfg.shift,
            use_log=cfg.use_log,
            video_backend=cfg.video_backend,
        )
        assert isinstance(frame, av.VideoFrame)
        return frame


# --- 1. a streaming encoder that never drops a frame --------------------------------------


class BlockingStreamingEncoder(StreamingVideoEncoder):
    """LeRobot's streaming encoder with a full queue that waits instead of dropping the frame,
    and :class:`CameraEncoderThread` in place of LeRobot's per-camera thread."""

    _POLL_S = 0.5
    _episode_active: bool
    INTERNALS: tuple[str, ...] = ("_frame_queues", "_result_queues", "_threads")
    INTERNALS += ("_stop_events", "_video_paths", "_dropped_frames", "_episode_active")
    INTERNALS += ("_rgb_encoder", "_depth_encoder", "_encoder_threads")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        require(self, self.INTERNALS, "StreamingVideoEncoder")
        self.frames_fed: dict[str, int] = {}

    def start_episode(
        self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None
    ) -> None:
        """Start one encoder thread per camera (LeRobot's bookkeeping, frtc's threads)."""
        if self._episode_active:
            self.cancel_episode()
        self._dropped_frames.clear()
        depth = set(depth_video_keys or ())
        for key in video_keys:
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
            frames: queue.Queue = queue.Queue(maxsize=self.queue_maxsize)
            results: queue.Queue = queue.Queue(maxsize=1)
            stop = threading.Event()
            config = self._depth_encoder if key in depth else self._rgb_encoder
            thread = CameraEncoderThread(
                path, self.fps, config, frames, results, stop, self._encoder_threads
            )
            thread.start()
            self._frame_queues[key], self._result_queues[key] = frames, results
            self._threads[key], self._stop_events[key] = thread, stop
            self._video_paths[key] = path
        self._episode_active = True
        self.frames_fed = dict.fromkeys(video_keys, 0)

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        """Queue one ``[H, W, C]`` frame, waiting while the camera's encoder catches up."""
        if not self._episode_active:
            raise RuntimeError("No active episode. Call start_episode() first.")
        frames, thread = self._frame_queues[video_key], self._threads[video_key]
        while True:
            if not thread.is_alive():
                raise RuntimeError(
                    f"video encoder for {video_key} stopped: {self._error(video_key)}"
                )
            try:
                frames.put(image, timeout=self._POLL_S)
                break
            except queue.Full:
                continue
        self.frames_fed[video_key] += 1

    def _error(self, video_key: str) -> str:
        try:
            status, message = self._result_queues[video_key].get_nowait()
        except queue.Empty:
            return "no error reported"
        return str(message) if status == "error" else "exited early"


# --- 3. no row-by-row image embedding where there are no images ---------------------------


class EmbeddingSkippingWriter(DatasetWriter):
    """LeRobot's episode writer without its image-embedding pass where it has nothing to do.

    ``save_episode`` runs ``embed_images`` over the episode's table, one row at a time, and
    that pass changes nothing unless a column holds ``datasets`` Image (or other
    storage-embedded) values. Without such columns it is skipped; with them LeRobot's code
    runs unchanged.
    """

    def _save_episode_data(self, episode_buffer: dict) -> dict:
        features = get_hf_features_from_features(self._meta.features)
        if any(require_storage_embed(ft) for ft in features.values()):
            return super()._save_episode_data(episode_buffer)
        with _embedding_skipped():
            return super()._save_episode_data(episode_buffer)


@contextlib.contextmanager
def _embedding_skipped() -> Iterator[None]:
    """Within the block, LeRobot's writer module sees ``embed_images`` as the identity."""
    require(dataset_writer, ("embed_images",), "dataset_writer module")
    original = dataset_writer.embed_images
    dataset_writer.embed_images = _unchanged
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def _unchanged(dataset: datasets.Dataset) -> datasets.Dataset:
    return dataset


# --- the entry point ----------------------------------------------------------------------


class _StreamingDataset(LeRobotDataset):
    """``LeRobotDataset`` whose streaming encoder is :class:`BlockingStreamingEncoder` and
    whose writer is :class:`EmbeddingSkippingWriter`."""

    @classmethod
    def create(cls, *args: Any, **kwargs: Any) -> _StreamingDataset:
        dataset = super().create(*args, **kwargs)
        require(dataset, ("writer",), "LeRobotDataset")
        if type(dataset.writer) is DatasetWriter:  # same object, one method more
            dataset.writer.__class__ = EmbeddingSkippingWriter
        return dataset

    @staticmethod
    def _build_streaming_encoder(
        fps: int,
        rgb_encoder: RGBEncoderConfig | None,
        depth_encoder: DepthEncoderConfig | None,
        encoder_queue_maxsize: int,
        encoder_threads: int | None,
    ) -> StreamingVideoEncoder:
        return BlockingStreamingEncoder(
            fps=fps,
            rgb_encoder=rgb_encoder,
            depth_encoder=depth_encoder,
            queue_maxsize=encoder_queue_maxsize,
            encoder_threads=encoder_threads,
        )


def create_streaming_dataset(**kwargs: Any) -> LeRobotDataset:
    """``LeRobotDataset.create(**kwargs, streaming_encoding=True)`` with workarounds 1-3."""
    require(LeRobotDataset, ("_build_streaming_encoder",), "LeRobotDataset")
    return _StreamingDataset.create(**kwargs, streaming_encoding=True)


def streaming_encoder(dataset: LeRobotDataset) -> BlockingStreamingEncoder | None:
    """The dataset's streaming encoder (LeRobot's private ``writer._streaming_encoder``)."""
    encoder = getattr(dataset.writer, "_streaming_encoder", None)
    return encoder if isinstance(encoder, BlockingStreamingEncoder) else None


# --- 4. depth video settings ---------------------------------------------------------------


def depth_encoder_settings(
    depth_encoder: DepthEncoderConfig | None, quiet: bool
) -> DepthEncoderConfig:
    """LeRobot's depth settings plus x265 ``bframes=0`` (and ``log-level=error`` when quiet).

    Without B-frames HEVC packets keep pts == dts: with them, the MP4 muxer intermittently
    fails on one-frame episodes ("pts/dts pair unsupported"). Lossless either way.
    """
    depth_encoder = depth_encoder or DepthEncoderConfig()
    if depth_encoder.vcodec not in ("hevc", "libx265"):
        return depth_encoder
    params = [p for p in depth_encoder.extra_options.get("x265-params", "").split(":") if p]
    if not any(p.startswith("bframes=") for p in params):
        params.append("bframes=0")
    if quiet and not any(p.startswith("log-level=") for p in params):
        params.append("log-level=error")
    extra = {**depth_encoder.extra_options, "x265-params": ":".join(params)}
    return dataclasses.replace(depth_encoder, extra_options=extra)
