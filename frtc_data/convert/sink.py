"""Write frames into a LeRobot v3 dataset, atomically, with streaming video encoding.

:class:`DatasetSink` drives LeRobot 0.6.1's own writer (``LeRobotDataset.create`` /
``add_frame`` / ``save_episode`` / ``finalize``) into a hidden temporary folder next to the
output and renames it into place at the end; a failed or interrupted run leaves nothing at
the output (an old dataset there survives until the new one is complete).

Video is encoded while frames arrive: LeRobot's streaming encoder (``streaming_encoding=True``)
with the corrections of :mod:`frtc_data.lerobot_compat` (a full camera queue waits instead of
dropping the frame, a leaner per-camera thread, no no-op image embedding). Every video's frame
count is checked against its data rows after each episode and again on disk at
:meth:`DatasetSink.finalize`; a mismatch raises :class:`VideoFrameCountError`.

Timestamps are LeRobot's: frame ``i`` of an episode gets ``i / fps`` exactly, whatever the
caller's clock, so frames must already be resampled onto the ``fps`` grid.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

import av
import datasets
import numpy as np
import pandas as pd
from lerobot.configs import DepthEncoderConfig, RGBEncoderConfig

from frtc_data.errors import FrtcUserError
from frtc_data.lerobot_compat import (
    BlockingStreamingEncoder,
    create_streaming_dataset,
    depth_encoder_settings,
    streaming_encoder,
)

logger = logging.getLogger(__name__)

QUEUE_FRAMES = 16
"""Frames buffered per camera ahead of its encoder thread (memory: 16 x H x W x 3 bytes)."""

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
        check_output(self.output, overwrite)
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
        depth_encoder = depth_encoder_settings(depth_encoder, quiet)
        try:
            self.dataset = create_streaming_dataset(
                repo_id=f"frtc/{_repo_name(self.output.name)}",
                fps=self.fps,
                features=self.features,
                root=self.root,
                robot_type=robot_type,
                use_videos=True,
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

    def _encoder(self) -> BlockingStreamingEncoder | None:
        return streaming_encoder(self.dataset)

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
            check_output(self.output, self.overwrite)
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


def check_output(output: Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; never overwrite a file (a recording
    given as ``--output`` by mistake) or a non-dataset folder."""
    above = next((p for p in output.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise FrtcUserError(
            f"--output {output} cannot be created: {above} is a file, not a folder; choose "
            "another --output"
        )
    if not (output.exists() or output.is_symlink()):
        return
    if not overwrite:
        raise FrtcUserError(
            f"output {output} already exists: pass --overwrite to replace it, or choose "
            "another --output"
        )
    if output.exists() and not output.is_dir():
        raise FrtcUserError(
            f"refusing to overwrite {output}: it is a file, not a LeRobot dataset folder "
            "(--overwrite replaces datasets only); remove it yourself or choose another --output"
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
