"""The synthetic teleop factory: its truth is exact, its content the same in every format,
and its frames say which sample they are after any image codec and a resize."""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros1.decoder import DecoderFactory as Ros1Decoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from rosbags.highlevel import AnyReader

from frtc_data.errors import FrtcUserError
from frtc_data.recording import RECORDING_FORMATS
from frtc_data.testing import (
    IMAGE_KINDS,
    ArmSpec,
    CameraSpec,
    TeleopSpec,
    decode_sample_index,
    patch_colour,
    recording_path,
    standard_spec,
    teleop_mapping,
    write_teleop_recording,
)
from frtc_data.testing.teleop import StreamTruth, build_truth, joint_trajectory
from frtc_data.testing.teleop_images import (
    DEPTH_KINDS,
    HIGH,
    LOW,
    FrameRenderer,
    depth_mm_from_grey,
    encode_frame,
    render_pattern,
)

NS = 1_000_000_000
# ROS Bayer names -> OpenCV codes, as cv_bridge maps them (independent of frtc's decoder).
CV_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2RGB,
    "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGR2RGB,
    "bayer_grbg8": cv2.COLOR_BayerGB2RGB,
}
COLOUR_KINDS = ("jpeg", "png", "rgb8", "bgr8", "rgba8", "bgra8", "uyvy", "yuyv", *CV_BAYER)


def _to_rgb(msgtype: str, fields: dict[str, Any]) -> np.ndarray:
    """Decode an encoded frame with OpenCV only: RGB ``[H, W, 3]`` or depth/mono ``[H, W]``."""
    data = np.asarray(fields["data"], dtype=np.uint8)
    if msgtype.endswith("CompressedImage") and "compressedDepth" in fields.get("format", ""):
        assert data[:4].view("<i4")[0] == 1  # config header: PNG, then two float32 params
        return cv2.imdecode(data[12:], cv2.IMREAD_UNCHANGED)
    if msgtype.endswith("CompressedImage"):
        return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    h, w, enc = fields["height"], fields["width"], fields["encoding"]
    if enc in ("rgb8", "bgr8", "rgba8", "bgra8"):
        img = data.reshape(h, w, len(enc) - 1)
        code = {"rgb8": None, "bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB,
                "bgra8": cv2.COLOR_BGRA2RGB}[enc]  # fmt: skip
        return img if code is None else cv2.cvtColor(img, code)
    if enc in ("uyvy", "yuyv"):
        code = cv2.COLOR_YUV2RGB_UYVY if enc == "uyvy" else cv2.COLOR_YUV2RGB_YUYV
        return cv2.cvtColor(data.reshape(h, w, 2), code)
    if enc in CV_BAYER:
        return cv2.cvtColor(data.reshape(h, w), CV_BAYER[enc])
    dtype = {"mono8": "<u1", "mono16": "<u2", "16UC1": "<u2", "32FC1": "<f4"}[enc]
    return data.view(dtype).reshape(h, w)


@pytest.mark.parametrize("kind", IMAGE_KINDS)
def test_every_image_kind_codes_its_index_and_colour_order(kind: str) -> None:
    for index in (0, 1, 777, 40_000):
        msgtype, fields = encode_frame(render_pattern(index, 96, 128), kind)
        image = _to_rgb(msgtype, fields)
        assert decode_sample_index(image) == index
        small = cv2.resize(image, (64, 48), interpolation=cv2.INTER_AREA)
        assert decode_sample_index(small) == index
    if kind in COLOUR_KINDS:
        red = patch_colour(image, "red")
        assert red[0] > 180 and red[1] < 70 and red[2] < 70, red
        assert patch_colour(image, "blue")[2] > 180


def test_index_survives_jpeg_and_a_resize_from_480x640() -> None:
    rgb = render_pattern(12_345, 480, 640)
    ok, jpeg = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 50]
    )
    assert ok
    decoded = cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    small = cv2.resize(decoded, (320, 240), interpolation=cv2.INTER_AREA)
    assert decode_sample_index(small) == 12_345
    assert decode_sample_index(cv2.cvtColor(small, cv2.COLOR_RGB2BGR)) == 12_345


def test_textured_frames_decode_and_compress_like_a_camera() -> None:
    render = FrameRenderer(480, 640, "jpeg", texture=20)
    sizes = []
    for index in (3, 4000):
        _, fields = render(index)
        sizes.append(fields["data"].size)
        image = _to_rgb("CompressedImage", fields)
        small = cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA)
        assert decode_sample_index(small) == index
        assert patch_colour(image, "red")[0] > 170
    flat = FrameRenderer(480, 640, "jpeg")(3)[1]["data"].size
    assert min(sizes) > 3 * flat


@pytest.mark.parametrize("kind", ["png", "bgr8", "mono16"])
def test_renderer_matches_render_then_encode(kind: str) -> None:
    render = FrameRenderer(48, 64, kind)
    for index in (9, 10):  # the reused buffer must not leak the previous frame
        _, fields = render(index)
        _, expected = encode_frame(render_pattern(index, 48, 64), kind)
        got = _to_rgb("CompressedImage" if kind == "png" else "Image", fields)
        want = _to_rgb("CompressedImage" if kind == "png" else "Image", expected)
        np.testing.assert_array_equal(got, want)


def test_depth_frames_use_the_documented_millimetre_mapping() -> None:
    msgtype, fields = encode_frame(render_pattern(5, 48, 64), "16UC1")
    depth = _to_rgb(msgtype, fields)
    assert set(np.unique(depth)) >= {round(float(depth_mm_from_grey(np.array(HIGH)))),
                                     round(float(depth_mm_from_grey(np.array(LOW))))}  # fmt: skip
    _, fields32 = encode_frame(render_pattern(5, 48, 64), "32FC1")
    metres = np.asarray(fields32["data"]).view("<f4").reshape(48, 64)
    np.testing.assert_allclose(metres * 1000.0, depth, atol=0.51)
    assert "16UC1" in DEPTH_KINDS


def test_compressed_depth_is_a_16bit_png_in_ros_formats_only(tmp_path: Path) -> None:
    msgtype, fields = encode_frame(render_pattern(5, 48, 64), "compressed_depth")
    assert fields["format"] == "16UC1; compressedDepth png"
    _, raw = encode_frame(render_pattern(5, 48, 64), "16UC1")
    np.testing.assert_array_equal(_to_rgb(msgtype, fields), _to_rgb("Image", raw))
    spec = standard_spec(duration_s=0.2, cameras=(CameraSpec("d", 48, 64, "compressed_depth"),))
    truth = write_teleop_recording(recording_path(tmp_path, "ros1"), "ros1", spec)
    assert "/d/depth/image_raw/compressedDepth" in truth.streams
    with pytest.raises(FrtcUserError, match="only in the ROS formats"):
        write_teleop_recording(recording_path(tmp_path, "mcap-json"), "mcap-json", spec)


def test_decoding_rejects_frames_without_the_code() -> None:
    with pytest.raises(ValueError, match="no teleop pattern"):
        decode_sample_index(np.full((48, 64, 3), 128, np.uint8))
    corrupt = render_pattern(6, 48, 64)  # flip bit 0 (cell row 1, col 0) but not the check
    corrupt[12:24, 0:10] = HIGH if corrupt[18, 5, 0] == LOW else LOW
    with pytest.raises(ValueError, match="check failed"):
        decode_sample_index(corrupt)


def test_truth_timing_follows_the_spec() -> None:
    spec = standard_spec(duration_s=1.0, log_jitter_s=0.004, header_log_skew_s=0.02)
    truth = build_truth(spec, "mcap", Path("unused.mcap"))
    cam, arm = truth["/front/image_raw/compressed"], truth["/follower/joint_states"]
    assert len(cam) == 30 and len(arm) == 100
    for stream in (cam, arm):
        period = NS / (30 if stream is cam else 100)
        np.testing.assert_allclose(np.diff(stream.header_ns), period, atol=1)
        assert 0 <= stream.header_ns[0] - spec.start_s * NS < period
        lag = stream.log_ns - stream.header_ns - 0.02 * NS
        assert lag.min() >= 0 and lag.max() <= 0.004 * NS
        assert np.all(np.diff(stream.log_ns) >= 0)
    late = build_truth(standard_spec(camera_extra_skew_s=0.03), "mcap", Path("unused.mcap"))
    cam_late = late["/front/image_raw/compressed"]
    assert (cam_late.log_ns - cam_late.header_ns).min() >= 0.035 * NS
    joints = late["/follower/joint_states"]
    assert (joints.log_ns - joints.header_ns).max() <= 0.007 * NS
    leader = truth["/leader/joint_states"]
    assert leader.position is not None and leader.position.shape == (100, 6)
    assert arm.joint_names[0] == "follower_joint_0"


def test_follower_is_the_leader_lagged() -> None:
    spec = standard_spec(follower_lag_s=0.1)
    follower, leader = spec.arms
    stamps = np.array([spec.start_s * NS + 0.5 * NS], dtype=np.int64)
    lagged = stamps - int(0.1 * NS)
    np.testing.assert_allclose(
        joint_trajectory(spec, follower, stamps)[0], joint_trajectory(spec, leader, lagged)[0]
    )


def test_out_of_order_and_duplicate_options() -> None:
    spec = standard_spec(out_of_order=3, duplicates=2, seed=4)
    truth = build_truth(spec, "mcap", Path("unused.mcap"))
    for topic in ("/front/image_raw/compressed", "/leader/joint_states"):
        stream = truth[topic]
        steps = np.diff(stream.header_ns)
        assert int((steps < 0).sum()) == 3
        assert int((steps == 0).sum()) == 2
        assert int((np.diff(stream.log_ns) == 0).sum()) == 2  # duplicates share the log time
        assert np.all(np.diff(stream.log_ns) >= 0)


def test_select_takes_the_latest_stamp_at_or_before_each_tick() -> None:
    stream = StreamTruth(
        "/x", "t", "arm",
        header_ns=np.array([10, 30, 20, 40, 40]), log_ns=np.arange(5), sample=np.arange(5),
    )  # fmt: skip
    ticks = np.array([5, 10, 19, 20, 29, 30, 39, 45])
    assert stream.select(ticks).tolist() == [-1, 0, 0, 2, 2, 1, 1, 4]
    assert stream.select(np.array([0, 2]), clock="log").tolist() == [0, 2]


def test_tick_grid_spans_the_common_interval() -> None:
    truth = build_truth(standard_spec(), "mcap", Path("unused.mcap"))
    topics = ["/front/image_raw/compressed", "/wrist/image_raw", "/follower/joint_states"]
    ticks = truth.tick_grid(30, topics)
    first = max(int(truth[t].header_ns.min()) for t in topics)
    last = min(int(truth[t].header_ns.max()) for t in topics)
    assert ticks[0] == first and ticks[-1] <= last < ticks[-1] + NS // 30 + 1
    assert ticks[10] - ticks[0] == round(10 * NS / 30)


def test_mapping_parses_with_the_converter_schema() -> None:
    mapping_mod = pytest.importorskip("frtc_data.convert.mapping")
    spec = standard_spec(episode_starts_s=(0.0, 1.0))
    parsed = mapping_mod.parse_mapping(teleop_mapping(spec, fps=15, resize=(24, 32)))
    assert parsed.fps == 15
    assert parsed.feature("observation.images.front").sources[0].resize == (24, 32)
    assert parsed.feature("action").sources[0].topic == "/leader/joint_states"
    assert parsed.episodes is not None and parsed.episodes.split_on == "/episode_marker"


def test_spec_validation() -> None:
    with pytest.raises(FrtcUserError, match="unknown image kind"):
        CameraSpec("c", 48, 64, "jpg")
    with pytest.raises(FrtcUserError, match="even"):
        CameraSpec("c", 47, 64, "bayer_rggb8")
    with pytest.raises(FrtcUserError, match="distinct"):
        TeleopSpec(arms=(ArmSpec("a"), ArmSpec("a", role="action")))


def _read_back(path: Path, fmt: str) -> list[tuple[str, int, int | None, Any]]:
    """(topic, log_ns, capture stamp ns or None, decoded) with the libraries' own readers."""
    out: list[tuple[str, int, int | None, Any]] = []
    if fmt in ("ros1", "ros2", "ros2-sqlite3"):
        with AnyReader([path]) as reader:
            for conn, log, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                header = getattr(msg, "header", None)
                stamp = None if header is None else header.stamp.sec * NS + header.stamp.nanosec
                out.append((conn.topic, log, stamp, msg))
        return out
    with path.open("rb") as stream:
        if fmt == "mcap-json":
            for _, ch, m in make_reader(stream).iter_messages(log_time_order=True):
                msg = json.loads(m.data)
                ts = msg.get("timestamp")
                stamp = None if ts is None else ts["sec"] * NS + ts["nsec"]
                out.append((ch.topic, m.log_time, stamp, msg))
            return out
        factory = {"mcap": Ros2Decoders, "mcap-ros1": Ros1Decoders}.get(fmt, ProtobufDecoders)
        reader = make_reader(stream, decoder_factories=[factory()])
        for _, ch, m, msg in reader.iter_decoded_messages(log_time_order=True):
            out.append((ch.topic, m.log_time, _mcap_stamp(msg, fmt), msg))
    return out


def _mcap_stamp(msg: Any, fmt: str) -> int | None:
    if fmt == "mcap-protobuf":
        ts = getattr(msg, "timestamp", None)
        return None if ts is None else ts.seconds * NS + ts.nanos
    header = getattr(msg, "header", None)
    if header is None:
        return None
    stamp = header.stamp
    return stamp.secs * NS + stamp.nsecs if fmt == "mcap-ros1" else stamp.sec * NS + stamp.nanosec


def _frame(msg: Any, fmt: str, kind: str) -> np.ndarray:
    def get(name: str) -> Any:
        return msg[name] if isinstance(msg, dict) else getattr(msg, name)

    data = get("data")
    data = base64.b64decode(data) if fmt == "mcap-json" else data
    fields = {"data": np.frombuffer(bytes(data), np.uint8)}
    if kind in ("jpeg", "png"):
        return _to_rgb("CompressedImage", fields)
    fields.update(height=get("height"), width=get("width"), encoding=get("encoding"))
    return _to_rgb("Image", fields)


@pytest.mark.parametrize("fmt", RECORDING_FORMATS)
def test_same_content_in_every_format(tmp_path: Path, fmt: str) -> None:
    spec = standard_spec(
        duration_s=0.5,
        cameras=(CameraSpec("front", 48, 64, "jpeg"), CameraSpec("side", 48, 64, "bayer_bggr8")),
        episode_starts_s=(0.0, 0.25),
        out_of_order=1,
        duplicates=1,
    )
    truth = write_teleop_recording(recording_path(tmp_path, fmt), fmt, spec)
    got = _read_back(truth.path, fmt)
    assert len(got) == truth.message_count
    kinds = {c.resolved_topic: c.kind for c in spec.cameras}
    for topic, stream in truth.streams.items():
        rows = [g for g in got if g[0] == topic]
        assert [r[1] for r in rows] == stream.log_ns.tolist(), topic
        if stream.kind == "marker":
            texts = [r[3]["data"] if isinstance(r[3], dict) else r[3].data for r in rows]
            assert texts == stream.texts
            continue
        assert [r[2] for r in rows] == stream.header_ns.tolist(), topic
        if stream.kind == "arm":
            assert stream.position is not None
            for row, expected in zip(rows, stream.position, strict=True):
                pos = row[3]["position"] if isinstance(row[3], dict) else row[3].position
                np.testing.assert_array_equal(np.asarray(pos, np.float64), expected)
        else:
            decoded = [decode_sample_index(_frame(r[3], fmt, kinds[topic])) for r in rows]
            assert decoded == stream.sample.tolist(), topic


def test_threaded_rendering_writes_the_same_bytes(tmp_path: Path) -> None:
    cameras = (CameraSpec("a", 48, 64, "jpeg"), CameraSpec("b", 48, 64, "rgb8"),
               CameraSpec("c", 48, 64, "png", texture=10))  # fmt: skip
    spec = standard_spec(duration_s=0.5, cameras=cameras, duplicates=1, out_of_order=1)
    one = write_teleop_recording(tmp_path / "one.mcap", "mcap", spec, workers=1)
    three = write_teleop_recording(tmp_path / "three.mcap", "mcap", spec, workers=3)
    assert one.message_count == three.message_count > 0
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "three.mcap").read_bytes()
