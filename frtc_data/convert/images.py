"""Decode ROS and Foxglove image messages into RGB or depth arrays.

Accepted message types (by the last component of the type name):

- ``CompressedImage`` (``sensor_msgs``, ``foxglove``): JPEG, PNG or WebP payloads, found
  by their magic bytes (the ``format`` string is only consulted for depth), and ROS
  ``compressedDepth`` PNG payloads (12-byte config header, then a PNG).
- ``Image`` (``sensor_msgs``) and ``RawImage`` (``foxglove``): the encodings in
  :data:`RAW_ENCODINGS`, honouring ``step`` (row padding) and ``is_bigendian``.

Payloads are attribute objects (rosbags, mcap decoders, protobuf) or ``dict``s (JSON
channels, ``data`` as base64 text). Colour output is RGB ``uint8 [H, W, 3]`` (mono is
repeated over three channels); depth output is ``uint16 [H, W]`` millimetres.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from frtc_data.errors import FrtcUserError, RecordingError

if TYPE_CHECKING:
    from frtc_data.readers.base import Message


@dataclass(frozen=True)
class _Raw:
    """How one raw encoding is laid out and converted.

    ``channels`` and ``dtype`` describe one pixel; ``cvt`` is the OpenCV conversion to
    RGB (None: already RGB); ``depth`` marks depth encodings; ``pairs`` marks 4:2:2
    encodings, where two neighbouring pixels share one chroma sample.
    """

    channels: int
    dtype: str
    cvt: int | None = None
    depth: bool = False
    pairs: bool = False


# ROS Bayer names give the 2x2 tile from the top-left pixel; OpenCV's Bayer codes name the
# tile starting at the second row's second pixel, so each ROS name maps to the "opposite"
# OpenCV code (as cv_bridge does: bayer_rggb8 -> BayerBG, bayer_bggr8 -> BayerRG, ...).
_BAYER = {
    "rggb": cv2.COLOR_BayerBG2RGB,
    "bggr": cv2.COLOR_BayerRG2RGB,
    "gbrg": cv2.COLOR_BayerGR2RGB,
    "grbg": cv2.COLOR_BayerGB2RGB,
}

RAW_ENCODINGS: dict[str, _Raw] = {
    "rgb8": _Raw(3, "u1"),
    "bgr8": _Raw(3, "u1", cv2.COLOR_BGR2RGB),
    "rgba8": _Raw(4, "u1", cv2.COLOR_RGBA2RGB),
    "bgra8": _Raw(4, "u1", cv2.COLOR_BGRA2RGB),
    "rgb16": _Raw(3, "u2"),
    "bgr16": _Raw(3, "u2", cv2.COLOR_BGR2RGB),
    "rgba16": _Raw(4, "u2", cv2.COLOR_RGBA2RGB),
    "bgra16": _Raw(4, "u2", cv2.COLOR_BGRA2RGB),
    "mono8": _Raw(1, "u1", cv2.COLOR_GRAY2RGB),
    "8uc1": _Raw(1, "u1", cv2.COLOR_GRAY2RGB),
    "8uc3": _Raw(3, "u1", cv2.COLOR_BGR2RGB),
    "8uc4": _Raw(4, "u1", cv2.COLOR_BGRA2RGB),
    "mono16": _Raw(1, "u2", cv2.COLOR_GRAY2RGB),
    "yuv422": _Raw(2, "u1", cv2.COLOR_YUV2RGB_UYVY, pairs=True),
    "uyvy": _Raw(2, "u1", cv2.COLOR_YUV2RGB_UYVY, pairs=True),
    "yuv422_yuy2": _Raw(2, "u1", cv2.COLOR_YUV2RGB_YUYV, pairs=True),
    "yuyv": _Raw(2, "u1", cv2.COLOR_YUV2RGB_YUYV, pairs=True),
    **{f"bayer_{p}8": _Raw(1, "u1", code) for p, code in _BAYER.items()},
    **{f"bayer_{p}16": _Raw(1, "u2", code) for p, code in _BAYER.items()},
    "16uc1": _Raw(1, "u2", depth=True),
    "32fc1": _Raw(1, "f4", depth=True),
}
"""Raw ``Image``/``RawImage`` encodings, keyed by lower-cased name."""

COMPRESSED_FORMATS = ("jpeg", "png", "webp", "compressedDepth png")
"""``CompressedImage`` payloads this module decodes."""

_COMPRESSED_TYPES = ("CompressedImage",)
_RAW_TYPES = ("Image", "RawImage")
_COMPRESSED_DEPTH_HEADER = (
    12  # int32 format + float32 depthParam[2] (compressed_depth_image_transport)
)
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class FrameDataError(FrtcUserError):
    """One message's image data cannot be decoded (empty, torn, corrupt): a damaged frame,
    not a format the decoder lacks; the converter treats it as a dropped frame."""


def decode_image(
    msgtype: str, payload: Any, *, resize: tuple[int, int] | None = None
) -> np.ndarray:
    """Decode one image message.

    Args:
        msgtype: the message type (``sensor_msgs/msg/Image``, ``foxglove.CompressedImage``...).
        payload: the decoded message (attribute object or dict).
        resize: optional ``(h, w)``; colour uses area interpolation, depth nearest
            neighbour (averaging would invent depths between an object and an invalid 0).

    Returns:
        RGB ``uint8 [H, W, 3]`` or depth ``uint16 [H, W]`` (millimetres), C-contiguous and
        owning its memory (never a view of the message's buffer).
    """
    kind = _type_kind(msgtype)
    image = _decode_compressed(payload) if kind == "compressed" else _decode_raw(payload)
    if resize is not None:
        image = resize_image(image, resize)
    if image.base is not None or not image.flags.c_contiguous:
        image = np.array(image, order="C")
    return image


def decode_message(
    message: Message, *, index: int, resize: tuple[int, int] | None = None
) -> np.ndarray:
    """:func:`decode_image` of a recording's message, its errors naming where it is.

    ``index`` is the message's 0-based position among its topic's messages. Errors of the
    message's own decoder pass unchanged (they name the topic already), except past the
    topic's first message: there a message that does not deserialise (torn, cut short) is
    a damaged frame, :class:`FrameDataError` (the first one says whether the definition fits).
    """
    try:
        payload = message.decode()
    except RecordingError as err:
        if index == 0:
            raise
        sec, nsec = divmod(message.log_time_ns, 1_000_000_000)
        where = f"{message.topic} message {index} (log time {sec}.{nsec:09d} s)"
        raise FrameDataError(f"image {where}: {err}") from err
    try:
        return decode_image(message.msgtype, payload, resize=resize)
    except FrtcUserError as err:
        sec, nsec = divmod(message.log_time_ns, 1_000_000_000)
        where = f"{message.topic} message {index} (log time {sec}.{nsec:09d} s)"
        kind = FrameDataError if isinstance(err, FrameDataError) else FrtcUserError
        raise kind(f"image {where}: {err}") from err


def is_depth_image(msgtype: str, payload: Any) -> bool:
    """True when ``decode_image`` returns depth for this message (reads no pixels)."""
    if _type_kind(msgtype) == "compressed":
        return _compressed_is_depth(str(_get(payload, "format") or ""))
    return _raw_spec(payload).depth


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``[H, W, 3]`` colour (area) or ``[H, W]`` depth (nearest) to ``size = (h, w)``."""
    h, w = _check_size(size)
    if image.shape[:2] == (h, w):
        return image
    interpolation = cv2.INTER_NEAREST if image.ndim == 2 else cv2.INTER_AREA
    return cv2.resize(image, (w, h), interpolation=interpolation)


def supported_encodings() -> str:
    """A one-line list of everything :func:`decode_image` accepts (for error messages)."""
    return (
        f"CompressedImage formats {', '.join(COMPRESSED_FORMATS)}; "
        f"Image/RawImage encodings {', '.join(sorted(_display(e) for e in RAW_ENCODINGS))}"
    )


def _display(encoding: str) -> str:
    """ROS spelling of a lower-cased encoding key (``16uc1`` -> ``16UC1``)."""
    return encoding.upper() if encoding[0].isdigit() else encoding


def _type_kind(msgtype: str) -> str:
    name = msgtype.replace("::", "/").split("/")[-1].split(".")[-1]
    if name in _COMPRESSED_TYPES:
        return "compressed"
    if name in _RAW_TYPES:
        return "raw"
    raise FrtcUserError(
        f"message type {msgtype!r} is not an image type: map an image topic of type "
        "sensor_msgs Image/CompressedImage or foxglove RawImage/CompressedImage"
    )


def _decode_compressed(payload: Any) -> np.ndarray:
    fmt = str(_get(payload, "format") or "")
    data = _bytes_of(payload)
    if "compresseddepth" in fmt.lower():
        return _decode_compressed_depth(data, fmt)
    if _compressed_is_depth(fmt):  # image_transport "compressed" PNG of a 16UC1 image
        depth = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
            raise FrameDataError(f"CompressedImage {fmt!r} is not a 16-bit 1-channel PNG")
        return depth
    image = cv2.imdecode(data, cv2.IMREAD_COLOR_RGB) if _is_jpeg(data) else None
    if image is None and (bytes(data[:8]) == _PNG_MAGIC or _is_webp(data)):
        image = _decode_png_like(data)
    if image is None:
        raise FrameDataError(f"cannot decode CompressedImage with format {fmt!r} {_why(data)}")
    return image


def _why(data: np.ndarray) -> str:
    """Why ``imdecode`` failed: no bytes, a damaged payload of a known format, or neither."""
    if data.size == 0:
        return "(0 bytes): the message holds no image data"
    known = "JPEG" if _is_jpeg(data) else "PNG" if bytes(data[:8]) == _PNG_MAGIC else ""
    known = known or ("WebP" if _is_webp(data) else "")
    if known:
        return f"({data.size} bytes): its {known} data is corrupt or truncated"
    return f"({data.size} bytes, not a valid JPEG/PNG/WebP); supported: {supported_encodings()}"


def _compressed_is_depth(fmt: str) -> bool:
    """``compressedDepth`` payloads, and ``"16UC1; png compressed ..."`` (depth kept as PNG)."""
    lowered = fmt.lower()
    return "compresseddepth" in lowered or lowered.split(";")[0].strip() == "16uc1"


def _decode_png_like(data: np.ndarray) -> np.ndarray | None:
    """PNG/WebP of any depth and channel count -> RGB uint8 (16-bit keeps the high byte)."""
    image: np.ndarray | None = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.dtype == np.uint16:
        image = np.right_shift(image, 8).astype(np.uint8)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    codes = {3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}
    return cv2.cvtColor(image, codes[image.shape[2]])


def _decode_compressed_depth(data: np.ndarray, fmt: str) -> np.ndarray:
    """ROS compressedDepth: 12-byte header (format, quantA, quantB) then a 16-bit PNG."""
    original = fmt.split(";")[0].strip().lower()
    if "rvl" in fmt.lower():
        raise FrtcUserError(
            f"compressedDepth RVL payloads (format {fmt!r}) are not supported: "
            "record the depth topic with the png compressedDepth format or as a raw Image"
        )
    start = _COMPRESSED_DEPTH_HEADER
    if bytes(data[start : start + 8]) != _PNG_MAGIC:
        raise FrameDataError(
            f"compressedDepth image (format {fmt!r}) has no PNG after its 12-byte header: "
            "the message is corrupt or uses an unsupported depth codec"
        )
    inv = cv2.imdecode(data[start:], cv2.IMREAD_UNCHANGED)
    if inv is None or inv.ndim != 2 or inv.dtype != np.uint16:
        raise FrameDataError(
            f"compressedDepth image (format {fmt!r}) is not a 16-bit 1-channel PNG"
        )
    if original != "32fc1":
        return inv  # 16UC1: the PNG holds millimetres directly
    quant_a, quant_b = np.frombuffer(data[4:12].tobytes(), dtype="<f4")
    valid = inv > 0
    metres = np.zeros(inv.shape, np.float32)
    metres[valid] = quant_a / (inv[valid].astype(np.float32) - quant_b)
    return _metres_to_mm(metres)


def _decode_raw(payload: Any) -> np.ndarray:
    spec = _raw_spec(payload)
    height, width = int(_get(payload, "height") or 0), int(_get(payload, "width") or 0)
    if height <= 0 or width <= 0:
        raise FrameDataError(
            f"raw image has size {height}x{width}: the message is empty or corrupt"
        )
    if spec.pairs and width % 2:
        raise FrameDataError(
            f"raw {_get(payload, 'encoding')!r} image {height}x{width} has an odd width: 4:2:2 "
            "images need an even width (two pixels share one chroma sample); the message is "
            "corrupt or its encoding is wrong"
        )
    itemsize = np.dtype(spec.dtype).itemsize
    row_bytes = width * spec.channels * itemsize
    step = int(_get(payload, "step") or row_bytes)
    data = _bytes_of(payload)
    if step < row_bytes or data.size < step * (height - 1) + row_bytes:
        raise FrameDataError(
            f"raw {_get(payload, 'encoding')!r} image {height}x{width} needs step >= {row_bytes} "
            f"and {step * (height - 1) + row_bytes} bytes, got step {step} and {data.size} bytes"
        )
    if data.size < step * height:  # last row's padding may be missing
        data = np.concatenate([data, np.zeros(step * height - data.size, np.uint8)])
    rows = data[: step * height].reshape(height, step)[:, :row_bytes]
    big = bool(_get(payload, "is_bigendian"))
    dtype = np.dtype(spec.dtype).newbyteorder(">" if big else "<")
    pixels: np.ndarray = np.ascontiguousarray(rows).view(dtype)
    pixels = pixels.reshape(height, width, spec.channels)
    if spec.depth:
        return _depth_to_mm(pixels[:, :, 0])
    if itemsize == 2:
        pixels = np.right_shift(pixels, 8).astype(np.uint8)
    if spec.channels == 1:
        pixels = pixels[:, :, 0]
    return pixels if spec.cvt is None else _to_rgb(pixels, spec.cvt, _get(payload, "encoding"))


def _to_rgb(pixels: np.ndarray, code: int, encoding: Any) -> np.ndarray:
    """``cv2.cvtColor``, its assertion failures (sizes a conversion rejects) as user errors."""
    try:
        return cv2.cvtColor(pixels, code)
    except cv2.error as err:
        why = str(getattr(err, "err", "") or err).strip().splitlines()[0]
        raise FrameDataError(
            f"cannot convert raw {encoding!r} image {pixels.shape[0]}x{pixels.shape[1]} to RGB "
            f"(OpenCV: {why}): the message is corrupt or its encoding is wrong"
        ) from err


def _raw_spec(payload: Any) -> _Raw:
    encoding = str(_get(payload, "encoding") or "")
    spec = RAW_ENCODINGS.get(encoding.lower())
    if spec is None:
        raise FrtcUserError(
            f"unsupported image encoding {encoding!r}; supported: {supported_encodings()}"
        )
    return spec


def _depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """``uint16`` millimetres pass through; ``float32`` metres become millimetres."""
    if depth.dtype.kind == "u":
        return depth.astype(np.uint16, copy=False)
    return _metres_to_mm(depth.astype(np.float32, copy=False))


def _metres_to_mm(metres: np.ndarray) -> np.ndarray:
    """Metres -> ``uint16`` millimetres; NaN, inf and negatives become 0 (invalid), clipped."""
    mm = np.nan_to_num(metres * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
    return np.rint(np.clip(mm, 0.0, 65535.0)).astype(np.uint16)


def _bytes_of(payload: Any) -> np.ndarray:
    """The ``data`` field as a flat uint8 array (bytes, numpy, list or base64 text)."""
    data = _get(payload, "data")
    if data is None:
        raise FrtcUserError("image message has no 'data' field")
    if isinstance(data, str):
        try:
            data = base64.b64decode(data, validate=False)
        except ValueError as exc:
            raise FrameDataError(f"image 'data' is text but not base64: {exc}") from exc
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8)
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def _is_jpeg(data: np.ndarray) -> bool:
    return data.size > 3 and data[0] == 0xFF and data[1] == 0xD8


def _is_webp(data: np.ndarray) -> bool:
    return bytes(data[:4]) == b"RIFF" and bytes(data[8:12]) == b"WEBP"


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    if len(size) != 2 or any(int(v) != v or v <= 0 for v in size):
        raise FrtcUserError(f"resize must be [height, width] with positive integers, got {size!r}")
    return int(size[0]), int(size[1])


def _get(obj: Any, name: str) -> Any:
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)
