"""``frtc-train serve`` at the edges a robot team meets with LeRobot 0.6.1's async inference.

Start-up refusals (a taken or impossible port, a ``--delay`` the served models cannot use),
instructions and observations LeRobot's messages allow but the server cannot use, chunk lengths
the policy cannot meet, a client that leaves mid-episode, observations faster than inference,
and stopping the server with Ctrl-C or SIGTERM. The client is LeRobot's generated stub with
LeRobot's own messages (``tests/fixtures/serving_client.py``).
"""

from __future__ import annotations

import os
import pickle
import re
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from tests.fixtures.serving_client import LeRobotClient, stacked
from tests.fixtures.serving_robot import (
    CHUNK,
    FEATURES,
    D,
    H,
    as_runtime_inputs,
    connected,
    fresh_server,  # noqa: F401  (the served fixture)
    make_runtime,
    raw_observation,
)
from tests.fixtures.validation_factory import (
    write_models,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture()
def client(served: tuple[Any, str]) -> Iterator[LeRobotClient]:
    with connected(served[1]) as connection:
        yield connection


# -- start-up ---------------------------------------------------------------------------------
def test_a_taken_port_fails_before_the_models_load(tmp_path: Path, monkeypatch) -> None:
    """The port is bound first: no policy folder is read (this one does not exist)."""
    monkeypatch.chdir(tmp_path)
    from frtc_train.serving.setup import ServeSettings, build_server

    with socket.socket() as taken:  # another program holds the port
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        settings = ServeSettings("demo", str(tmp_path / "no_policy"), None, delay=D, port=port)
        with pytest.raises(FrtcUserError, match=f"cannot listen on 127.0.0.1:{port}"):
            build_server(settings)


@pytest.mark.parametrize("port", [70000, -1])
def test_a_port_out_of_range_is_one_clear_error(tmp_path: Path, monkeypatch, port: int) -> None:
    monkeypatch.chdir(tmp_path)
    from frtc_train.serving.setup import ServeSettings, build_server

    settings = ServeSettings("demo", "unused", None, delay=D, port=port)
    with pytest.raises(FrtcUserError, match=rf"--port must be in 0\.\.65535 .*got {port}"):
        build_server(settings, make_runtime())


@pytest.mark.parametrize(
    "mode, delay, message",
    [
        ("futurertc", 5, r"--delay 5 is above the adapter's d_max \(4\); lower --delay to at most"),
        ("naive_async", H, rf"--delay {H} leaves no action of the policy's {H}-action chunk"),
        ("rtc", H + 3, rf"in mode rtc .*lower --delay below {H}"),
        ("futurertc", 0, r"--delay must be >= 1 control step, got 0: the robot client runs"),
    ],
    ids=["d_max", "naive_async", "rtc", "zero"],
)
def test_a_delay_the_models_cannot_serve_names_the_flag(
    tmp_path: Path, mode: str, delay: int, message: str
) -> None:
    """Refused at start with serve's own flag (not ``--execute``, which serve does not have)."""
    from frtc_train.serving.setup import ServeSettings, build_runtime

    policy_dir, adapter_dir = write_models(tmp_path, chunk_size=H, d_max=4)
    adapter = str(adapter_dir) if mode == "futurertc" else None
    settings = ServeSettings("demo", str(policy_dir), adapter, delay=delay, mode=mode)
    with pytest.raises(FrtcUserError, match=message):
        build_runtime(settings)


# -- what a client sends ----------------------------------------------------------------------
@pytest.mark.parametrize("per_chunk", [None, "8", 2.5], ids=["none", "str", "float"])
def test_actions_per_chunk_that_is_no_int_is_refused(served, per_chunk: object) -> None:
    import grpc
    from lerobot.async_inference.helpers import RemotePolicyConfig
    from lerobot.transport import services_pb2

    connection = LeRobotClient(served[1])
    try:
        connection.stub.Ready(services_pb2.Empty())
        specs = RemotePolicyConfig("act", "some/other_policy", FEATURES, per_chunk)  # type: ignore[arg-type]
        with pytest.raises(grpc.RpcError) as err:
            connection.stub.SendPolicyInstructions(
                services_pb2.PolicySetup(data=pickle.dumps(specs))
            )
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "actions_per_chunk must be an int >= 1" in err.value.details()
        connection.connect(FEATURES, actions_per_chunk=CHUNK)  # the server keeps serving
        connection.send(raw_observation(), timestep=0)
        assert len(connection.actions()) == CHUNK
    finally:
        connection.close()


@pytest.mark.parametrize(
    "timestamp, override, message",
    [
        (None, {}, "timestamp must be a finite number"),
        (float("nan"), {}, "timestamp must be a finite number"),
        (1.0, {"scene": np.zeros((0, 32, 3), np.uint8)}, "frame 'scene' is uint8 of shape (0,"),
    ],
    ids=["no_timestamp", "nan_timestamp", "empty_frame"],
)
def test_an_unusable_observation_is_invalid_argument(
    client, timestamp: object, override: dict[str, object], message: str
) -> None:
    """Refused when it arrives (before: UNKNOWN / INTERNAL with a Python error), then served."""
    import grpc
    from lerobot.async_inference.helpers import TimedObservation

    obs = TimedObservation(timestamp, 0, raw_observation(**override), must_go=True)  # type: ignore[arg-type]
    with pytest.raises(grpc.RpcError) as err:
        client.send_bytes(pickle.dumps(obs))
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert message in err.value.details()
    client.send(raw_observation(), timestep=4)
    assert client.actions()[0].get_timestep() == 4 + D


def test_a_missing_frame_of_a_camera_the_policy_does_not_read_is_invalid_argument(served) -> None:
    """The client announced a third camera ('top'); an observation without it was an UNKNOWN
    KeyError from LeRobot's similarity filter, which builds every announced frame."""
    import grpc
    from lerobot.async_inference.helpers import TimedObservation

    from tests.fixtures.serving_client import robot_features
    from tests.fixtures.serving_robot import JOINTS, SOURCES

    features = robot_features(JOINTS, dict.fromkeys([*SOURCES, "top"], (32, 32)))
    connection = LeRobotClient(served[1])
    try:
        connection.connect(features, actions_per_chunk=CHUNK)
        top = np.zeros((32, 32, 3), np.uint8)
        connection.send(raw_observation(top=top), timestep=0)
        assert len(connection.actions()) == CHUNK  # the extra camera is fine when it is sent
        late = TimedObservation(100.2, 3, raw_observation(1), must_go=False)  # no 'top'
        with pytest.raises(grpc.RpcError) as err:
            connection.send_bytes(pickle.dumps(late))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "no frame 'top' (a camera the client announced)" in err.value.details()
    finally:
        connection.close()


def test_a_chunk_with_a_non_finite_action_is_never_sent(served, client) -> None:
    """A policy that returns NaN (a broken checkpoint or dtype): INTERNAL with one line, no
    NaN target reaches the robot, and nothing is logged as sent (the next chunk's committed
    actions stay finite)."""
    import grpc
    import torch

    servicer = served[0]
    with torch.no_grad():
        for weight in servicer.runtime.policy.net.head.parameters():
            weight.fill_(float("nan"))
    client.send(raw_observation(), timestep=0)
    with pytest.raises(grpc.RpcError) as err:
        client.actions()
    assert err.value.code() == grpc.StatusCode.INTERNAL
    assert "non-finite action for the observation of step 0; nothing was sent" in (
        err.value.details()
    )
    assert servicer.log.sent == {}


def test_frames_of_another_size_are_resized_by_the_policy(client) -> None:
    """A camera at 48 x 64 (the policy was trained at 32 x 32) is served, as LeRobot's own
    server serves it (it resizes too)."""
    frames = {s: np.full((48, 64, 3), 90, np.uint8) for s in ("scene", "wrist")}
    client.send(raw_observation(**frames), timestep=0)
    chunk = client.actions()
    assert [a.get_timestep() for a in chunk] == list(range(D, D + CHUNK))
    assert np.all(np.isfinite(stacked(chunk)))


@pytest.mark.parametrize(
    "per_chunk, received, warning",
    [
        (50, H, f"asks for 50 actions per chunk but the policy's chunk gives {H}"),
        (D, D, f"actions_per_chunk {D} is at most the delay d = {D}"),
        (CHUNK, CHUNK, None),
    ],
    ids=["above_H", "at_most_d", "fits"],
)
def test_a_chunk_length_the_policy_cannot_meet_is_logged(
    served, monkeypatch, per_chunk: int, received: int, warning: str | None
) -> None:
    """The client gets what the policy has (``min(actions_per_chunk, H)``); the server's log
    says when that is less than asked for, or too short to keep the robot moving."""
    servicer = served[0]
    logged: list[str] = []
    monkeypatch.setattr(servicer.logger, "warning", lambda message, *a, **k: logged.append(message))
    connection = LeRobotClient(served[1])
    try:
        connection.connect(FEATURES, actions_per_chunk=per_chunk)
        connection.send(raw_observation(), timestep=0)
        chunk = connection.actions()
    finally:
        connection.close()
    assert [a.get_timestep() for a in chunk] == list(range(D, D + received))
    about_length = [m for m in logged if "actions per chunk" in m or "actions_per_chunk" in m]
    if warning is None:
        assert about_length == []
    else:
        assert len(about_length) == 1 and warning in about_length[0]


# -- connections and timing -------------------------------------------------------------------
def test_a_client_that_leaves_mid_episode_leaks_nothing_into_the_next(served) -> None:
    """The old client's sent actions, queued observation and first frame are forgotten."""
    servicer, address = served
    committed: list[np.ndarray] = []
    inner = servicer.runtime.next_chunk

    def spy(images, state, done, pending=None, **kw):  # type: ignore[no-untyped-def]
        committed.append(np.asarray(done))
        return inner(images, state, done, pending, **kw)

    servicer.runtime.next_chunk = spy
    old = LeRobotClient(address)
    old.connect(FEATURES, actions_per_chunk=CHUNK)
    old.send(raw_observation(5), timestep=0)
    old.actions()  # sent for D .. D + CHUNK - 1
    old.send(raw_observation(6), timestep=3)  # queued, never fetched: the robot is switched off
    old.close()
    new = LeRobotClient(address)
    try:
        new.connect(FEATURES, actions_per_chunk=CHUNK)
        assert new.actions() == []  # the old client's queued observation is not served
        new.send(raw_observation(), timestep=3)  # timesteps the old client had actions for
        chunk = new.actions()
    finally:
        new.close()
        del servicer.runtime.next_chunk
    images, state = as_runtime_inputs(raw_observation())
    np.testing.assert_allclose(committed[-1], np.repeat(state[None], D, 0))  # holds, not old
    reference = make_runtime()
    reference.reset(seed=0)  # fresh noise and this client's frame as z[0]
    expected = reference.next_chunk(images, state, committed[-1]).actions[:CHUNK]
    np.testing.assert_allclose(stacked(chunk), expected, atol=1e-5)


def test_a_replaced_client_still_running_is_refused_and_mixes_nothing_in(served) -> None:
    """A second robot's Ready replaces the first; the first's calls then fail, one line each.

    Before, the old client's observations and chunk requests went into the new connection
    (its committed actions and its chunks), silently.
    """
    import grpc

    servicer, address = served
    committed: list[np.ndarray] = []
    inner = servicer.runtime.next_chunk

    def spy(images, state, done, pending=None, **kw):  # type: ignore[no-untyped-def]
        committed.append(np.asarray(done))
        return inner(images, state, done, pending, **kw)

    servicer.runtime.next_chunk = spy
    old, new = LeRobotClient(address), LeRobotClient(address)
    try:
        old.connect(FEATURES, actions_per_chunk=CHUNK)
        old.send(raw_observation(5), timestep=0)
        assert old.actions()
        new.connect(FEATURES, actions_per_chunk=CHUNK)
        for call in (lambda: old.send(raw_observation(6), timestep=3), old.actions):
            with pytest.raises(grpc.RpcError) as refused:
                call()
            assert refused.value.code() == grpc.StatusCode.FAILED_PRECONDITION
            assert "was replaced" in refused.value.details()
            assert "stop this RobotClient" in refused.value.details()
        new.send(raw_observation(), timestep=3)
        chunk = new.actions()
        assert [a.get_timestep() for a in chunk] == list(range(3 + D, 3 + D + CHUNK))
        _, state = as_runtime_inputs(raw_observation())
        np.testing.assert_allclose(committed[-1], np.repeat(state[None], D, 0))  # not old's
        new.connect(FEATURES, actions_per_chunk=CHUNK)  # the same robot reconnecting: served
        new.send(raw_observation(), timestep=0)
        assert new.actions()
        old.connect(FEATURES, actions_per_chunk=CHUNK)  # a restarted old client takes it back
        old.send(raw_observation(), timestep=0)
        assert old.actions()
        with pytest.raises(grpc.RpcError, match="was replaced"):
            new.actions()
    finally:
        old.close()
        new.close()
        del servicer.runtime.next_chunk


def test_observations_faster_than_inference_serve_the_latest(client) -> None:
    """Four observations before one GetActions: the chunk answers the last of them."""
    for timestep in range(4):
        client.send(raw_observation(timestep), timestep=timestep, timestamp=100.0 + timestep / 30)
    chunk = client.actions()
    assert [a.get_timestep() for a in chunk] == list(range(3 + D, 3 + D + CHUNK))
    assert chunk[0].get_timestamp() == pytest.approx(100.0 + (3 + D) / 30)
    assert client.actions() == []  # nothing else was left queued


@pytest.mark.integration
@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["ctrl_c", "sigterm"])
def test_ctrl_c_and_sigterm_stop_the_server_cleanly(tmp_path: Path, stop: signal.Signals) -> None:
    """Exit status 0 and the closing line, after serving a chunk."""
    policy_dir, adapter_dir = write_models(tmp_path, chunk_size=H)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [sys.executable, "-m", "frtc_train.cli.main", "serve", str(adapter_dir), "--policy",
           str(policy_dir), "--port", "0", "--delay", "3"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        found = re.search(r"on 127\.0\.0\.1:(\d+)", proc.stdout.readline())
        assert found
        connection = LeRobotClient(f"127.0.0.1:{found.group(1)}")
        connection.connect(FEATURES, actions_per_chunk=6)
        connection.send(raw_observation(), timestep=0)
        assert len(connection.actions()) == 6
        connection.close()
        proc.send_signal(stop)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0, err[-2000:]
    assert "stopped; served 1 chunks" in err
    assert "Traceback" not in err


def test_chunks_slower_than_the_delay_are_logged_without_a_flood(served, client, monkeypatch):
    """Every chunk of a too-small --delay is late (with --delay 0, all of them): the log says so
    on the 1st, 10th, 100th... slow chunk of a connection, with the count, not on each one."""
    servicer = served[0]
    monkeypatch.setattr(servicer.config, "fps", 10**9)  # any chunk takes longer than d steps
    logged: list[str] = []
    monkeypatch.setattr(servicer.logger, "warning", lambda message, *a, **k: logged.append(message))
    for g in range(12):
        client.send(raw_observation(), timestep=g)
        client.actions()
    slow = [m for m in logged if "raise --delay" in m]
    assert len(slow) == 2, slow
    assert "; 1 such chunks on this connection" in slow[0]
    assert "10 such chunks on this connection" in slow[1]
