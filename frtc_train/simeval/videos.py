"""Side-by-side videos of validation episodes: every mode from one initial state, tile by tile.

``frtc-train validate --videos N`` records the ``scene`` camera of the first ``N`` evaluation
episodes at the largest validated delay, for each of the video modes, after reset and after
every control step (``T + 1`` frames per episode). One video per initial state puts the modes
next to each other: a header with the delay, the initial state and the simulated time, and one
tile per mode labelled with the mode and, from the frame its episode ended on, its outcome
(``success 3.2 s`` or ``fail``). A shorter episode holds its last frame until the longest ends.

Frames are upscaled to :data:`TILE` pixels wide (nearest neighbour, so the pixels the policy saw
stay sharp) and written with PyAV, as the datasets' videos are, using the first codec of
:data:`CODECS` that opens here.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import av
import cv2
import numpy as np

from frtc_data.video import quiet_ffmpeg

if TYPE_CHECKING:
    from frtc_train.simeval.environment import Environment

VIDEO_CAMERA = "scene"  # the sim camera the videos show
VIDEO_DIR = "videos"  # under the validation output folder
TILE = 192  # tile width in pixels
HEADER = 28  # header strip height
LABEL = 40  # per-tile label strip height (mode name, outcome)
# (codec, options) in order of preference: AV1 like LeRobot's videos, then H.264, then MPEG-4
CODECS: tuple[tuple[str, dict[str, str]], ...] = (
    ("libsvtav1", {"crf": "30", "preset": "12", "svtav1-params": "lp=1"}),
    ("libaom-av1", {"crf": "30", "cpu-used": "8", "usage": "realtime", "threads": "1"}),
    ("h264", {"crf": "23", "preset": "veryfast", "threads": "1"}),
    ("mpeg4", {"qscale": "3", "threads": "1"}),
)
PIX_FMT = "yuv420p"
Task = tuple[str, int, int]  # (mode, delay, episode index)
Clips = dict[Task, list[np.ndarray]]  # task -> T + 1 x uint8 [h, w, 3] scene frames

_BACKGROUND = (24, 24, 24)
_TEXT = (235, 235, 235)
_DIM = (150, 150, 150)
_SUCCESS = (90, 210, 90)
_FAIL = (235, 80, 70)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass
class Clip:
    """One mode's episode in a video."""

    mode: str
    frames: list[np.ndarray]  # T + 1 x uint8 [h, w, 3]: after reset, then after every step
    success_step: int | None  # the step the scene reported success at (None: failed)
    fps: float  # control steps per second

    @property
    def outcome(self) -> str:
        """``success 3.2 s`` or ``fail``."""
        if self.success_step is None:
            return "fail"
        return f"success {self.success_step / self.fps:.1f} s"


def recorder(frames: list[np.ndarray]) -> Callable[[Environment, Any], None]:
    """A step hook for :func:`~frtc_train.simeval.loop.run_episode` that appends the env's
    scene camera, rendered on demand, to ``frames``."""

    def record(env: Environment, _obs: Any) -> None:
        images = env.render()  # an env chosen by --env shows its first (the policy's) camera
        frames.append(images.get(VIDEO_CAMERA, next(iter(images.values()))))

    return record


def write_videos(clips: Clips, results: dict[str, Any], folder: Path) -> list[Path]:
    """One video per (delay, episode index) of ``clips``: ``folder/state_<i>_d<d>.mp4``.

    ``results`` is :func:`~frtc_train.simeval.validation.run_validation`'s output: its
    episode rows give each clip's outcome, its settings the order of the tiles
    (:func:`tile_order`).
    """
    fps = float(results["fps"])
    order = tile_order(results["settings"])
    rows = {(r["mode"], r["delay"], r["index"]): r for r in results["episodes"]}
    paths = []
    for delay, index in sorted({(d, i) for _, d, i in clips}, key=lambda k: (k[1], k[0])):
        tasks = sorted(
            (t for t in clips if t[1:] == (delay, index)), key=lambda t: order.index(t[0])
        )
        tiles = [Clip(t[0], clips[t], rows[t]["success_step"], fps) for t in tasks]
        header = f"d = {delay} control steps ({1000 * delay / fps:.0f} ms)   initial state {index}"
        path = folder / f"state_{index}_d{delay}.mp4"
        write_video(path, compose(tiles, header), round(fps))
        paths.append(path)
    return paths


def tile_order(settings: dict[str, Any]) -> list[str]:
    """The modes left to right: ``--video-modes`` as given, then any other validated mode."""
    shown = [str(m) for m in settings.get("video_modes", [])]
    return shown + [str(m) for m in settings["modes"] if m not in shown]


def compose(clips: Sequence[Clip], header: str, tile: int = TILE) -> Iterator[np.ndarray]:
    """The side-by-side RGB frames ``[HEADER + LABEL + h, len(clips) * tile, 3]``."""
    height, width = clips[0].frames[0].shape[:2]
    tile_h = 2 * round(tile * height / width / 2)  # even: yuv420p
    shape = (HEADER + LABEL + tile_h, len(clips) * tile, 3)
    fps = clips[0].fps
    for k in range(max(len(c.frames) for c in clips)):
        canvas = np.full(shape, _BACKGROUND, np.uint8)
        _text(canvas, f"{header}   t = {k / fps:.2f} s", (0, 0, shape[1], HEADER), _TEXT)
        for n, clip in enumerate(clips):
            x = n * tile
            frame = clip.frames[min(k, len(clip.frames) - 1)]
            canvas[HEADER + LABEL :, x : x + tile] = _scale(frame, tile, tile_h)
            _text(canvas, clip.mode, (x, HEADER, tile, LABEL // 2), _TEXT)
            ended = k >= len(clip.frames) - 1
            outcome = clip.outcome if ended else "running"
            colour = _DIM if not ended else _FAIL if clip.success_step is None else _SUCCESS
            _text(canvas, outcome, (x, HEADER + LABEL // 2, tile, LABEL // 2), colour)
            if n:
                canvas[HEADER:, x : x + 1] = _BACKGROUND  # a seam between tiles
        yield canvas


def _scale(frame: np.ndarray, width: int, height: int) -> np.ndarray:
    """``frame`` resized to ``[height, width]``: nearest neighbour up, area average down."""
    up = width >= frame.shape[1]
    return cv2.resize(
        frame, (width, height), interpolation=cv2.INTER_NEAREST if up else cv2.INTER_AREA
    )


def _text(
    canvas: np.ndarray, text: str, box: tuple[int, int, int, int], colour: tuple[int, int, int]
) -> None:
    """Draw ``text`` left-aligned and vertically centred in ``box`` (x, y, w, h), shrunk to fit."""
    x, y, w, h = box
    scale = 0.5
    (tw, th), _ = cv2.getTextSize(text, _FONT, scale, 1)
    if tw > w - 8:
        scale *= (w - 8) / tw
        (tw, th), _ = cv2.getTextSize(text, _FONT, scale, 1)
    cv2.putText(canvas, text, (x + 4, y + (h + th) // 2), _FONT, scale, colour, 1, cv2.LINE_AA)


def write_video(path: Path, frames: Iterator[np.ndarray], fps: int) -> str:
    """Encode uint8 RGB ``frames`` (all the same even size) into the mp4 ``path``; return the
    codec used."""
    first = next(frames)
    height, width = first.shape[:2]
    codec, options = pick_codec(width, height, fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    with quiet_ffmpeg(), av.open(str(path), "w") as container:
        stream = container.add_stream(codec, fps, options=options)
        assert isinstance(stream, av.VideoStream)
        stream.width, stream.height, stream.pix_fmt = width, height, PIX_FMT
        for count, image in enumerate(_chain(first, frames)):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts, frame.time_base = count, Fraction(1, fps)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return codec


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest


@cache
def pick_codec(width: int, height: int, fps: int) -> tuple[str, dict[str, str]]:
    """The first of :data:`CODECS` that this PyAV build has and that opens at this size."""
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints a banner per file unless told not to
    available = av.codecs_available
    for name, options in CODECS:
        if name not in available:
            continue
        try:
            context = av.CodecContext.create(name, "w")
            assert isinstance(context, av.VideoCodecContext)
            context.width, context.height, context.pix_fmt = width, height, PIX_FMT
            context.time_base, context.framerate = Fraction(1, fps), Fraction(fps)
            context.options = dict(options)
            with quiet_ffmpeg():
                context.open()
        except (av.FFmpegError, ValueError):
            continue
        return name, options
    names = ", ".join(name for name, _ in CODECS)
    raise RuntimeError(f"PyAV has none of the video encoders {names}: reinstall the av package")
