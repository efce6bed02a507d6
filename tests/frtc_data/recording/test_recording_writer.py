"""RecordingWriter round trips, read back with the libraries' own readers (not frtc's).

ROS bags through rosbags (AnyReader), MCAP through ``mcap.reader.make_reader`` with the
mcap-ros2 / mcap-ros1 / mcap-protobuf decoders, JSON channels through ``json``.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros1.decoder import DecoderFactory as Ros1Decoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader as Bag1Reader

from frtc_data.errors import FrtcUserError
from frtc_data.recording import RECORDING_FORMATS, RecordingWriter

T0 = 1_700_000_000_000_000_000
CUSTOM_MSG = "float64 level\nstring label\nint32[3] counts\ntime seen\n"
IMAGE = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def _messages() -> list[tuple[str, str, int, dict[str, Any]]]:
    """(topic, msgtype, log_ns, msg) of a small recording with every supported type."""
    out: list[tuple[str, str, int, dict[str, Any]]] = []
    for i in range(3):
        stamp = T0 + i * 10_000_000
        log = stamp + 1_000_000 + i
        header = {"stamp": _stamp(stamp), "frame_id": f"f{i}"}
        out += [
            ("/joints", "sensor_msgs/msg/JointState", log, {
                "header": header, "name": ["a", "b"], "position": [0.5 * i, -1.25],
                "velocity": np.array([1.0, 2.0]), "effort": [],
            }),
            ("/cam/image_raw", "sensor_msgs/msg/Image", log, {
                "header": header, "height": 4, "width": 6, "encoding": "rgb8",
                "step": 18, "data": IMAGE + i,
            }),
            ("/cam/compressed", "sensor_msgs/msg/CompressedImage", log, {
                "header": header, "format": "rgb8; jpeg compressed bgr8",
                "data": bytes([0xFF, 0xD8, i, 7]),
            }),
            ("/note", "std_msgs/msg/String", log, {"data": f"note {i}"}),
            ("/gripper", "std_msgs/msg/Float64MultiArray", log, {
                "layout": {"dim": [{"label": "g", "size": 2, "stride": 2}]},
                "data": [0.25 * i, 1.5],
            }),
            ("/ee_pose", "geometry_msgs/msg/PoseStamped", log, {
                "header": header,
                "pose": {"position": {"x": 1.0 + i, "y": 2.0, "z": 3.0},
                         "orientation": {"w": 1.0}},
            }),
            ("/ee_twist", "geometry_msgs/msg/TwistStamped", log, {
                "header": header, "twist": {"linear": {"x": 0.1 * i}, "angular": {"z": -0.5}},
            }),
            ("/custom", "my_pkg/msg/Level", log, {
                "level": 0.75 + i, "label": "lvl", "counts": [i, 2, 3], "seen": stamp,
            }),
        ]  # fmt: skip
    return out


def _path(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / (
        "rec.bag" if fmt == "ros1" else "rec" if fmt.startswith("ros2") else "rec.mcap"
    )


def _write(path: Path, fmt: str, **kwargs: Any) -> dict[str, int]:
    with RecordingWriter(path, fmt, **kwargs) as writer:
        writer.register_type("my_pkg/msg/Level", CUSTOM_MSG)
        for topic, msgtype, log, msg in _messages():
            writer.write(topic, msgtype, log, msg)
    return writer.counts


def _get(obj: Any, *names: str) -> Any:
    for name in names:
        obj = obj[name] if isinstance(obj, dict) else getattr(obj, name)
    return obj


def _stamp_ns(msg: Any, fmt: str) -> int:
    """Capture stamp in ns, in each format's own layout."""
    if fmt == "mcap-protobuf":
        return msg.timestamp.seconds * 10**9 + msg.timestamp.nanos
    if fmt == "mcap-json":
        return msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"]
    stamp = msg.header.stamp
    if fmt in ("mcap-ros1",):
        return stamp.secs * 10**9 + stamp.nsecs
    return stamp.sec * 10**9 + stamp.nanosec


def _read(path: Path, fmt: str) -> list[tuple[str, str, int, Any]]:
    """(topic, schema/msg type name, log_ns, decoded) with the format's own library."""
    if fmt in ("ros1", "ros2", "ros2-sqlite3"):
        with AnyReader([path]) as reader:
            return [
                (c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()
            ]
    with path.open("rb") as stream:
        if fmt == "mcap-json":
            reader = make_reader(stream)
            return [
                (c.topic, s.name, m.log_time, json.loads(m.data))
                for s, c, m in reader.iter_messages(log_time_order=True)
            ]
        factory = {"mcap": Ros2Decoders, "mcap-ros1": Ros1Decoders}.get(fmt, ProtobufDecoders)
        reader = make_reader(stream, decoder_factories=[factory()])
        return [
            (c.topic, s.name, m.log_time, msg)
            for s, c, m, msg in reader.iter_decoded_messages(log_time_order=True)
        ]


EXPECTED_NAMES = {
    "ros": {"/joints": "sensor_msgs/msg/JointState", "/cam/image_raw": "sensor_msgs/msg/Image",
            "/custom": "my_pkg/msg/Level"},
    "mcap-ros1": {"/joints": "sensor_msgs/JointState", "/cam/image_raw": "sensor_msgs/Image",
                  "/custom": "my_pkg/Level"},
    "mcap-protobuf": {"/joints": "sensor_msgs.JointState", "/cam/image_raw": "foxglove.RawImage",
                      "/cam/compressed": "foxglove.CompressedImage", "/custom": "my_pkg.Level"},
    "mcap-json": {"/joints": "sensor_msgs.JointState", "/cam/image_raw": "foxglove.RawImage",
                  "/cam/compressed": "foxglove.CompressedImage", "/custom": "my_pkg.Level"},
}  # fmt: skip


@pytest.mark.parametrize("fmt", RECORDING_FORMATS)
def test_every_format_round_trips_values_stamps_and_counts(tmp_path: Path, fmt: str) -> None:
    path = _path(tmp_path, fmt)
    counts = _write(path, fmt)
    assert counts == {topic: 3 for topic, *_ in _messages()[:8]}
    got = _read(path, fmt)
    expected = _messages()
    assert len(got) == len(expected)
    by_topic: dict[str, list[tuple[str, int, Any]]] = {}
    for topic, name, log, msg in got:
        by_topic.setdefault(topic, []).append((name, log, msg))
    names = EXPECTED_NAMES.get(fmt, EXPECTED_NAMES["ros"])
    for topic, name in names.items():
        assert {n for n, _, _ in by_topic[topic]} == {name}
    seen: dict[str, int] = {}
    for topic, _, log, msg in expected:
        i = seen[topic] = seen.get(topic, -1) + 1  # the i-th message written on this topic
        _, got_log, decoded = by_topic[topic][i]
        assert got_log == log
        _check_message(topic, msg, decoded, fmt)


def _check_message(topic: str, msg: dict[str, Any], got: Any, fmt: str) -> None:
    flat = fmt in ("mcap-protobuf", "mcap-json")
    if "header" in msg:
        s = msg["header"]["stamp"]
        assert _stamp_ns(got, fmt) == s["sec"] * 10**9 + s["nanosec"]
        frame_id = _get(got, "frame_id") if flat else got.header.frame_id
        assert frame_id == msg["header"]["frame_id"]
    if topic == "/joints":
        assert list(_get(got, "name")) == msg["name"]
        np.testing.assert_array_equal(np.asarray(_get(got, "position")), msg["position"])
        np.testing.assert_array_equal(np.asarray(_get(got, "velocity")), msg["velocity"])
        assert len(_get(got, "effort")) == 0
    elif topic == "/cam/image_raw":
        assert (_get(got, "height"), _get(got, "width"), _get(got, "step")) == (4, 6, 18)
        assert _get(got, "encoding") == "rgb8"
        assert _bytes(_get(got, "data"), fmt) == msg["data"].tobytes()
    elif topic == "/cam/compressed":
        assert _get(got, "format") == ("jpeg" if flat else msg["format"])
        assert _bytes(_get(got, "data"), fmt) == msg["data"]
    elif topic == "/note":
        assert _get(got, "data") == msg["data"]
    elif topic == "/gripper":
        assert list(_get(got, "data")) == msg["data"]
        dim = _get(got, "layout", "dim")[0]
        assert (_get(dim, "label"), _get(dim, "size"), _get(dim, "stride")) == ("g", 2, 2)
    elif topic == "/ee_pose":
        pos, ori = _get(got, "pose", "position"), _get(got, "pose", "orientation")
        assert [_get(pos, k) for k in "xyz"] == [msg["pose"]["position"][k] for k in "xyz"]
        assert [_get(ori, k) for k in "xyzw"] == [0.0, 0.0, 0.0, 1.0]
    elif topic == "/ee_twist":
        assert _get(got, "twist", "linear", "x") == msg["twist"]["linear"]["x"]
        assert _get(got, "twist", "angular", "z") == -0.5
    elif topic == "/custom":
        assert _get(got, "level") == msg["level"]
        assert _get(got, "label") == "lvl"
        assert list(_get(got, "counts")) == msg["counts"]
        assert _time_ns(_get(got, "seen")) == msg["seen"]


def _time_ns(value: Any) -> int:
    """A time field in any format's layout (ROS 2, genpy ROS 1, protobuf, JSON) -> ns."""
    if isinstance(value, dict):
        return value["sec"] * 10**9 + value["nsec"]
    for sec, nsec in (("sec", "nanosec"), ("secs", "nsecs"), ("seconds", "nanos")):
        if hasattr(value, sec):
            return getattr(value, sec) * 10**9 + getattr(value, nsec)
    raise AssertionError(f"not a time: {value!r}")


def _bytes(value: Any, fmt: str) -> bytes:
    if fmt == "mcap-json":
        return base64.b64decode(value)
    if isinstance(value, bytes | bytearray):
        return bytes(value)
    return np.asarray(value, dtype=np.uint8).tobytes()


def test_protobuf_images_use_foxglove_field_numbers(tmp_path: Path) -> None:
    path = _path(tmp_path, "mcap-protobuf")
    _write(path, "mcap-protobuf")
    msgs = {topic: msg for topic, _, _, msg in _read(path, "mcap-protobuf")}
    raw = msgs["/cam/image_raw"].DESCRIPTOR
    numbers = {f.name: f.number for f in raw.fields}
    assert numbers == {"timestamp": 1, "width": 2, "height": 3, "encoding": 4, "step": 5,
                       "data": 6, "frame_id": 7}  # fmt: skip
    assert raw.fields_by_name["timestamp"].message_type.full_name == "google.protobuf.Timestamp"
    compressed = msgs["/cam/compressed"].DESCRIPTOR
    assert {f.name: f.number for f in compressed.fields} == {
        "timestamp": 1, "data": 2, "format": 3, "frame_id": 4,
    }  # fmt: skip
    joints = msgs["/joints"].DESCRIPTOR
    assert joints.fields_by_name["timestamp"].message_type.full_name == "google.protobuf.Timestamp"


def test_json_schemas_mark_base64_data_and_mcap_profiles(tmp_path: Path) -> None:
    for fmt, profile in (("mcap", "ros2"), ("mcap-ros1", "ros1"), ("mcap-json", "")):
        path = tmp_path / f"{fmt}.mcap"
        _write(path, fmt)
        with path.open("rb") as stream:
            reader = make_reader(stream)
            assert reader.get_header().profile == profile
            schemas = {s.name: s for s in reader.get_summary().schemas.values()}
    image = json.loads(schemas["foxglove.RawImage"].data)
    assert image["properties"]["data"]["contentEncoding"] == "base64"
    assert set(image["properties"]["timestamp"]["properties"]) == {"sec", "nsec"}
    assert schemas["foxglove.RawImage"].encoding == "jsonschema"


@pytest.mark.parametrize(("compression", "marker"), [("lz4", b"compression=lz4"),
                                                     ("bz2", b"compression=bz2")])  # fmt: skip
def test_ros1_compressed_chunks_read_back(tmp_path: Path, compression: str, marker: bytes) -> None:
    path = tmp_path / "c.bag"
    _write(path, "ros1", compression=compression)
    assert marker in path.read_bytes()
    assert len(_read(path, "ros1")) == len(_messages())


def test_chunk_size_sets_how_often_chunks_are_written(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "small.bag", "ros1", chunk_size=512) as writer:
        for i in range(200):
            writer.write("/s", "std_msgs/msg/String", 1000 + i, {"data": f"message {i:04d}"})
    with Bag1Reader(tmp_path / "small.bag") as reader:
        assert len(reader.chunk_infos) > 5
        assert [m[1] for m in reader.messages()] == list(range(1000, 1200))
    with pytest.raises(FrtcUserError, match="chunk_size"):
        RecordingWriter(tmp_path / "bad.mcap", "mcap", chunk_size=0)


@pytest.mark.parametrize("compression", [None, "lz4", "zstd"])
def test_mcap_chunk_compression(tmp_path: Path, compression: str | None) -> None:
    path = tmp_path / "c.mcap"
    _write(path, "mcap", compression=compression)
    with path.open("rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert {c.compression for c in chunks} == {compression or ""}
    assert len(_read(path, "mcap")) == len(_messages())


@pytest.mark.parametrize("fmt", RECORDING_FORMATS)
def test_writing_streams_to_disk_before_close(tmp_path: Path, fmt: str) -> None:
    """8 MB of images: most of it must be on disk while the writer is still open."""
    path = _path(tmp_path, fmt)
    image = np.random.default_rng(0).integers(0, 255, 480 * 640 * 3, dtype=np.uint8)
    writer = RecordingWriter(path, fmt, compression=None, chunk_size=1 << 20)
    for i in range(9):
        writer.write("/cam", "sensor_msgs/msg/Image", T0 + i, {
            "height": 480, "width": 640, "encoding": "rgb8", "step": 1920, "data": image,
        })  # fmt: skip
    files = [path] if path.is_file() else list(path.iterdir())
    on_disk = sum(f.stat().st_size for f in files)
    writer.close()
    assert on_disk > 4 * image.nbytes


def test_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="did you mean 'mcap'"):
        RecordingWriter(tmp_path / "a.mcap", "mcapp")
    with pytest.raises(FrtcUserError, match=r"\.bag"):
        RecordingWriter(tmp_path / "a.mcap", "ros1")
    with pytest.raises(FrtcUserError, match="compression"):
        RecordingWriter(tmp_path / "a.bag", "ros1", compression="zstd")
    (tmp_path / "exists.mcap").write_bytes(b"")
    with pytest.raises(FrtcUserError, match="already exists"):
        RecordingWriter(tmp_path / "exists.mcap", "mcap")
    with RecordingWriter(tmp_path / "b.mcap", "mcap") as writer:
        with pytest.raises(FrtcUserError, match=r"no field 'positon'.*did you mean 'position'"):
            writer.write("/j", "sensor_msgs/msg/JointState", 1, {"positon": [1.0]})
        with pytest.raises(FrtcUserError, match=r"no definition.*register_type"):
            writer.write("/x", "my_pkg/msg/Unknown", 1, {})
        writer.write("/s", "std_msgs/String", 1, {"data": "ok"})
        with pytest.raises(FrtcUserError, match="one topic carries one message type"):
            writer.write("/s", "std_msgs/msg/Float64", 2, {"data": 1.0})
        with pytest.raises(FrtcUserError, match="non-negative int"):
            writer.write("/s", "std_msgs/msg/String", -5, {"data": "x"})
        with pytest.raises(FrtcUserError, match="must be a float64"):
            writer.write("/f", "std_msgs/msg/Float64", 3, {"data": "high"})
    assert writer.counts == {"/s": 1}
    with pytest.raises(FrtcUserError, match="already closed"):
        writer.write("/s", "std_msgs/msg/String", 9, {"data": "late"})


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_exception_inside_with_removes_partial_output(tmp_path: Path, fmt: str) -> None:
    path = _path(tmp_path, fmt)
    with pytest.raises(RuntimeError), RecordingWriter(path, fmt) as writer:
        writer.write("/s", "std_msgs/msg/String", 1, {"data": "x"})
        raise RuntimeError("recorder crashed")
    assert not path.exists()


def test_ros1_style_type_names_numpy_log_times_and_int_stamps_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "r.bag"
    with RecordingWriter(path, "ros1") as writer:
        writer.write("/j", "sensor_msgs/JointState", np.int64(5), {"header": {"stamp": T0 + 7}})
    ((topic, msgtype, log, msg),) = _read(path, "ros1")
    assert (topic, msgtype, log) == ("/j", "sensor_msgs/msg/JointState", 5)
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == T0 + 7
