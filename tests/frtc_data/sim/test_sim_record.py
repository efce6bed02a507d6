"""record-sim: real-rig topic layout, exact capture stamps, jittered log times, CLI errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim import INITIAL_STATE_NAMES, SimConfig
from frtc_data.sim.record import (
    BASE_TIME_NS,
    CAMERA_TOPICS,
    FOLLOWER_TOPIC,
    INITIAL_STATE_TOPIC,
    LEADER_TOPIC,
    SUCCESS_TOPIC,
    episode_path,
    record_episode,
)

SMALL = SimConfig(image_size=(32, 40))


def _read_mcap(path: Path) -> dict[str, list[tuple[int, int, object]]]:
    """topic -> [(log_time, header stamp ns or -1, decoded message)] in file order."""
    out: dict[str, list[tuple[int, int, object]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            header = getattr(decoded, "header", None)
            stamp = -1 if header is None else header.stamp.sec * 10**9 + header.stamp.nanosec
            out.setdefault(channel.topic, []).append((message.log_time, stamp, decoded))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, dict]:
    path = episode_path(tmp_path_factory.mktemp("rec"), "mcap", 0)
    record = record_episode(path, "mcap", seed=0, index=0, config=SMALL)
    return record, _read_mcap(path)


def test_topics_types_and_rates(recorded: tuple) -> None:
    record, topics = recorded
    steps = record.frames - 1
    assert record.success
    for topic in CAMERA_TOPICS.values():
        assert len(topics[topic]) == record.frames
    assert len(topics[SUCCESS_TOPIC]) == record.frames
    joint_samples = steps * 100 // 30 + 1  # 100 Hz from t=0 to the last tick inclusive
    assert len(topics[FOLLOWER_TOPIC]) == len(topics[LEADER_TOPIC]) == joint_samples
    assert len(topics[INITIAL_STATE_TOPIC]) == 1
    follower = topics[FOLLOWER_TOPIC][5][2]
    assert list(follower.name) == ["shoulder", "elbow", "lift", "wrist"]
    assert len(follower.velocity) == 4 and len(follower.effort) == 4


def test_capture_stamps_are_exact_and_log_times_later(recorded: tuple) -> None:
    _, topics = recorded
    cam = topics[CAMERA_TOPICS["scene"]]
    stamps = np.array([s for _, s, _ in cam]) - BASE_TIME_NS
    np.testing.assert_array_equal(stamps, [round(k * 1e9 / 30) for k in range(len(cam))])
    joints = np.array([s for _, s, _ in topics[FOLLOWER_TOPIC]]) - BASE_TIME_NS
    np.testing.assert_array_equal(joints, np.arange(len(joints)) * 10_000_000)
    cam_latency = np.array([log - s for log, s, _ in cam]) * 1e-9
    assert cam_latency.min() > 0.005 and cam_latency.max() < 0.06 and cam_latency.std() > 1e-3
    joint_latency = np.array([log - s for log, s, _ in topics[FOLLOWER_TOPIC]]) * 1e-9
    assert joint_latency.min() > 0.0 and np.median(joint_latency) < 0.005


def test_messages_are_written_in_log_time_order(tmp_path: Path) -> None:
    path = episode_path(tmp_path, "mcap", 1)
    record_episode(path, "mcap", seed=0, index=1, config=SMALL)
    with path.open("rb") as f:
        logs = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert logs == sorted(logs)


def test_images_are_jpeg_of_the_requested_size(recorded: tuple) -> None:
    _, topics = recorded
    msg = topics[CAMERA_TOPICS["wrist"]][10][2]
    assert msg.format == "jpeg"
    image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (32, 40, 3)


def test_initial_state_topic_resets_the_scene(recorded: tuple) -> None:
    record, topics = recorded
    log_time, _, msg = topics[INITIAL_STATE_TOPIC][0]
    assert log_time == BASE_TIME_NS
    np.testing.assert_array_equal(np.asarray(msg.data), record.initial_state)
    assert msg.layout.dim[0].label.split(",") == list(INITIAL_STATE_NAMES)


def test_success_topic_turns_true_and_stays(recorded: tuple) -> None:
    _, topics = recorded
    flags = [bool(m.data) for _, _, m in topics[SUCCESS_TOPIC]]
    first = flags.index(True)
    assert first > 10 and all(flags[first:])


def test_recording_is_deterministic_given_the_seed(tmp_path: Path) -> None:
    a = tmp_path / "a.mcap"
    b = tmp_path / "b.mcap"
    record_episode(a, "mcap", seed=7, index=2, config=SMALL)
    record_episode(b, "mcap", seed=7, index=2, config=SMALL)
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("fmt", ["ros2", "ros1"])
def test_ros_formats_read_back_with_rosbags(tmp_path: Path, fmt: str) -> None:
    from rosbags.highlevel import AnyReader

    path = episode_path(tmp_path, fmt, 0)
    record = record_episode(path, fmt, seed=0, index=0, config=SMALL)
    with AnyReader([path]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
    assert counts[CAMERA_TOPICS["scene"]] == record.frames
    assert types[FOLLOWER_TOPIC] == "sensor_msgs/msg/JointState"
    assert types[INITIAL_STATE_TOPIC] == "std_msgs/msg/Float64MultiArray"


def test_cli_records_and_refuses_to_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "rec"
    argv = ["record-sim", "--episodes", "1", "--output", str(out), "--size", "24", "24"]
    assert frtc_data([*argv, "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["episode_000000.mcap", "record_sim.json"]
    assert frtc_data(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--overwrite" in err[0]
    assert frtc_data(["record-sim", "--episodes", "0", "--output", str(out)]) == 2
    assert frtc_data([*argv, "--size", "2", "2"]) == 2


def test_cli_records_the_steady_operator(tmp_path: Path) -> None:
    """``--operator steady`` drives the arm without the per-episode style, and says so."""
    import json

    runs = {}
    for operator in ("human", "steady"):
        out = tmp_path / operator
        argv = ["record-sim", "--episodes", "1", "--output", str(out), "--size", "24", "24"]
        assert frtc_data([*argv, "--operator", operator, "--quiet"]) == 0
        runs[operator] = json.loads((out / "record_sim.json").read_text())
    assert runs["steady"]["operator"] == "steady" and runs["human"]["operator"] == "human"
    same_scene = [r["episodes"][0]["initial_state"] for r in runs.values()]
    assert same_scene[0] == same_scene[1]
    assert runs["steady"]["episodes"][0]["frames"] != runs["human"]["episodes"][0]["frames"]


@pytest.mark.integration
def test_broken_gl_backend_is_one_line_and_physics_still_works(tmp_path: Path) -> None:
    import ctypes.util
    import os
    import subprocess
    import sys

    if ctypes.util.find_library("OSMesa") is not None:
        pytest.skip("OSMesa is installed here: no broken backend to try")
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    env.pop("PYOPENGL_PLATFORM", None)
    script = (
        "import sys\n"
        "from frtc_data.cli.main import main\n"
        "from frtc_data.sim import SimConfig, SimEnv\n"
        "SimEnv(SimConfig(render=False)).reset(seed=0)\n"
        f"sys.exit(main(['record-sim', '--episodes', '1', '--output', {str(tmp_path)!r}]))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert "MUJOCO_GL='osmesa'" in lines[-1] and "Traceback" not in done.stderr
    assert not list(tmp_path.glob("episode_*"))


@pytest.mark.integration
def test_parallel_recording_equals_serial(tmp_path: Path) -> None:
    from frtc_data.sim.record import record_run

    serial = record_run(tmp_path / "a", 2, seed=3, config=SMALL, progress=False)
    parallel = record_run(tmp_path / "b", 2, seed=3, config=SMALL, workers=2, progress=False)
    assert [r.initial_state for r in serial] == [r.initial_state for r in parallel]
    for a, b in zip(serial, parallel, strict=True):
        assert Path(a.path).read_bytes() == Path(b.path).read_bytes()
