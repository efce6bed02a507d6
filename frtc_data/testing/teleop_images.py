"""Synthetic camera frames that say which sample they are, in every ROS image encoding.

The pattern (relative layout, so it survives any resize) is a grid of 4 rows x 6 columns
of equal cells:

    row 0:  RED  GREEN  BLUE  HIGH  LOW  HIGH       (pure colours; grey references)
    rows 1-3 (18 cells, row-major): bits 0..15 of the sample index (LSB first), then
            bits 16-17 = popcount(index) % 4 (a check)

A bit cell is grey ``HIGH`` (208) for 1 and ``LOW`` (48) for 0. Bits and references are
grey, so they read the same in RGB or BGR, after JPEG, chroma subsampling (YUV 4:2:2),
demosaicing, mono conversion or depth encoding; :func:`decode_sample_index` thresholds
each cell's centre halfway between the two references. The RED/GREEN/BLUE cells check
colour order (:func:`patch_colour`). Depth frames (``16UC1`` in mm, ``32FC1`` in m,
``compressed_depth``: a ROS compressedDepth PNG of 16UC1 mm) map grey ``g`` to
``300 + 10·g`` mm.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from frtc_data.errors import FrtcUserError

GRID_ROWS, GRID_COLS = 4, 6
HIGH, LOW = 208, 48
INDEX_BITS, CHECK_BITS = 16, 2
MAX_INDEX = (1 << INDEX_BITS) - 1
COLOUR_CELLS = {"red": (0, 0), "green": (0, 1), "blue": (0, 2)}
COLOURS = {"red": (255, 0, 0), "green": (0, 255, 0), "blue": (0, 0, 255)}
_REFS_HIGH, _REFS_LOW = ((0, 3), (0, 5)), ((0, 4),)

COMPRESSED_KINDS = ("jpeg", "png")
RAW_KINDS = (
    "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "uyvy", "yuyv",
    "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8",
)  # fmt: skip
DEPTH_KINDS = ("16UC1", "32FC1", "compressed_depth")
IMAGE_KINDS = COMPRESSED_KINDS + RAW_KINDS + DEPTH_KINDS
ROS_ONLY_KINDS = ("compressed_depth",)  # no Foxglove schema: not in mcap-protobuf / mcap-json
# compressed_depth_image_transport's config header: int32 format (1 = PNG), float32 depthParam[2].
_COMPRESSED_DEPTH_HEADER = np.array([1], "<i4").tobytes() + np.zeros(2, "<f4").tobytes()
_EVEN_KINDS = ("uyvy", "yuyv", "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8")
MIN_SIZE = (16, 24)  # (height, width): cells of at least 4 x 4 pixels


def check_camera(kind: str, height: int, width: int) -> None:
    """Raise FrtcUserError when ``kind`` is unknown or the size cannot hold the pattern."""
    if kind not in IMAGE_KINDS:
        raise FrtcUserError(f"unknown image kind {kind!r}: choose one of {', '.join(IMAGE_KINDS)}")
    if height < MIN_SIZE[0] or width < MIN_SIZE[1]:
        raise FrtcUserError(f"camera size {height}x{width} is below the minimum {MIN_SIZE}")
    if kind in _EVEN_KINDS and (height % 2 or width % 2):
        raise FrtcUserError(f"{kind} needs an even height and width, got {height}x{width}")


def _bits(index: int) -> list[int]:
    if not 0 <= index <= MAX_INDEX:
        raise FrtcUserError(f"sample index {index} is outside 0..{MAX_INDEX}")
    check = bin(index).count("1") % (1 << CHECK_BITS)
    value = index | (check << INDEX_BITS)
    return [(value >> b) & 1 for b in range(INDEX_BITS + CHECK_BITS)]


@lru_cache(maxsize=64)
def _edges(size: int, parts: int) -> tuple[int, ...]:
    return tuple(round(i * size / parts) for i in range(parts + 1))


def _cell(height: int, width: int, row: int, col: int, inner: bool = False) -> tuple[slice, slice]:
    """Pixel slices of one cell (its middle half when ``inner``)."""
    ys, xs = _edges(height, GRID_ROWS), _edges(width, GRID_COLS)
    y0, y1, x0, x1 = ys[row], ys[row + 1], xs[col], xs[col + 1]
    if inner:
        dy, dx = (y1 - y0) // 4, (x1 - x0) // 4
        y0, y1, x0, x1 = y0 + dy, y1 - dy, x0 + dx, x1 - dx
    return slice(y0, y1), slice(x0, x1)


@lru_cache(maxsize=16)
def _base(height: int, width: int, bgr: bool) -> np.ndarray:
    """The frame with every bit 0 (colour cells, references, LOW bit cells); read-only."""
    img = np.full((height, width, 3), LOW, dtype=np.uint8)
    for name, (r, c) in COLOUR_CELLS.items():
        colour = COLOURS[name]
        img[_cell(height, width, r, c)] = colour[::-1] if bgr else colour
    for r, c in _REFS_HIGH:
        img[_cell(height, width, r, c)] = HIGH
    img.flags.writeable = False
    return img


@lru_cache(maxsize=16)
def _texture(height: int, width: int, amplitude: int) -> np.ndarray:
    """Smooth seeded noise in ``[0, 2·amplitude]``, ``[H, W + 64, 3]`` uint8; read-only."""
    rng = np.random.default_rng(height * 7919 + width)
    white = rng.normal(0.0, 1.0, (height, width + 64, 3)).astype(np.float32)
    noise = np.asarray(cv2.GaussianBlur(white, (0, 0), 1.5), dtype=np.float32)
    noise *= amplitude / max(float(np.abs(noise).max()), 1e-6)
    out = np.clip(np.round(noise + amplitude), 0, 2 * amplitude).astype(np.uint8)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=16)
def _constant(height: int, width: int, value: int) -> np.ndarray:
    """A read-only uint8 ``[H, W, 3]`` frame of one value (cv2 scalars are slow here)."""
    out = np.full((height, width, 3), value, dtype=np.uint8)
    out.flags.writeable = False
    return out


def _paint(out: np.ndarray, index: int, texture: int, bgr: bool) -> np.ndarray:
    """Draw sample ``index`` into ``out`` (uint8 ``[H, W, 3]``, RGB or BGR) in place."""
    height, width = out.shape[:2]
    np.copyto(out, _base(height, width, bgr))
    for bit, value in enumerate(_bits(index)):
        if value:
            r, c = divmod(GRID_COLS + bit, GRID_COLS)
            out[_cell(height, width, r, c)] = HIGH
    if texture:
        if not 0 < texture <= 40:
            raise FrtcUserError(f"texture {texture} must be within 0..40 grey levels")
        shift = index % 64
        noise = _texture(height, width, int(texture))
        cv2.add(out, noise[:, shift : shift + width], dst=out)
        cv2.subtract(out, _constant(height, width, int(texture)), dst=out)
    return out


def render_pattern(index: int, height: int, width: int, texture: int = 0) -> np.ndarray:
    """The RGB frame of sample ``index``: uint8 ``[height, width, 3]``.

    ``texture`` (grey levels, 0..40) overlays smooth noise that drifts 1 px per sample, so
    JPEG sizes and video encoding costs look like a real camera's; decoding is unaffected.
    """
    return _paint(np.empty((height, width, 3), np.uint8), index, texture, bgr=False)


class FrameRenderer:
    """One camera's frames as ROS message fields, drawn into a reused buffer.

    The returned fields may reference that buffer: serialise them before the next call
    (``RecordingWriter.write`` does).
    """

    def __init__(self, height: int, width: int, kind: str, texture: int = 0) -> None:
        check_camera(kind, height, width)
        self.kind, self.texture = kind, texture
        self.bgr = kind in COMPRESSED_KINDS  # JPEG/PNG are encoded from BGR
        self.buffer = np.empty((height, width, 3), np.uint8)

    def __call__(self, index: int) -> tuple[str, dict[str, Any]]:
        """(message type, fields without header) of sample ``index``."""
        frame = _paint(self.buffer, index, self.texture, self.bgr)
        if self.bgr:
            return _compressed(frame, self.kind)
        return encode_frame(frame, self.kind)


def decode_sample_index(image: np.ndarray) -> int:
    """The sample index coded in a frame (RGB/BGR ``[H, W, 3|4]``, grey or depth ``[H, W]``).

    Raises ValueError when the frame does not carry a valid code.
    """
    arr = np.asarray(image)
    grey = arr[..., :3].astype(np.float64).mean(axis=-1) if arr.ndim == 3 else arr.astype(float)
    height, width = grey.shape

    def level(row: int, col: int) -> float:
        return float(grey[_cell(height, width, row, col, inner=True)].mean())

    high = np.mean([level(r, c) for r, c in _REFS_HIGH])
    low = np.mean([level(r, c) for r, c in _REFS_LOW])
    if not high > low:
        raise ValueError(f"no teleop pattern: reference cells read high={high:.1f} low={low:.1f}")
    threshold = (high + low) / 2
    bits = []
    for bit in range(INDEX_BITS + CHECK_BITS):
        r, c = divmod(GRID_COLS + bit, GRID_COLS)
        bits.append(int(level(r, c) > threshold))
    index = sum(b << i for i, b in enumerate(bits[:INDEX_BITS]))
    check = sum(b << i for i, b in enumerate(bits[INDEX_BITS:]))
    if check != bin(index).count("1") % (1 << CHECK_BITS):
        raise ValueError(f"teleop pattern check failed (read index {index}, check {check})")
    return index


def patch_colour(image: np.ndarray, name: str) -> np.ndarray:
    """Mean colour (float ``[3]``, channel order as given) of the red/green/blue cell."""
    arr = np.asarray(image)
    r, c = COLOUR_CELLS[name]
    cell = arr[_cell(arr.shape[0], arr.shape[1], r, c, inner=True)]
    return cell.reshape(-1, arr.shape[2])[:, :3].astype(np.float64).mean(axis=0)


def depth_mm_from_grey(grey: np.ndarray) -> np.ndarray:
    """The depth (mm, float) a grey level maps to in depth frames: ``300 + 10·g``."""
    return 300.0 + 10.0 * grey.astype(np.float64)


def encode_frame(rgb: np.ndarray, kind: str) -> tuple[str, dict[str, Any]]:
    """ROS message type and fields (no header) of an RGB frame in image ``kind``."""
    if kind in COMPRESSED_KINDS:
        return _compressed(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), kind)
    if kind == "compressed_depth":
        return _compressed_depth(rgb)
    return _raw(rgb, kind)


def _compressed(bgr: np.ndarray, kind: str) -> tuple[str, dict[str, Any]]:
    """CompressedImage fields of a BGR frame (the ROS ``format`` string names the layout)."""
    if kind == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {kind} frame")
    fields = {"format": f"rgb8; {kind} compressed bgr8", "data": buf.reshape(-1)}
    return "sensor_msgs/msg/CompressedImage", fields


def _compressed_depth(rgb: np.ndarray) -> tuple[str, dict[str, Any]]:
    """CompressedImage fields of a ROS compressedDepth PNG (16UC1 millimetres)."""
    ok, png = cv2.imencode(".png", _raw_pixels(rgb, "16UC1"), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("OpenCV could not encode a 16-bit PNG")
    data = np.frombuffer(_COMPRESSED_DEPTH_HEADER + png.tobytes(), np.uint8)
    return "sensor_msgs/msg/CompressedImage", {"format": "16UC1; compressedDepth png", "data": data}


def _raw(rgb: np.ndarray, kind: str) -> tuple[str, dict[str, Any]]:
    """Image fields of an RGB frame in a raw encoding."""
    pixels = _raw_pixels(rgb, kind)
    height, width = rgb.shape[:2]
    fields: dict[str, Any] = {
        "height": height,
        "width": width,
        "encoding": kind,
        "is_bigendian": 0,
        "step": pixels.nbytes // height,
        "data": pixels.reshape(-1).view(np.uint8),
    }
    return "sensor_msgs/msg/Image", fields


def _raw_pixels(rgb: np.ndarray, kind: str) -> np.ndarray:
    """Pixel array of a raw encoding, C-contiguous, little endian."""
    if kind == "rgb8":
        return np.ascontiguousarray(rgb)
    conversions = {
        "bgr8": cv2.COLOR_RGB2BGR,
        "rgba8": cv2.COLOR_RGB2RGBA,
        "bgra8": cv2.COLOR_RGB2BGRA,
        "mono8": cv2.COLOR_RGB2GRAY,
    }
    if kind in conversions:
        return cv2.cvtColor(rgb, conversions[kind])
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    if kind == "mono16":
        return grey.astype("<u2") * np.uint16(257)
    if kind == "16UC1":
        return np.round(depth_mm_from_grey(grey)).astype("<u2")
    if kind == "32FC1":
        return (depth_mm_from_grey(grey) / 1000.0).astype("<f4")
    if kind in ("uyvy", "yuyv"):
        return _yuv422(rgb, kind)
    return _bayer(rgb, kind[len("bayer_") : len("bayer_") + 4])


def _yuv422(rgb: np.ndarray, kind: str) -> np.ndarray:
    """Packed YUV 4:2:2 (BT.601, video range): ``uyvy`` = U Y0 V Y1, ``yuyv`` = Y0 U Y1 V."""
    r, g, b = (rgb[..., i].astype(np.float64) for i in range(3))
    y = 16 + 0.257 * r + 0.504 * g + 0.098 * b
    u = 128 - 0.148 * r - 0.291 * g + 0.439 * b
    v = 128 + 0.439 * r - 0.368 * g - 0.071 * b
    u2 = (u[:, 0::2] + u[:, 1::2]) / 2
    v2 = (v[:, 0::2] + v[:, 1::2]) / 2
    y0, y1 = y[:, 0::2], y[:, 1::2]
    order = (u2, y0, v2, y1) if kind == "uyvy" else (y0, u2, y1, v2)
    packed = np.stack(order, axis=-1).reshape(rgb.shape[0], rgb.shape[1], 2)
    return np.clip(np.round(packed), 0, 255).astype(np.uint8)


def _bayer(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """Bayer mosaic, ROS naming: ``pattern`` gives the 2x2 tile from the top-left pixel."""
    channel = {"r": 0, "g": 1, "b": 2}
    out = np.empty(rgb.shape[:2], dtype=np.uint8)
    for pos, letter in enumerate(pattern):
        dy, dx = divmod(pos, 2)
        out[dy::2, dx::2] = rgb[dy::2, dx::2, channel[letter]]
    return out
