"""``frtc-train serve``: LeRobot's async-inference protocol in loopback, LeRobot's client side.

A real gRPC server on 127.0.0.1 (a free port) runs the tiny demo policy + an identity adapter
through ``FutureRTCRuntime``; the client is LeRobot's generated stub with LeRobot's own
messages (``tests/fixtures/serving_client.py``).
"""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from frtc_train.adapter.rollforward import build_rollforward
from frtc_train.runtime.futurertc import FutureRTCRuntime
from frtc_train.serving.actions import ActionLog, hold_action
from tests.fixtures.serving_client import LeRobotClient, robot_features, stacked
from tests.fixtures.serving_robot import (
    CHUNK,
    FEATURES,
    JOINTS,
    SOURCES,
    D,
    H,
    as_runtime_inputs,
    connected,
    drive_robot_client,
    make_runtime,
    raw_observation,
)
from tests.fixtures.validation_factory import (
    FRAME,
    write_models,
)


@pytest.fixture()
def client(served: tuple[object, str]) -> Iterator[LeRobotClient]:
    with connected(served[1]) as connection:
        yield connection


def test_chunks_start_at_g_plus_d_and_come_from_the_runtime(client, served) -> None:
    """Timesteps g+d.., timestamps t_g + (d+i)/fps, the committed actions are what was sent."""
    seen: list[np.ndarray] = []
    servicer = served[0]
    inner = servicer.runtime.next_chunk

    def spy(images, state, committed, pending=None, **kw):  # type: ignore[no-untyped-def]
        seen.append(np.asarray(committed))
        return inner(images, state, committed, pending, **kw)

    servicer.runtime.next_chunk = spy
    try:
        raw = raw_observation()
        client.send(raw, timestep=0, timestamp=100.0)
        first = client.actions()
        client.send(raw_observation(1), timestep=5, timestamp=100.5)
        second = client.actions()
    finally:
        del servicer.runtime.next_chunk
    assert [a.get_timestep() for a in first] == list(range(D, D + CHUNK))
    assert first[0].get_timestamp() == pytest.approx(100.0 + D / 30)
    assert [a.get_timestep() for a in second] == list(range(5 + D, 5 + D + CHUNK))
    images, state = as_runtime_inputs(raw)
    np.testing.assert_allclose(seen[0], np.repeat(state[None], D, 0))  # nothing sent yet: hold
    np.testing.assert_allclose(seen[1], stacked(first)[5 - D : 5 - D + D], atol=1e-6)
    reference = make_runtime()
    reference.reset(seed=0)
    expected = reference.next_chunk(images, state, seen[0]).actions[:CHUNK]
    np.testing.assert_allclose(stacked(first), expected, atol=1e-5)


def test_the_guided_adapter_mode_is_given_the_actions_already_sent_past_the_handoff(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--mode futurertc_rtc``: the pending actions are those sent for ``g+d, …``."""
    monkeypatch.chdir(tmp_path)  # LeRobot's server logs into ./logs
    from frtc_train.serving.setup import ServeSettings, build_server

    settings = ServeSettings("demo", "unused", None, delay=D, port=0, obs_queue_timeout=5.0)
    server, servicer, port = build_server(settings, make_runtime("futurertc_rtc"))
    pending_seen: list[np.ndarray | None] = []
    inner = servicer.runtime.next_chunk

    def spy(images, state, committed, pending=None, **kw):  # type: ignore[no-untyped-def]
        pending_seen.append(None if pending is None else np.asarray(pending))
        return inner(images, state, committed, pending, **kw)

    servicer.runtime.next_chunk = spy
    connection = LeRobotClient(f"127.0.0.1:{port}")
    try:
        connection.connect(FEATURES, actions_per_chunk=CHUNK)
        connection.send(raw_observation(), timestep=0, timestamp=100.0)
        first = connection.actions()
        connection.send(raw_observation(1), timestep=3, timestamp=100.1)
        connection.actions()
    finally:
        connection.close()
        server.stop(grace=None)
    assert pending_seen[0] is None  # nothing sent yet
    # the first chunk covers D .. D+CHUNK-1; the second hands off at 3 + D
    np.testing.assert_allclose(pending_seen[1], stacked(first)[3:], atol=1e-6)


def test_a_reconnecting_client_starts_a_fresh_connection(client, served) -> None:
    """Same first observation after Ready: same chunk (fresh noise, z[0], no committed log)."""
    client.send(raw_observation(), timestep=0)
    before = stacked(client.actions())
    client.send(raw_observation(3), timestep=4)
    client.actions()
    again = LeRobotClient(served[1])
    try:
        again.connect(FEATURES, actions_per_chunk=4)
        again.send(raw_observation(), timestep=0)
        after = again.actions()
    finally:
        again.close()
    assert [a.get_timestep() for a in after] == list(range(D, D + 4))
    np.testing.assert_allclose(stacked(after), before[:4], atol=1e-6)


@pytest.mark.parametrize(
    "payload, message",
    [
        (b"\x00not a pickle", "not a pickled TimedObservation"),
        (pickle.dumps({"shoulder.pos": 1.0}), "expected a pickled TimedObservation, got dict"),
        ("drop elbow.pos", "has no 'elbow.pos'"),
        ("float scene", "frame 'scene' is float32"),
        ("nan lift.pos", "'lift.pos' is not finite"),
        ("huge lift.pos", "'lift.pos' is not finite (1e+39, beyond float32's range)"),
        ("drop wrist", "no frame 'wrist'"),
    ],
    ids=["bytes", "dict", "motor", "dtype", "nan", "float32_overflow", "camera"],
)
def test_a_malformed_observation_is_refused_and_the_server_keeps_serving(
    client, payload, message
) -> None:
    import grpc
    from lerobot.async_inference.helpers import TimedObservation

    if isinstance(payload, str):
        action, key = payload.split()
        raw = raw_observation()
        if action == "drop":
            del raw[key]
        elif action == "float":
            raw[key] = np.zeros((*FRAME, 3), np.float32)
        elif action == "huge":
            raw[key] = 1e39  # finite in float64, not in the policy's float32
        else:
            raw[key] = float("nan")
        payload = pickle.dumps(TimedObservation(1.0, 0, raw, must_go=True))
    with pytest.raises(grpc.RpcError) as err:
        client.send_bytes(payload)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert message in err.value.details()
    client.send(raw_observation(), timestep=3)
    assert client.actions()[0].get_timestep() == 3 + D


@pytest.mark.parametrize(
    "features, message",
    [
        (robot_features(JOINTS[:3], {s: tuple(FRAME) for s in SOURCES}), "has 3 values"),
        (robot_features(JOINTS, {"scene": tuple(FRAME)}), "needs camera 'observation.images.wrist"),
    ],
    ids=["state", "camera"],
)
def test_instructions_that_do_not_fit_the_policy_are_refused(served, features, message) -> None:
    import grpc

    connection = LeRobotClient(served[1])
    try:
        with pytest.raises(grpc.RpcError) as err:
            connection.connect(features)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert message in err.value.details()
        with pytest.raises(grpc.RpcError) as early:
            connection.send(raw_observation(), timestep=0)  # no instructions were accepted
        assert early.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        connection.connect(FEATURES)  # the same server, a good handshake: it serves
        connection.send(raw_observation(), timestep=0)
        assert len(connection.actions()) == CHUNK
    finally:
        connection.close()


def test_a_taken_port_is_one_clear_error(served) -> None:
    from frtc_data.errors import FrtcUserError
    from frtc_train.serving.setup import ServeSettings, build_server

    port = int(served[1].rsplit(":", 1)[1])
    settings = ServeSettings("demo", "unused", None, delay=D, port=port)
    with pytest.raises(FrtcUserError, match=f"cannot listen on 127.0.0.1:{port}"):
        build_server(settings, make_runtime())


def test_holds_keep_the_last_absolute_target_and_are_zero_for_deltas() -> None:
    state = np.array([0.5, 1.0, 2.0, 3.0])
    absolute = build_rollforward("absolute", 4, 4)
    log = ActionLog(4, absolute)
    np.testing.assert_array_equal(log.committed(0, 2, state), np.repeat(state[None], 2, 0))
    log.record(2, np.ones((3, 4)))
    committed = log.committed(3, 4, state)  # 3, 4 sent; 5, 6 hold the last target
    np.testing.assert_array_equal(committed, np.ones((4, 4)))
    assert log.pending(4) is not None and log.pending(4).shape == (1, 4)
    delta = ActionLog(4, build_rollforward("delta", 4, 4))
    np.testing.assert_array_equal(delta.committed(0, 2, state), np.zeros((2, 4)))
    np.testing.assert_array_equal(hold_action(state, 2, None), np.zeros(2))


@pytest.mark.integration
def test_the_serve_command_serves_over_loopback(tmp_path: Path) -> None:
    """``frtc-train serve ADAPTER --policy P --port 0`` in its own process, LeRobot's stub."""
    policy_dir, adapter_dir = write_models(tmp_path, chunk_size=H)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [sys.executable, "-m", "frtc_train.cli.main", "serve", str(adapter_dir), "--policy",
           str(policy_dir), "--port", "0", "--delay", "3"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        found = re.search(r"on 127\.0\.0\.1:(\d+)", line)
        assert found, f"no 'serving ... on host:port' line: {line!r}"
        connection = LeRobotClient(f"127.0.0.1:{found.group(1)}")
        connection.connect(FEATURES, actions_per_chunk=6)
        connection.send(raw_observation(), timestep=10)
        chunk = connection.actions()
        connection.close()
        assert [a.get_timestep() for a in chunk] == list(range(13, 19))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_the_serve_command_refuses_a_delay_above_d_max(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # LeRobot's server module logs into ./logs
    from frtc_train.cli.main import main

    policy_dir, adapter_dir = write_models(tmp_path, chunk_size=H, d_max=4)
    argv = ["serve", str(adapter_dir), "--policy", str(policy_dir), "--port", "0", "--delay", "5"]
    start = time.perf_counter()
    assert main(argv) == 2
    # refused up front, never served (generous: a loaded machine may take tens of seconds to
    # import LeRobot's server the first time)
    assert time.perf_counter() - start < 120


def test_serve_passes_the_noise_scale_and_refuses_a_bad_one(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # LeRobot's server module logs into ./logs
    from frtc_train.cli.main import main
    from frtc_train.serving.setup import ServeSettings, build_runtime

    policy_dir, adapter_dir = write_models(tmp_path, chunk_size=H)
    settings = ServeSettings("demo", str(policy_dir), str(adapter_dir), delay=D, noise_scale=0.0)
    assert build_runtime(settings).noise_scale == 0.0
    argv = ["serve", str(adapter_dir), "--policy", str(policy_dir), "--port", "0",
            "--delay", "2", "--noise-scale", "-1"]  # fmt: skip
    assert main(argv) == 2


@pytest.mark.integration
def test_a_tiny_smolvla_is_served_with_the_clients_task(tmp_path: Path, served) -> None:
    """SmolVLA + adapter: aligned chunks, and the observation's task conditions the policy."""
    # served: its own server is not used; it moves LeRobot's ./logs into a temp folder
    from frtc_train.policies.base import build_policy
    from frtc_train.serving.setup import ServeSettings, build_server
    from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla, tiny_vla_adapter

    folder = build_tiny_smolvla(tmp_path / "smolvla", chunk_size=8, state_dim=6, action_dim=5)
    vla = build_policy("smolvla", folder, device="cpu", task="do nothing")
    adapter = tiny_vla_adapter()

    def runtime() -> FutureRTCRuntime:
        return FutureRTCRuntime(vla, adapter, execute=1, delay=D, mode="futurertc")

    joints = [f"joint{i}.pos" for i in range(6)]
    sources = [c.removeprefix("observation.images.") for c in DEFAULT_CAMERAS]
    rng = np.random.default_rng(4)
    raw: dict[str, object] = {j: float(v) for j, v in zip(joints, rng.normal(size=6), strict=True)}
    raw.update({s: rng.integers(0, 255, (24, 40, 3), dtype=np.uint8) for s in sources})
    raw["task"] = "push the puck"
    settings = ServeSettings("smolvla", str(folder), None, delay=D, port=0, obs_queue_timeout=30.0)
    server, _, port = build_server(settings, runtime())
    try:
        connection = LeRobotClient(f"127.0.0.1:{port}")
        connection.connect(robot_features(joints, dict.fromkeys(sources, (24, 40))), 6)
        connection.send(raw, timestep=7)
        chunk = connection.actions()
        connection.close()
    finally:
        server.stop(grace=None)
    assert [a.get_timestep() for a in chunk] == list(range(7 + D, 7 + D + 6))
    images = {c: np.asarray(raw[s]) for c, s in zip(DEFAULT_CAMERAS, sources, strict=True)}
    state = np.array([raw[j] for j in joints])
    hold = np.repeat(state[None, :5], D, 0)  # nothing sent yet: the arm holds its joints
    direct = {}
    for task in ("push the puck", "open the drawer"):
        reference = runtime()
        reference.reset(seed=0)
        direct[task] = reference.next_chunk(images, state, hold, task=task).actions[:6]
    np.testing.assert_allclose(stacked(chunk), direct["push the puck"], atol=1e-4)
    assert not np.allclose(stacked(chunk), direct["open the drawer"], atol=1e-4)


@pytest.mark.integration
def test_lerobots_robot_client_executes_what_the_server_sent(tmp_path: Path, monkeypatch) -> None:
    """LeRobot's RobotClient (its threads, queue and latest_only aggregation) on a loopback
    robot: every executed action is one the server sent, for increasing timesteps."""
    monkeypatch.chdir(tmp_path)  # LeRobot's client and server log into ./logs
    from frtc_train.serving.setup import ServeSettings, build_server
    from tests.fixtures.loopbackrobot import LoopbackRobotConfig

    settings = ServeSettings("demo", "unused", None, delay=D, port=0, obs_queue_timeout=1.0)
    server, servicer, port = build_server(settings, make_runtime())
    sent: list[tuple[int, np.ndarray]] = []
    record = servicer.log.record

    def keep(first: int, actions: np.ndarray) -> None:
        sent.extend((first + i, np.asarray(a)) for i, a in enumerate(actions))
        record(first, actions)

    servicer.log.record = keep
    try:
        robot = LoopbackRobotConfig(calibration_dir=tmp_path / "calibration")
        client = drive_robot_client(port, robot)
    finally:
        server.stop(grace=None)
    executed = client.robot.executed
    assert len(executed) >= 40, f"the robot executed {len(executed)} actions in 60 s"
    assert sent[0][0] == D  # the first chunk answers the observation of step 0
    last = -1
    for action in executed:  # each one was sent, for a later timestep than the one before
        later = [t for t, a in sent if t > last and np.allclose(a, action, atol=1e-5)]
        assert later, "the robot executed an action the server never sent (after its last one)"
        last = min(later)


@pytest.mark.integration
@pytest.mark.parametrize(
    "fault, message",
    [("nan", "'elbow.pos' is not finite"), ("no_wrist", "no frame 'wrist'")],
    ids=["nan_joint", "missing_camera"],
)
def test_lerobots_robot_client_goes_on_after_a_refused_must_go_observation(
    tmp_path: Path, monkeypatch, caplog, fault: str, message: str
) -> None:
    """The robot's queue runs dry (threshold 0: every observation is sent with an empty queue)
    and that must-go observation is refused. LeRobot's client clears its must-go flag anyway,
    so its next observations would be skipped by LeRobot's filter as similar (the robot stands
    still) and no chunk would ever come; the server lets the next good one through."""
    monkeypatch.chdir(tmp_path)  # LeRobot's client and server log into ./logs
    import logging

    import lerobot.async_inference.policy_server
    import lerobot.async_inference.robot_client  # noqa: F401

    from frtc_train.serving.setup import ServeSettings, build_server
    from tests.fixtures.loopbackrobot import LoopbackRobotConfig

    # importing LeRobot's client or server the first time clears the root logger's handlers
    # (their init_logging), caplog's among them: put it back, or a test run alone sees nothing
    root = logging.getLogger()
    if caplog.handler not in root.handlers:
        root.addHandler(caplog.handler)
    settings = ServeSettings("demo", "unused", None, delay=D, port=0, obs_queue_timeout=1.0)
    server, _, port = build_server(settings, make_runtime())
    try:
        robot = LoopbackRobotConfig(
            calibration_dir=tmp_path / "calibration", fault=fault, fault_after=CHUNK
        )
        client = drive_robot_client(port, robot, executed=3 * CHUNK, chunk_size_threshold=0.0)
    finally:
        server.stop(grace=None)
    assert not client.robot.fault  # the faulty observation was made
    refused = [r.getMessage() for r in caplog.records if "INVALID_ARGUMENT" in r.getMessage()]
    assert refused and message in refused[0]  # what LeRobot's client logs: status and reason
    executed = len(client.robot.executed)
    assert executed >= 3 * CHUNK, f"the robot stopped after {executed} actions"
