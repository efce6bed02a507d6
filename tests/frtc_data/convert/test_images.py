"""Image decoding: every ROS/Foxglove encoding to RGB uint8 or depth uint16 millimetres."""

from __future__ import annotations

import base64
import re
import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from rosbags.typesys import Stores, get_typestore

from frtc_data.convert.images import decode_image, decode_message, is_depth_image
from frtc_data.errors import FrtcUserError
from frtc_data.readers.base import Message

TYPES = get_typestore(Stores.ROS2_HUMBLE)
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"

# A 4x6 RGB test card: red, green, blue, white, black, grey, yellow, ... in distinct cells.
CARD = np.array(
    [
        [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255], [0, 0, 0], [128, 128, 128]],
        [[255, 255, 0], [0, 255, 255], [255, 0, 255], [10, 20, 30], [200, 100, 50], [1, 2, 3]],
        [[90, 80, 70], [60, 50, 40], [30, 20, 10], [5, 250, 5], [250, 5, 5], [5, 5, 250]],
        [[17, 34, 51], [68, 85, 102], [119, 136, 153], [170, 187, 204], [221, 238, 255], [9, 9, 9]],
    ],
    dtype=np.uint8,
)


def ros_image(pixels: np.ndarray, encoding: str, *, step: int | None = None, big: bool = False):
    """A rosbags ``sensor_msgs/msg/Image`` holding ``pixels`` ([H, W, C] or [H, W]) row-padded."""
    height, width = pixels.shape[:2]
    order = ">" if big else "<"
    raw = pixels.astype(pixels.dtype.newbyteorder(order)).reshape(height, -1).view(np.uint8)
    row = raw.shape[1]
    step = row if step is None else step
    padded = np.full((height, step), 0xAB, np.uint8)
    padded[:, :row] = raw
    header = TYPES.types["std_msgs/msg/Header"](
        stamp=TYPES.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam"
    )
    return TYPES.types[IMAGE](
        header=header,
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=int(big),
        step=step,
        data=padded.reshape(-1),
    )


def ros_compressed(data: bytes, fmt: str):
    header = TYPES.types["std_msgs/msg/Header"](
        stamp=TYPES.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam"
    )
    return TYPES.types[COMPRESSED](header=header, format=fmt, data=np.frombuffer(data, np.uint8))


def encode(ext: str, bgr_or_gray: np.ndarray, *params: int) -> bytes:
    ok, buf = cv2.imencode(ext, bgr_or_gray, list(params))
    assert ok
    return buf.tobytes()


def big_card(scale: int = 16) -> np.ndarray:
    """The card with each cell blown up to ``scale``² pixels (so JPEG keeps flat colours)."""
    return np.repeat(np.repeat(CARD, scale, axis=0), scale, axis=1)


# ---------------------------------------------------------------- compressed


def test_jpeg_compressed_image_is_rgb_in_the_right_order():
    card = big_card()
    jpeg = encode(".jpg", cv2.cvtColor(card, cv2.COLOR_RGB2BGR), cv2.IMWRITE_JPEG_QUALITY, 95)
    out = decode_image(COMPRESSED, ros_compressed(jpeg, "rgb8; jpeg compressed bgr8"))
    assert out.dtype == np.uint8 and out.shape == card.shape
    centres = out[8::16, 8::16].astype(int)
    assert np.abs(centres - CARD.astype(int)).max() <= 12


def test_png_compressed_image_is_exact():
    card = big_card(2)
    png = encode(".png", cv2.cvtColor(card, cv2.COLOR_RGB2BGR))
    out = decode_image(COMPRESSED, ros_compressed(png, "png"))
    np.testing.assert_array_equal(out, card)


def test_grey_and_16_bit_png_become_three_channel_rgb():
    grey = np.arange(48, dtype=np.uint8).reshape(6, 8) * 5
    out = decode_image(COMPRESSED, ros_compressed(encode(".png", grey), "mono8; png compressed"))
    np.testing.assert_array_equal(out, np.repeat(grey[:, :, None], 3, axis=2))
    grey16 = grey.astype(np.uint16) * 256 + 77
    out16 = decode_image(COMPRESSED, ros_compressed(encode(".png", grey16), "mono16; png"))
    np.testing.assert_array_equal(out16[:, :, 1], grey)


def test_format_string_is_not_trusted_over_the_bytes():
    card = big_card(2)
    png = encode(".png", cv2.cvtColor(card, cv2.COLOR_RGB2BGR))
    out = decode_image(COMPRESSED, ros_compressed(png, "jpeg"))
    np.testing.assert_array_equal(out, card)


def test_foxglove_json_compressed_image_with_base64_data():
    card = big_card(2)
    png = encode(".png", cv2.cvtColor(card, cv2.COLOR_RGB2BGR))
    msg = {
        "timestamp": {"sec": 3, "nsec": 4},
        "frame_id": "cam",
        "format": "png",
        "data": base64.b64encode(png).decode(),
    }
    np.testing.assert_array_equal(decode_image("foxglove.CompressedImage", msg), card)


# ---------------------------------------------------------------- raw


@pytest.mark.parametrize(
    ("encoding", "convert"),
    [
        ("rgb8", None),
        ("bgr8", cv2.COLOR_RGB2BGR),
        ("rgba8", cv2.COLOR_RGB2RGBA),
        ("bgra8", cv2.COLOR_RGB2BGRA),
        ("8UC3", cv2.COLOR_RGB2BGR),
    ],
)
@pytest.mark.parametrize("pad", [0, 5])
def test_raw_colour_encodings_are_exact_with_row_padding(encoding, convert, pad):
    src = CARD if convert is None else cv2.cvtColor(CARD, convert)
    step = src.shape[1] * src.shape[2] + pad
    msg = ros_image(src, encoding, step=step)
    out = decode_image(IMAGE, msg)
    np.testing.assert_array_equal(out, CARD)
    assert out.flags.c_contiguous and not np.shares_memory(out, msg.data)


@pytest.mark.parametrize("big", [False, True])
def test_mono8_and_mono16_repeat_over_three_channels(big):
    grey = np.array([[0, 64, 128], [192, 255, 7]], dtype=np.uint8)
    out8 = decode_image(IMAGE, ros_image(grey, "mono8", step=4))
    np.testing.assert_array_equal(out8, np.repeat(grey[:, :, None], 3, axis=2))
    grey16 = grey.astype(np.uint16) * 256 + 200  # the low byte must not leak into the result
    out16 = decode_image(IMAGE, ros_image(grey16, "mono16", step=8, big=big))
    np.testing.assert_array_equal(out16, np.repeat(grey[:, :, None], 3, axis=2))


def yuv422(pairs: list[tuple[int, int, int, int]], layout: str) -> np.ndarray:
    """Rows of macropixels (y0, u, y1, v) packed as UYVY or YUYV -> [H, W, 2] uint8."""
    packed = [(u, y0, v, y1) if layout == "uyvy" else (y0, u, y1, v) for (y0, u, y1, v) in pairs]
    return np.array(packed, np.uint8).reshape(1, 2 * len(pairs), 2)


@pytest.mark.parametrize(
    ("encoding", "layout"),
    [("yuv422", "uyvy"), ("uyvy", "uyvy"), ("yuv422_yuy2", "yuyv"), ("yuyv", "yuyv")],
)
def test_yuv422_layouts_decode_to_known_colours(encoding, layout):
    # BT.601 studio swing: (Y, U, V) = (81, 90, 240) is red, (41, 240, 110) is blue.
    red, blue = (81, 90, 81, 240), (41, 240, 41, 110)
    out = decode_image(IMAGE, ros_image(yuv422([red, blue], layout), encoding)).astype(int)
    assert out.shape == (1, 4, 3)
    assert np.all(np.abs(out[0, :2] - [255, 0, 0]) <= 3)
    assert np.all(np.abs(out[0, 2:] - [0, 0, 255]) <= 3)


def mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """Sample ``rgb`` through a Bayer filter whose top-left 2x2 tile reads ``pattern``."""
    channel = {"r": 0, "g": 1, "b": 2}
    out = np.empty(rgb.shape[:2], rgb.dtype)
    for i, letter in enumerate(pattern):
        dy, dx = divmod(i, 2)
        out[dy::2, dx::2] = rgb[dy::2, dx::2, channel[letter]]
    return out


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns_use_ros_names(pattern):
    colour = np.array([200, 120, 40], np.uint8)
    scene = np.broadcast_to(colour, (8, 10, 3)).copy()
    out = decode_image(IMAGE, ros_image(mosaic(scene, pattern), f"bayer_{pattern}8"))
    np.testing.assert_array_equal(out[2:-2, 2:-2], scene[2:-2, 2:-2])


def test_bayer_16_bit_keeps_the_high_byte():
    colour = np.array([200, 120, 40], np.uint16) * 256 + 99
    scene = np.broadcast_to(colour, (8, 10, 3)).copy()
    out = decode_image(IMAGE, ros_image(mosaic(scene, "bggr"), "bayer_bggr16"))
    np.testing.assert_array_equal(out[3, 4], [200, 120, 40])


def first_pr2_frame(bag: Path) -> Any:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/wide_stereo/left/image_raw"]
        for conn, _, raw in reader.messages(connections=conns):
            return conn.msgtype, reader.deserialize(raw, conn.msgtype)
    raise AssertionError("no image in the PR2 bag")


def test_real_pr2_bayer_frame_has_yellow_lights_and_no_colour_cast(conformance_dir):
    msgtype, msg = first_pr2_frame(conformance_dir / "jsk" / "test-button-light.bag")
    assert msg.encoding == "bayer_bggr8"
    rgb = decode_image(msgtype, msg).astype(float)
    assert rgb.shape == (480, 640, 3)
    luma = rgb.mean(axis=2)
    lights = rgb[luma > np.percentile(luma, 99.5)].mean(axis=0)  # the lit buttons: yellow
    red, green, blue = lights
    assert red > 1.4 * blue and green > 1.4 * blue and abs(red - green) < 0.15 * red
    panel = np.median(rgb.reshape(-1, 3), axis=0)  # the dim grey panel: no green/purple cast
    assert abs(panel[1] - (panel[0] + panel[2]) / 2) < 0.2 * panel.mean() + 1


# ---------------------------------------------------------------- depth


@pytest.mark.parametrize("big", [False, True])
def test_depth_16uc1_is_millimetres_unchanged(big):
    depth = np.array([[0, 1, 500], [1000, 4095, 65535]], np.uint16)
    msg = ros_image(depth, "16UC1", step=8, big=big)
    assert is_depth_image(IMAGE, msg)
    out = decode_image(IMAGE, msg)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth)


def test_depth_32fc1_metres_become_millimetres_and_invalid_is_zero():
    metres = np.array([[0.0, 0.0005, 1.2344], [np.nan, np.inf, -1.0]], np.float32)
    out = decode_image(IMAGE, ros_image(metres, "32FC1"))
    np.testing.assert_array_equal(out, [[0, 0, 1234], [0, 0, 0]])
    far = decode_image(IMAGE, ros_image(np.array([[70.0]], np.float32), "32FC1"))
    assert far[0, 0] == 65535


def compressed_depth(png: bytes, quant_a: float = 0.0, quant_b: float = 0.0) -> bytes:
    return struct.pack("<iff", 0, quant_a, quant_b) + png


def test_compressed_depth_16uc1_png():
    depth = (np.arange(30, dtype=np.uint16).reshape(5, 6) * 997) % 20000
    payload = compressed_depth(encode(".png", depth))
    msg = ros_compressed(payload, "16UC1; compressedDepth png")
    assert is_depth_image(COMPRESSED, msg)
    np.testing.assert_array_equal(decode_image(COMPRESSED, msg), depth)


def test_compressed_depth_32fc1_inverse_depth_quantisation():
    # compressed_depth_image_transport: A = q(q+1), B = 1 - A/depth_max, code = A/depth + B.
    q, depth_max = 100.0, 10.0
    quant_a, quant_b = q * (q + 1.0), 1.0 - q * (q + 1.0) / depth_max
    metres = np.array([[0.5, 1.0, 2.0], [3.25, 0.0, 7.5]], np.float32)
    codes = np.where(metres > 0, quant_a / np.maximum(metres, 1e-6) + quant_b, 0)
    png = encode(".png", np.rint(codes).astype(np.uint16))
    out = decode_image(
        COMPRESSED,
        ros_compressed(compressed_depth(png, quant_a, quant_b), "32FC1; compressedDepth png"),
    )
    expected = np.rint(metres * 1000)
    assert out[1, 1] == 0
    assert np.all(np.abs(out.astype(float) - expected) <= 0.01 * expected + 1)


def test_png_compressed_16uc1_stays_depth():
    depth = np.array([[0, 700, 1500], [65535, 3, 4000]], np.uint16)
    msg = ros_compressed(encode(".png", depth), "16UC1; png compressed mono16")
    assert is_depth_image(COMPRESSED, msg)
    out = decode_image(COMPRESSED, msg)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth)


def test_compressed_depth_without_png_is_a_user_error():
    msg = ros_compressed(b"\x00" * 40, "16UC1; compressedDepth")
    with pytest.raises(FrtcUserError, match="compressedDepth"):
        decode_image(COMPRESSED, msg)


# ---------------------------------------------------------------- foxglove protobuf


def foxglove_raw_image_class():
    """``foxglove.RawImage`` with Foxglove's field numbers, built from a descriptor."""
    pool = descriptor_pool.DescriptorPool()
    ts = descriptor_pb2.FileDescriptorProto(name="ts.proto", package="google.protobuf")
    stamp = ts.message_type.add(name="Timestamp")
    for number, name in ((1, "seconds"), (2, "nanos")):
        kind = descriptor_pb2.FieldDescriptorProto.TYPE_INT64 if number == 1 else 5
        stamp.field.add(name=name, number=number, type=kind, label=1)
    pool.Add(ts)
    fd = descriptor_pb2.FileDescriptorProto(
        name="RawImage.proto", package="foxglove", dependency=["ts.proto"]
    )
    msg = fd.message_type.add(name="RawImage")
    t = descriptor_pb2.FieldDescriptorProto
    fields = [
        (1, "timestamp", t.TYPE_MESSAGE),
        (7, "frame_id", t.TYPE_STRING),
        (2, "width", t.TYPE_FIXED32),
        (3, "height", t.TYPE_FIXED32),
        (4, "encoding", t.TYPE_STRING),
        (5, "step", t.TYPE_FIXED32),
        (6, "data", t.TYPE_BYTES),
    ]
    for number, name, kind in fields:
        field = msg.field.add(name=name, number=number, type=kind, label=1)
        if kind == t.TYPE_MESSAGE:
            field.type_name = ".google.protobuf.Timestamp"
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.RawImage"))


def test_foxglove_protobuf_raw_image_bgr8_with_padding():
    cls = foxglove_raw_image_class()
    bgr = cv2.cvtColor(CARD, cv2.COLOR_RGB2BGR)
    step = 6 * 3 + 2
    rows = np.zeros((4, step), np.uint8)
    rows[:, :18] = bgr.reshape(4, 18)
    msg = cls(width=6, height=4, encoding="bgr8", step=step, data=rows.tobytes())
    parsed = cls.FromString(msg.SerializeToString())
    np.testing.assert_array_equal(decode_image("foxglove.RawImage", parsed), CARD)


def test_foxglove_json_raw_image_mono8():
    grey = np.array([[1, 2], [3, 4]], np.uint8)
    msg = {
        "width": 2,
        "height": 2,
        "encoding": "mono8",
        "step": 2,
        "data": base64.b64encode(grey.tobytes()).decode(),
    }
    np.testing.assert_array_equal(decode_image("foxglove.RawImage", msg)[:, :, 2], grey)


# ---------------------------------------------------------------- resize


def test_resize_uses_area_interpolation_for_colour():
    card = big_card(4)  # 16x24
    out = decode_image(IMAGE, ros_image(card, "rgb8"), resize=(4, 6))
    np.testing.assert_array_equal(out, CARD)
    halves = np.zeros((2, 4, 3), np.uint8)
    halves[:, 1::2] = 200
    avg = decode_image(IMAGE, ros_image(halves, "rgb8"), resize=(1, 2))
    np.testing.assert_array_equal(avg, np.full((1, 2, 3), 100))


def test_resize_of_depth_never_invents_depths():
    depth = np.array([[0, 3000], [3000, 0]], np.uint16).repeat(2, 0).repeat(2, 1)
    out = decode_image(IMAGE, ros_image(depth, "16UC1"), resize=(2, 2))
    assert out.dtype == np.uint16 and set(np.unique(out)) <= {0, 3000}


def test_bad_resize_is_a_user_error():
    with pytest.raises(FrtcUserError, match="resize"):
        decode_image(IMAGE, ros_image(CARD, "rgb8"), resize=(0, 10))


# ---------------------------------------------------------------- errors


def test_unknown_encoding_names_it_and_lists_the_supported_ones():
    msg = ros_image(CARD, "rgb8")
    msg.encoding = "nv12"
    with pytest.raises(FrtcUserError, match=r"'nv12'.*supported.*16UC1.*bayer_bggr8.*rgb8"):
        decode_image(IMAGE, msg)


def test_truncated_raw_data_is_a_user_error():
    msg = ros_image(CARD, "rgb8")
    msg.data = msg.data[:-10]
    with pytest.raises(FrtcUserError, match="bytes"):
        decode_image(IMAGE, msg)


def test_corrupt_compressed_data_is_a_user_error():
    with pytest.raises(FrtcUserError, match="cannot decode CompressedImage"):
        decode_image(COMPRESSED, ros_compressed(b"\xff\xd8garbage" * 3, "jpeg"))


@pytest.mark.parametrize("encoding", ["yuv422", "uyvy", "yuyv", "yuv422_yuy2"])
def test_odd_width_4_2_2_is_a_user_error_naming_encoding_and_width(encoding):
    msg = ros_image(np.zeros((2, 3, 2), np.uint8), encoding)
    with pytest.raises(FrtcUserError, match=rf"'{encoding}' image 2x3 has an odd width.*even"):
        decode_image(IMAGE, msg)


@pytest.mark.parametrize(("height", "width"), [(1, 1), (3, 5), (5, 2)])
def test_odd_sized_bayer_still_decodes(height, width):
    out = decode_image(IMAGE, ros_image(np.full((height, width), 90, np.uint8), "bayer_rggb8"))
    assert out.shape == (height, width, 3) and out.dtype == np.uint8


def test_an_opencv_conversion_failure_is_a_user_error(monkeypatch):
    def refuse(*_args):
        raise cv2.error("OpenCV(4) x.hpp:1: error: (-215:Assertion failed) scn == 3")

    monkeypatch.setattr(cv2, "cvtColor", refuse)
    with pytest.raises(FrtcUserError, match=r"cannot convert raw 'bgr8' image 4x6 to RGB"):
        decode_image(IMAGE, ros_image(CARD, "bgr8"))


@pytest.mark.parametrize(
    ("data", "said"),
    [
        (encode(".jpg", CARD)[:40], r"\(40 bytes\): its JPEG data is corrupt or truncated"),
        (b"", r"\(0 bytes\): the message holds no image data"),
        (b"garbage!" * 4, r"not a valid JPEG/PNG/WebP\); supported"),
    ],
)
def test_a_message_that_does_not_decode_names_topic_index_and_log_time(data, said):
    msg = Message(
        "/cam",
        COMPRESSED,
        1_700_000_001_250_000_000,
        b"",
        lambda _raw: ros_compressed(data, "jpeg"),
    )
    with pytest.raises(FrtcUserError) as caught:
        decode_message(msg, index=7)
    text = str(caught.value)
    assert text.startswith("image /cam message 7 (log time 1700000001.250000000 s): cannot decode")
    assert re.search(said, text)


def test_decode_message_returns_the_decoded_image():
    msg = Message("/cam", IMAGE, 5, b"", lambda _raw: ros_image(CARD, "rgb8"))
    np.testing.assert_array_equal(decode_message(msg, index=0), CARD)


def test_non_image_type_is_a_user_error():
    with pytest.raises(FrtcUserError, match="not an image type"):
        decode_image("sensor_msgs/msg/JointState", {"position": [1.0]})
