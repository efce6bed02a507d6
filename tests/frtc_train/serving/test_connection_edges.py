"""Observations cut off by the client or overtaken by another client's ``Ready``; the host.

A RobotClient stopped (Ctrl-C) while it streams an observation cancels the call; an
observation still on its way when a robot connects belongs to the connection that ``Ready``
ended. The client is LeRobot's generated stub with LeRobot's own messages, the stream cut in two
(``TRANSFER_BEGIN`` .. ``TRANSFER_END``) so that the test chooses when it ends. A ``--host``
that is no address of this machine is named as such, and an IPv6 one is served.
"""

from __future__ import annotations

import pickle
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.fixtures.serving_client import LeRobotClient
from tests.fixtures.serving_robot import (
    CHUNK,
    FEATURES,
    fresh_server,  # noqa: F401  (the served fixture)
    raw_observation,
)

pytestmark = pytest.mark.timeout(60)


def held_stream(timestep: int, release: threading.Event) -> Iterator[Any]:
    """One must-go observation of ``timestep`` in two messages; the second after ``release``
    (the test sets it; the 60 s only end a test that failed before)."""
    from lerobot.async_inference.helpers import TimedObservation
    from lerobot.transport import services_pb2

    observation = TimedObservation(100.0, timestep, raw_observation(5), must_go=True)
    payload = pickle.dumps(observation)
    state = services_pb2.TransferState
    yield services_pb2.Observation(transfer_state=state.TRANSFER_BEGIN, data=payload[:64])
    release.wait(60)
    yield services_pb2.Observation(transfer_state=state.TRANSFER_END, data=payload[64:])


@pytest.fixture()
def reading(monkeypatch: pytest.MonkeyPatch) -> threading.Event:
    """Set once the server has read the first message of an observation (so its call runs and
    belongs to the connection of that moment): LeRobot's own receiver, told when it takes one."""
    from frtc_train.serving import server

    read = threading.Event()
    receive = server.receive_bytes_in_chunks

    def receiving(iterator: Iterator[Any], *args: Any) -> Any:
        def taken() -> Iterator[Any]:
            for message in iterator:
                read.set()
                yield message

        return receive(taken(), *args)

    monkeypatch.setattr(server, "receive_bytes_in_chunks", receiving)
    return read


def test_a_client_stopped_while_it_sends_an_observation_is_logged_as_gone(
    served: tuple[Any, str], monkeypatch: pytest.MonkeyPatch, reading: threading.Event
) -> None:
    """Not as a malformed observation (it logged "not a pickled TimedObservation ()")."""
    servicer, address = served
    said: list[str] = []
    for level in ("info", "warning"):
        monkeypatch.setattr(servicer.logger, level, lambda m, *a, **k: said.append(str(m)))
    client, release = LeRobotClient(address), threading.Event()
    try:
        client.connect(FEATURES, actions_per_chunk=CHUNK)
        call = client.stub.SendObservations.future(held_stream(3, release))
        assert reading.wait(20), "the server did not read the observation"
        call.cancel()
        deadline = time.monotonic() + 20
        while not any("sent an observation" in m for m in said) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        release.set()
        client.close()
    assert any("left while it sent an observation" in m for m in said), said
    assert not [m for m in said if "TimedObservation" in m]


def test_an_observation_on_its_way_when_a_robot_connects_is_not_served(
    served: tuple[Any, str], reading: threading.Event
) -> None:
    """The old robot's last observation reached the new connection's queue and was served: a
    chunk from another robot's frame (and, first, the new episode's z[0])."""
    import grpc

    _, address = served
    old, new, release = LeRobotClient(address), LeRobotClient(address), threading.Event()
    try:
        old.connect(FEATURES, actions_per_chunk=CHUNK)
        call = old.stub.SendObservations.future(held_stream(7, release))
        assert reading.wait(20), "the server did not read the observation"
        new.connect(FEATURES, actions_per_chunk=CHUNK)
        release.set()
        with pytest.raises(grpc.RpcError) as refused:
            call.result(timeout=30)
        assert refused.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "a client's Ready ended" in refused.value.details()
        assert new.actions() == []  # nothing of the old robot is served to the new one
        new.send(raw_observation(), timestep=0)
        assert new.actions()  # the new robot's own observation is
    finally:
        release.set()
        old.close()
        new.close()


def test_a_host_that_is_no_address_of_this_machine_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Not "(in use?); pick another --port": the port is not the problem (192.0.2.1: TEST-NET)."""
    monkeypatch.chdir(tmp_path)
    from frtc_data.errors import FrtcUserError
    from frtc_train.serving.setup import ServeSettings, build_server

    settings = ServeSettings("demo", str(tmp_path / "no_policy"), None, delay=2, host="192.0.2.1")
    with pytest.raises(FrtcUserError) as refused:
        build_server(settings)
    assert "--host 192.0.2.1 is no address of this machine" in str(refused.value)
    assert "--port" not in str(refused.value)


def test_an_ipv6_host_is_served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--host ::1`` (grpc wants ``[::1]:PORT``; it was refused as a port in use)."""
    import socket

    monkeypatch.chdir(tmp_path)
    from frtc_train.serving.setup import ServeSettings, build_server
    from tests.fixtures.serving_robot import make_runtime

    with socket.socket(socket.AF_INET6) as probe:
        try:
            probe.bind(("::1", 0))
        except OSError:
            pytest.skip("this machine has no IPv6 loopback")
    settings = ServeSettings("demo", "unused", None, delay=2, host="::1", port=0)
    server, _, port = build_server(settings, make_runtime())
    client = LeRobotClient(f"[::1]:{port}")
    try:
        client.connect(FEATURES, actions_per_chunk=CHUNK)
        client.send(raw_observation(), timestep=0)
        assert [a.get_timestep() for a in client.actions()][:1] == [2]
    finally:
        client.close()
        server.stop(grace=None)
