"""Write frames into a LeRobot v3 dataset, atomically, with streaming video encoding.

:class:`DatasetSink` drives LeRobot 0.6.1's own writer (``LeRobotDataset.create`` /
``add_frame`` / ``save_episode`` / ``finalize``) into a hidden temporary folder next to the
output and renames it into place at the end; a failed or interrupted run leaves nothing at
the output (an old dataset there survives until the new one is complete).

Video is encoded while frames arrive: LeRobot's streaming encoder (``streaming_encoding=True``)
with two changes. LeRobot's ``feed_frame`` drops a frame, with only a warning, when a
camera's queue is full; the sink's waits instead. Its per-camera thread is replaced by a
leaner one with the same output (no PIL round trip; image statistics from a sample of
frames). Every video's frame count is checked against its data rows after each episode and
again on disk at :meth:`DatasetSink.finalize`; a mismatch raises :class:`VideoFrameCountError`.

Timestamps are LeRobot's: frame ``i`` of an episode gets ``i / fps`` exactly, whatever the
caller's clock, so frames must already be resampled onto the ``fps`` grid.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import queue
import shutil
import tempfile
import threading
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import av
import datasets
import numpy as np
import pandas as pd
from datasets.features.features import require_storage_embed
from lerobot.configs import DepthEncoderConfig, RGBEncoderConfig, VideoEncoderConfig
from lerobot.datasets import dataset_writer
from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width
from lerobot.datasets.dataset_writer import DatasetWriter
from lerobot.datasets.depth_utils import quantize_depth
from lerobot.datasets.feature_utils import get_hf_features_from_features
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import StreamingVideoEncoder

from frtc_data.errors import FrtcUserError

logger = logging.getLogger(__name__)

QUEUE_FRAMES = 16
"""Frames buffered per camera ahead of its encoder thread (memory: 16 x H x W x 3 bytes)."""
STATS_ALL, STATS_STRIDE = 10, 10
"""Image statistics use frames 0..9 of each episode, then every 10th."""

_PARTIAL = ".partial-"


class VideoFrameCountError(RuntimeError):
    """A video has a different number of frames than its data rows (the dataset is unusable)."""


def video_feature(height: int, width: int, *, depth: bool = False) -> dict[str, Any]:
    """A LeRobot video feature: RGB ``[H, W, 3]`` or depth ``[H, W, 1]`` (uint16 mm, HEVC)."""
    feature: dict[str, Any] = {
        "dtype": "video",
        "shape": (height, width, 1 if depth else 3),
        "names": ["height", "width", "channels"],
    }
    if depth:
        feature["info"] = {"is_depth_map": True}
    return feature


class _CameraThread(threading.Thread):
    """Encode one camera's frames from a queue into an MP4, as LeRobot's encoder thread does.

    Same container, codec options, timestamps (``pts = i`` at ``1/fps``) and result protocol
    (``("ok", stats)`` or ``("error", message)`` on ``results``), with less work per frame:
    frames go to PyAV as arrays (no PIL round trip) and image statistics come from a sample
    of frames (the first ``STATS_ALL`` and then every ``STATS_STRIDE``-th), as LeRobot's
    non-streaming writer also samples frames for its image statistics.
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
            if stream is not None and not self.stop.is_set():
                for packet in stream.encode():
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


class _BlockingEncoder(StreamingVideoEncoder):
    """LeRobot's streaming encoder with a full queue that waits instead of dropping the frame,
    and :class:`_CameraThread` in place of LeRobot's per-camera thread."""

    _POLL_S = 0.5
    _episode_active: bool
    _INTERNALS: tuple[str, ...] = ("_frame_queues", "_result_queues", "_threads")
    _INTERNALS += ("_stop_events", "_video_paths", "_dropped_frames", "_episode_active")
    _INTERNALS += ("_rgb_encoder", "_depth_encoder", "_encoder_threads")  # LeRobot's, relied on

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name in self._INTERNALS:
            if not hasattr(self, name):  # guard against a LeRobot that changed its internals
                raise RuntimeError(f"LeRobot's StreamingVideoEncoder has no {name}; pin 0.6.1")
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
            thread = _CameraThread(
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


class _SinkWriter(DatasetWriter):
    """LeRobot's episode writer without its image-embedding pass where it has nothing to do.

    ``save_episode`` runs ``embed_images`` over the episode's table, one row at a time (a few
    ms per frame), and that pass changes nothing unless a column holds ``datasets`` Image
    (or other storage-embedded) values. Without such columns it is skipped; with them
    LeRobot's code runs unchanged.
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
    original = getattr(dataset_writer, "embed_images", None)
    if original is None:  # guard against a LeRobot that changed its internals
        raise RuntimeError("LeRobot's dataset_writer has no embed_images; pin 0.6.1")
    dataset_writer.embed_images = _unchanged
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def _unchanged(dataset: datasets.Dataset) -> datasets.Dataset:
    return dataset


class _SinkDataset(LeRobotDataset):
    """``LeRobotDataset`` whose streaming encoder never drops frames and whose writer skips
    the no-op image embedding (:class:`_SinkWriter`)."""

    @classmethod
    def create(cls, *args: Any, **kwargs: Any) -> _SinkDataset:
        dataset = super().create(*args, **kwargs)
        if type(dataset.writer) is DatasetWriter:  # same object, one method more
            dataset.writer.__class__ = _SinkWriter
        return dataset

    @staticmethod
    def _build_streaming_encoder(
        fps: int,
        rgb_encoder: RGBEncoderConfig | None,
        depth_encoder: DepthEncoderConfig | None,
        encoder_queue_maxsize: int,
        encoder_threads: int | None,
    ) -> StreamingVideoEncoder:
        return _BlockingEncoder(
            fps=fps,
            rgb_encoder=rgb_encoder,
            depth_encoder=depth_encoder,
            queue_maxsize=encoder_queue_maxsize,
            encoder_threads=encoder_threads,
        )


class DatasetSink:
    """A LeRobot dataset being written; use as a context manager.

    Args:
        output: the dataset folder to produce (must not exist unless ``overwrite``).
        fps: the dataset rate; frame ``i`` of an episode is stamped ``i / fps``.
        robot_type: stored in ``info.json``.
        features: a LeRobot features dict. Cameras are ``dtype: "video"`` with shape
            ``(h, w, 3)``; depth cameras have shape ``(h, w, 1)`` and
            ``info: {"is_depth_map": True}`` (see :func:`video_feature`) and take
            ``uint16 [H, W]`` millimetre frames.
        overwrite: replace an existing dataset at ``output`` once the new one is complete.
        rgb_encoder, depth_encoder: LeRobot encoder settings (None: LeRobot's defaults,
            SVT-AV1 for colour, lossless HEVC 12-bit for depth).
        encoder_threads: threads per video encoder (None: the codec decides).
        quiet: silence the codecs' and ``datasets``' console chatter (process-wide: sets
            ``SVT_LOG`` if unset, x265's log level, PyAV's log level and the ``datasets``
            progress bars).

    ``add_frame`` frames: ``{feature: array}`` for every feature; cameras ``uint8 [H, W, 3]``,
    depth ``uint16 [H, W]`` or ``[H, W, 1]``, vectors ``[n]`` (cast to the feature's dtype).
    Camera arrays are queued to the encoders without a copy: do not modify them afterwards
    (passing the same array for several frames is fine).
    """

    def __init__(
        self,
        output: Path,
        *,
        fps: int,
        robot_type: str,
        features: dict,
        overwrite: bool = False,
        rgb_encoder: RGBEncoderConfig | None = None,
        depth_encoder: DepthEncoderConfig | None = None,
        encoder_threads: int | None = None,
        quiet: bool = True,
    ) -> None:
        self.output = Path(output).expanduser().absolute()
        self.overwrite = overwrite
        _check_output(self.output, overwrite)
        self.features = _normalise_features(features)
        self.fps = int(fps)
        self.output.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(
            tempfile.mkdtemp(prefix=f".{self.output.name}{_PARTIAL}", dir=self.output.parent)
        )
        self.root = self._tmp / "dataset"
        self.episodes_written = 0
        self.frames_written = 0
        self._pending = 0
        self._closed = False
        if quiet:
            _quiet_codecs()
        depth_encoder = _depth_settings(depth_encoder, quiet)
        try:
            self.dataset = _SinkDataset.create(
                repo_id=f"frtc/{_repo_name(self.output.name)}",
                fps=self.fps,
                features=self.features,
                root=self.root,
                robot_type=robot_type,
                use_videos=True,
                streaming_encoding=True,
                encoder_queue_maxsize=QUEUE_FRAMES,
                encoder_threads=encoder_threads,
                rgb_encoder=rgb_encoder,
                depth_encoder=depth_encoder,
                video_backend="pyav",
            )
        except BaseException:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise
        self._video_keys = [k for k, ft in self.features.items() if ft["dtype"] == "video"]

    # ------------------------------------------------------------------ writing

    def add_frame(self, frame: dict[str, np.ndarray], task: str) -> None:
        """Append one control step to the current episode (see the class docstring)."""
        self._check_open()
        row: dict[str, Any] = {}
        for key, value in frame.items():
            ft = self.features.get(key)
            if ft is None:
                raise ValueError(f"frame has feature {key!r} the dataset was not created with")
            row[key] = self._conform(key, ft, np.asarray(value))
        row["task"] = task
        self.dataset.add_frame(row)
        self._pending += 1

    def save_episode(self) -> int:
        """Close the current episode (encode, write, check its videos); returns its frames.

        An episode with no frames is not written and returns 0.
        """
        self._check_open()
        if self._pending == 0:
            return 0
        length, index = self._pending, self.episodes_written
        encoder = self._encoder()
        fed = dict(encoder.frames_fed) if encoder is not None else {}
        self.dataset.save_episode()
        self._pending = 0
        _check_episode_videos(self.dataset.meta.latest_episode, index, length, self.fps, fed)
        self.episodes_written += 1
        self.frames_written += length
        return length

    def discard_episode(self) -> int:
        """Drop the current episode's frames (nothing is written); returns how many."""
        self._check_open()
        dropped, self._pending = self._pending, 0
        if dropped:
            self.dataset.clear_episode_buffer()
        return dropped

    def finalize(self) -> Path:
        """Finish the dataset, verify every video on disk, move it to ``output``; returns it."""
        self._check_open()
        if self._pending:
            raise RuntimeError("finalize() with unsaved frames: call save_episode() first")
        try:
            if self.episodes_written == 0:
                raise FrtcUserError(
                    f"no episode was written to {self.output}: every episode was empty or "
                    "discarded (check the report's stale ticks and the mapping's topics)"
                )
            self.dataset.finalize()
            check_video_files(self.root)
            self._move_into_place()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.output

    def abort(self) -> None:
        """Stop encoding and delete everything written so far (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._pending:
                self.dataset.clear_episode_buffer()
            self.dataset.finalize()
        except Exception as exc:  # cleanup must go on; the original error is what matters
            logger.debug("ignoring error while aborting the dataset: %s", exc)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> DatasetSink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.finalize()

    # ------------------------------------------------------------------ helpers

    def _encoder(self) -> _BlockingEncoder | None:
        encoder = getattr(self.dataset.writer, "_streaming_encoder", None)
        return encoder if isinstance(encoder, _BlockingEncoder) else None

    def _conform(self, key: str, ft: dict, value: np.ndarray) -> np.ndarray:
        if ft["dtype"] != "video":
            return (
                value
                if ft["dtype"] in ("string", "image")
                else value.astype(ft["dtype"], copy=False)
            )
        shape = tuple(ft["shape"])
        if value.ndim == 2 and shape[2] == 1:
            value = value[:, :, None]
        if value.shape != shape:
            raise FrtcUserError(
                f"camera {key!r}: frame of shape {value.shape} but the dataset was created "
                f"with {shape}; the images changed size mid-recording: set `resize: "
                f"[{shape[0]}, {shape[1]}]` for {key} in the mapping"
            )
        want = np.uint16 if shape[2] == 1 else np.uint8
        if value.dtype != want:
            raise ValueError(f"camera {key!r}: frames must be {np.dtype(want)}, got {value.dtype}")
        return value

    def _move_into_place(self) -> None:
        old = None
        if self.output.exists() or self.output.is_symlink():
            _check_output(self.output, self.overwrite)
            old = self.output.with_name(f".{self.output.name}.old-{self._tmp.name[-8:]}")
            self.output.rename(old)
        self.root.rename(self.output)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink()
        shutil.rmtree(self._tmp, ignore_errors=True)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the dataset sink is already finalized or aborted")


def _quiet_codecs() -> None:
    """Turn down SVT-AV1, libav and ``datasets`` console output (process-wide)."""
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 reads it when an encoder opens: errors only
    av.logging.set_level(av.logging.ERROR)
    datasets.disable_progress_bars()


def _depth_settings(depth_encoder: DepthEncoderConfig | None, quiet: bool) -> DepthEncoderConfig:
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


def _check_output(output: Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; never overwrite a non-dataset folder."""
    if not (output.exists() or output.is_symlink()):
        return
    if not overwrite:
        raise FrtcUserError(
            f"output {output} already exists: pass --overwrite to replace it, or choose "
            "another --output"
        )
    is_dataset = (output / "meta" / "info.json").is_file()
    if output.is_dir() and not is_dataset and any(output.iterdir()):
        raise FrtcUserError(
            f"refusing to overwrite {output}: it is a non-empty folder that is not a LeRobot "
            "dataset (no meta/info.json); remove it yourself or choose another --output"
        )


def _normalise_features(features: dict) -> dict:
    """Copy ``features`` with tuple shapes; depth videos get ``(h, w, 1)`` and the depth flag."""
    if not features:
        raise ValueError("a dataset needs at least one feature")
    out: dict[str, dict] = {}
    for key, ft in features.items():
        ft = {**ft, "shape": tuple(int(v) for v in ft["shape"])}
        if "info" in ft:
            ft["info"] = dict(ft["info"] or {})
        if ft["dtype"] == "video":
            depth = bool((ft.get("info") or {}).get("is_depth_map"))
            shape = ft["shape"]
            if depth and len(shape) == 2:
                ft["shape"] = (*shape, 1)
            if len(ft["shape"]) != 3 or ft["shape"][2] != (1 if depth else 3):
                kind = "depth (h, w, 1)" if depth else "colour (h, w, 3)"
                raise ValueError(f"video feature {key!r} has shape {shape}; expected {kind}")
            ft.setdefault("names", ["height", "width", "channels"])
        out[key] = ft
    return out


def _repo_name(name: str) -> str:
    cleaned = "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip("._")
    return cleaned or "dataset"


def check_video_files(root: Path) -> None:
    """Check, on disk, that each video file holds exactly its episodes' rows.

    Reads ``meta/episodes`` and ``meta/info.json`` of the dataset at ``root`` and counts the
    frames of every ``videos/<key>/chunk-*/file-*.mp4``; raises :class:`VideoFrameCountError`.
    """
    info = json.loads((root / "meta" / "info.json").read_text())
    video_keys = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    if not video_keys:
        return
    episodes = pd.concat(
        [pd.read_parquet(p) for p in sorted((root / "meta" / "episodes").rglob("*.parquet"))]
    )
    for key in video_keys:
        chunk_col, file_col = f"videos/{key}/chunk_index", f"videos/{key}/file_index"
        for (chunk, file), group in episodes.groupby([chunk_col, file_col]):
            path = root / info["video_path"].format(
                video_key=key, chunk_index=int(chunk), file_index=int(file)
            )
            rows, frames = int(group["length"].sum()), count_video_frames(path)
            if frames != rows:
                raise VideoFrameCountError(
                    f"{path.relative_to(root)} has {frames} frames but its episodes "
                    f"{group['episode_index'].tolist()} have {rows} rows; "
                    "the dataset was not written"
                )


def count_video_frames(path: Path) -> int:
    """Frames of the first video stream of ``path``, counted from its packets (no decoding)."""
    container = av.open(str(path))
    try:
        stream = container.streams.video[0]
        return sum(1 for packet in container.demux(stream) if packet.size > 0)
    finally:
        container.close()


def _check_episode_videos(
    meta_row: dict | None, index: int, length: int, fps: int, fed: dict[str, int]
) -> None:
    """After ``save_episode``: each camera got ``length`` frames and a video that long."""
    for key, count in fed.items():
        if count != length:
            raise VideoFrameCountError(
                f"episode {index}: camera {key} received {count} frames for {length} rows"
            )
    if meta_row is None:
        return
    for key in fed:
        start = meta_row.get(f"videos/{key}/from_timestamp")
        end = meta_row.get(f"videos/{key}/to_timestamp")
        if start is None or end is None:
            continue
        start, end = _scalar(start), _scalar(end)
        frames = (end - start) * fps
        if abs(frames - length) > 0.5:
            raise VideoFrameCountError(
                f"episode {index}: camera {key} video lasts {end - start:.3f} s "
                f"({frames:.1f} frames) for {length} rows at {fps} fps"
            )


def _scalar(value: Any) -> float:
    return float(value[0] if isinstance(value, list | tuple | np.ndarray) else value)
