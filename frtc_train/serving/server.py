"""LeRobot's async-inference ``PolicyServer``, with chunks from a :class:`FutureRTCRuntime`.

The protocol is LeRobot 0.6.1's own (``lerobot.transport.services.proto``, service
``AsyncInference``; its generated servicer and LeRobot's ``PolicyServer`` are the base):

- ``Ready``: a client (re)connects; the server forgets the previous connection. A client
  replaced that way (another peer's ``Ready`` came after its own) is refused with
  ``FAILED_PRECONDITION`` from then on, so a robot left running cannot mix into the new one.
- ``SendPolicyInstructions``: a pickled ``RemotePolicyConfig``. Its ``lerobot_features`` are
  checked against the served policy; its policy type and path are ignored (this server serves
  the frozen policy and adapter it was started with), ``actions_per_chunk`` caps each chunk.
- ``SendObservations``: a pickled ``TimedObservation`` (timestep ``g``) in LeRobot's chunked
  byte stream. It is checked when it arrives; a malformed one is refused with
  ``INVALID_ARGUMENT`` and one clear message, and the server keeps serving.
- ``GetActions``: a pickled ``list[TimedAction]`` for timesteps ``g + d, g + d + 1, ...``,
  timestamped ``t_g + (d + i) / fps``: the chunk aligned to execution time, computed from
  the observation of step ``g`` and the actions this server sent for ``g .. g + d - 1``
  (the committed actions, see :mod:`frtc_train.serving.actions`). It leaves when it is due
  (:func:`send_at`): LeRobot's client runs a chunk the moment it arrives and drops the actions
  still queued, so an early chunk would skip the committed actions it was computed after.

Like LeRobot's server, this one unpickles what clients send: listen on a trusted network only.
"""

from __future__ import annotations

import inspect
import math
import pickle  # nosec B403: LeRobot's protocol is pickled dataclasses
import threading
import time
from concurrent import futures
from dataclasses import dataclass
from typing import Any, NoReturn

import grpc
import torch
from lerobot.async_inference.configs import PolicyServerConfig
from lerobot.async_inference.helpers import TimedAction, TimedObservation
from lerobot.async_inference.policy_server import PolicyServer
from lerobot.transport import services_pb2, services_pb2_grpc
from lerobot.transport.utils import receive_bytes_in_chunks

from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import camera_aliases
from frtc_train.runtime.futurertc import FutureRTCRuntime, NonFiniteChunkError
from frtc_train.runtime.modes import GUIDED_MODES, SHIFTED_MODES
from frtc_train.serving.actions import ActionLog
from frtc_train.serving.observations import ClientSpec, ObservationError, check_spec, decode

REPLACED_PEERS_KEPT = 64  # the replaced clients remembered (one per Ready from a new robot)


class EndedConnectionError(FrtcUserError):
    """An observation of a connection that a ``Ready`` ended while it was on its way."""


@dataclass
class ReceivedObservation(TimedObservation):
    """A client's ``TimedObservation``, the server's ``time.time()`` when it arrived and the
    connection (a count of ``Ready`` / instructions) it arrived on."""

    received: float = 0.0
    connection: int = 0


def send_at(observation: ReceivedObservation, d: int, dt: float) -> float:
    """When (server ``time.time()``) the chunk of ``observation`` (step ``g``) is due to leave.

    LeRobot's client takes the observation of step ``g`` right after it sent the action of
    step ``g``, then runs one queued action per ``dt``; a chunk replaces its queue when it
    arrives. So the chunk (for ``g + d, ...``) must arrive between the actions of ``g + d - 1``
    and ``g + d``: it is aimed at ``(d - 0.5) dt`` after the capture, less the one-way latency
    it measures (the client's timestamp against this clock; clocks that disagree, a latency
    outside ``0 .. d dt``, count the arrival as the capture and the latency as 0).
    """
    captured, latency = observation.get_timestamp(), observation.received - observation.timestamp
    if not 0.0 <= latency <= d * dt:
        captured, latency = observation.received, 0.0
    return captured + (d - 0.5) * dt - latency


def _abort(context: Any, code: grpc.StatusCode, message: str) -> NoReturn:
    """End the call with ``code`` and ``message`` (outside gRPC: raise the user error)."""
    PolicyServer.logger.warning(message)
    if context is None:
        raise ObservationError(message)
    context.abort(code, message)
    raise AssertionError("grpc's abort returned")  # it raises; this keeps the contract visible


class FutureRTCPolicyServer(PolicyServer):
    """LeRobot's policy server; chunks start at ``g + d`` and come from ``runtime``.

    ``runtime``: a :class:`FutureRTCRuntime` (its ``delay`` is ``d``, in control steps of
    ``1 / config.fps`` s); ``seed``: the flow noise seed each connection restarts from.
    """

    def __init__(
        self, config: PolicyServerConfig, runtime: FutureRTCRuntime, *, seed: int = 0
    ) -> None:
        super().__init__(config)
        self.runtime, self.seed = runtime, int(seed)
        policy = runtime.policy
        self.cameras, self.state_dim = list(policy.cameras), int(policy.state_dim)
        self.log = ActionLog(policy.action_dim, runtime.rollforward)
        self.spec: ClientSpec | None = None
        self.takes_task = "task" in inspect.signature(policy.sample).parameters
        self.chunks_sent = 0
        self.owed = False  # a must-go observation was refused or failed: the next one must go
        self.slow_chunks = 0  # chunks slower than the delay on this connection
        self.peer: str | None = None  # the gRPC peer whose Ready opened this connection
        self.replaced: dict[str, str] = {}  # replaced peer -> the peer that replaced it
        self.connection = 0  # counts the connections: an observation is served on its own
        self.last_processed_obs: ReceivedObservation | None = None  # LeRobot's filter reads it
        self._lock = threading.Lock()

    def _new_connection(self, spec: ClientSpec | None = None) -> None:
        """Forget the previous client: its instructions, actions, first frame and noise."""
        with self._lock:
            self.connection += 1  # observations on their way from before are not served
            self.runtime.reset(seed=self.seed)  # the next observation becomes the adapter's z[0]
            self.log.clear()
            self.last_processed_obs = None
            self.fps_tracker.reset()
            self.spec = spec
            self.owed, self.slow_chunks = False, 0
            self.lerobot_features = None if spec is None else spec.features
            self.actions_per_chunk = None if spec is None else spec.actions_per_chunk

    # -- the AsyncInference service ------------------------------------------------------
    def Ready(self, request: Any, context: Any) -> Any:  # noqa: N802
        """A client connects (or reconnects): start from a clean connection."""
        self._take_over(None if context is None else context.peer())
        self._new_connection()
        return super().Ready(request, context)  # LeRobot's: a new, empty observation queue

    def _take_over(self, peer: str | None) -> None:
        """``peer`` owns the connection now; the previous owner, if another, is replaced."""
        with self._lock:
            if self.peer is not None and peer is not None and self.peer != peer:
                self.replaced[self.peer] = peer
                while len(self.replaced) > REPLACED_PEERS_KEPT:
                    del self.replaced[next(iter(self.replaced))]
            if peer is not None:
                self.replaced.pop(peer, None)
            self.peer = peer

    def _refuse_replaced(self, context: Any) -> None:
        """End the call of a client another client's ``Ready`` replaced.

        LeRobot's messages carry no client id, so clients are told apart by their gRPC peer
        (address and port of the connection). Only peers that were replaced are refused: a
        channel that reconnects on its own (a new port, no ``Ready``) is still served.
        """
        peer = None if context is None else context.peer()
        newer = self.replaced.get(peer) if peer is not None else None
        if newer is not None:
            _abort(
                context,
                grpc.StatusCode.FAILED_PRECONDITION,
                f"client {peer} was replaced: client {newer} connected (Ready) after it, and "
                "the server serves one robot at a time; stop this RobotClient (or restart it "
                "to take the connection back)",
            )

    def SendPolicyInstructions(self, request: Any, context: Any) -> Any:  # noqa: N802
        """Check the client's robot description against the served policy."""
        self._refuse_replaced(context)
        try:
            specs = pickle.loads(request.data)  # nosec B301: LeRobot's protocol
        except Exception as err:  # any undecodable payload is the client's error
            _abort(context, grpc.StatusCode.INVALID_ARGUMENT,
                   f"policy instructions are not a pickled RemotePolicyConfig ({err})")  # fmt: skip
        try:
            spec = check_spec(
                specs, self.cameras, self.state_dim, camera_aliases(self.runtime.policy)
            )
        except ObservationError as err:
            _abort(context, grpc.StatusCode.INVALID_ARGUMENT, str(err))
        self.logger.info(
            f"client {context.peer() if context is not None else '-'}: {spec.state_names} + "
            f"{', '.join(spec.camera_sources())}; {spec.actions_per_chunk} actions per chunk "
            f"(its policy '{specs.policy_type}' is ignored: this server serves its own)"
        )
        self._warn_about_chunk_length(spec.actions_per_chunk)
        self._new_connection(spec)
        return services_pb2.Empty()

    def _warn_about_chunk_length(self, per_chunk: int) -> None:
        """Log when ``actions_per_chunk`` cannot be met, or cannot keep the robot moving."""
        d = self.runtime.delay
        h = self.runtime.policy.chunk_size - (d if self.runtime.mode in SHIFTED_MODES else 0)
        if per_chunk > h:
            self.logger.warning(
                f"the client asks for {per_chunk} actions per chunk but the policy's chunk gives "
                f"{h} (mode {self.runtime.mode}, d = {d}): each chunk carries {h}; set "
                f"--actions_per_chunk={h} on the client"
            )
        if per_chunk <= d:
            self.logger.warning(
                f"actions_per_chunk {per_chunk} is at most the delay d = {d}: each chunk runs out "
                "before the next one can arrive, so the robot stops between chunks; set "
                f"--actions_per_chunk above {d} on the client"
            )

    def SendObservations(self, request_iterator: Any, context: Any) -> Any:  # noqa: N802
        """Receive one observation; refuse a malformed one with ``INVALID_ARGUMENT``.

        LeRobot's client clears its must-go flag when it sends a must-go observation and sets it
        again only when a chunk arrives. So after a refused must-go observation, the next good
        one goes past LeRobot's filter: otherwise a robot standing still (its queue is empty)
        sends observations the filter skips as too similar, and never gets a chunk again.
        """
        observation: Any = None
        self._refuse_replaced(context)
        connection = self.connection
        try:
            payload = receive_bytes_in_chunks(
                request_iterator, None, self.shutdown_event, self.logger
            )
        except grpc.RpcError:  # grpc ends the stream so when the client cancels the call
            payload = None
        if payload is None:  # the client stopped before TRANSFER_END, or the server stops
            if self.running:
                peer = "-" if context is None else context.peer()
                self.logger.info(f"client {peer} left while it sent an observation")
            return services_pb2.Empty()
        received = time.time()  # the client's timestamps are time.time() too
        if connection != self.connection:
            _abort(context, grpc.StatusCode.FAILED_PRECONDITION, ended(connection))
        try:
            observation = pickle.loads(payload)  # nosec B301: LeRobot's protocol
        except Exception as err:  # any undecodable payload is the client's error
            self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT,
                         f"the observation is not a pickled TimedObservation ({err})")  # fmt: skip
        if self.spec is None:
            message = (
                "no policy instructions yet: send them (SendPolicyInstructions) first; "
                "LeRobot's RobotClient sends them when it starts, so restart it"
            )
            _abort(context, grpc.StatusCode.FAILED_PRECONDITION, message)
        try:
            assert self.spec is not None
            decode(observation, self.spec, self.cameras)
        except ObservationError as err:
            self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT, str(err), observation)
        if self.owed:
            observation.must_go, self.owed = True, False
        self.fps_tracker.calculate_fps_metrics(observation.get_timestamp())
        arrived = ReceivedObservation(
            observation.timestamp, observation.timestep, observation.observation,
            observation.must_go, received=received, connection=connection,
        )  # fmt: skip
        with self._lock:
            if connection == self.connection:
                self._enqueue_observation(arrived)  # LeRobot's filter (must_go, similarity)
                return services_pb2.Empty()
        _abort(context, grpc.StatusCode.FAILED_PRECONDITION, ended(connection))

    def _refuse(
        self, context: Any, code: grpc.StatusCode, message: str, observation: Any = None
    ) -> NoReturn:
        """End an observation's call; a must-go one (or one unread) leaves a chunk owed."""
        if getattr(observation, "must_go", True) is not False:
            self.owed = True
        _abort(context, code, message)

    def GetActions(self, request: Any, context: Any) -> Any:  # noqa: N802
        """The chunk for the latest queued observation (``Empty`` if none came in time), sent
        when it is due (:func:`send_at`)."""
        del request  # google.protobuf Empty
        from queue import Empty

        self._refuse_replaced(context)
        try:
            observation = self.observation_queue.get(timeout=self.config.obs_queue_timeout)
        except Empty:
            return services_pb2.Empty()
        with self._predicted_timesteps_lock:
            self._predicted_timesteps.add(observation.get_timestep())
        try:
            chunk = self._predict_action_chunk(observation)
        except EndedConnectionError as err:
            _abort(context, grpc.StatusCode.FAILED_PRECONDITION, str(err))
        except NonFiniteChunkError:
            g = observation.get_timestep()
            message = (
                f"the policy returned a non-finite action for the observation of step {g}; "
                "nothing was sent (check the checkpoint and its dtype)"
            )
            self._refuse(context, grpc.StatusCode.INTERNAL, message, observation)
        except FrtcUserError as err:
            self._refuse(context, grpc.StatusCode.FAILED_PRECONDITION, str(err), observation)
        except Exception as err:  # report it to the client, keep serving
            self.logger.exception("inference failed")
            self._refuse(context, grpc.StatusCode.INTERNAL, f"inference failed: {err}", observation)
        due = send_at(observation, self.runtime.delay, self.config.environment_dt)
        self.shutdown_event.wait(max(0.0, due - time.time()))  # a stopping server sends at once
        return services_pb2.Actions(data=pickle.dumps(chunk))

    # -- one chunk ------------------------------------------------------------------------
    def _predict_action_chunk(self, observation_t: ReceivedObservation) -> list[TimedAction]:
        """Observation of step ``g`` -> ``TimedAction`` s for ``g + d, g + d + 1, ...``."""
        if self.spec is None:
            raise ObservationError("no policy instructions yet: send them before observations")
        obs = decode(observation_t, self.spec, self.cameras)
        g, d = int(observation_t.get_timestep()), self.runtime.delay
        started = time.perf_counter()
        with self._lock:
            if observation_t.connection != self.connection:
                raise EndedConnectionError(ended(observation_t.connection))
            committed = self.log.committed(g, d, obs.state)
            pending = self.log.pending(g + d) if self.runtime.mode in GUIDED_MODES else None
            task = obs.task if self.takes_task else None
            plan = self.runtime.next_chunk(obs.images, obs.state, committed, pending, task=task)
            actions = plan.actions[: self.spec.actions_per_chunk]  # finite (the runtime checks)
            self.log.record(g + d, actions)
            self.log.forget_before(g)
            self.last_processed_obs = observation_t
            self.chunks_sent += 1
        took = time.perf_counter() - started
        if took > d * self.config.environment_dt:
            self.slow_chunks += 1
            if math.log10(self.slow_chunks).is_integer():  # the 1st, 10th, 100th...: not a flood
                self.logger.warning(
                    f"chunk for step {g} took {took * 1000:.0f} ms, more than the delay d = {d} "
                    f"steps ({d * self.config.environment_dt * 1000:.0f} ms; "
                    f"{self.slow_chunks} such chunks on this connection): raise --delay"
                )
        t0, dt = observation_t.get_timestamp(), self.config.environment_dt
        return [
            TimedAction(timestamp=t0 + (d + i) * dt, timestep=g + d + i,
                        action=torch.from_numpy(a).float())
            for i, a in enumerate(actions)
        ]  # fmt: skip


def ended(connection: int) -> str:
    """The refusal of an observation that arrived on ``connection``, which a Ready ended."""
    return (
        f"the observation came on connection #{connection}, which a client's Ready ended while "
        "it was on its way; it is not served (a RobotClient that was restarted sends again)"
    )


def listen(host: str, port: int, workers: int = 4) -> tuple[grpc.Server, int]:
    """A gRPC server bound to ``host:port`` (0: a free port), not started: ``(server, port)``.

    Binding comes before loading the models, so a taken port fails in a second, not after a
    VLA has loaded.
    """
    pool = futures.ThreadPoolExecutor(max_workers=workers)
    server = grpc.server(pool, options=[("grpc.so_reuseport", 0)])  # a taken port fails
    literal = ":" in host and not host.startswith("[")  # an IPv6 address: grpc needs [::1]:P
    try:
        bound = server.add_insecure_port(f"[{host}]:{port}" if literal else f"{host}:{port}")
    except RuntimeError:
        bound = 0
    if not bound:
        server.stop(grace=None)
        raise FrtcUserError(bind_problem(host, port))
    return server, bound


def bind_problem(host: str, port: int) -> str:
    """Why ``host:port`` cannot be listened on, as the OS tells a plain socket (grpc's error
    names no cause): the port is taken, or the host is no address of this machine."""
    import errno
    import socket

    foreign = (
        f"cannot listen on {host}:{port}: --host {host} is no address of this machine; pass one "
        "of its own (127.0.0.1, the LAN address the robot reaches, or 0.0.0.0 for all)"
    )
    try:
        addresses = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)
    except OSError:
        return foreign
    for family, kind, proto, _, address in addresses:
        with socket.socket(family, kind, proto) as probe:
            try:
                probe.bind(address)
            except OSError as err:
                if err.errno == errno.EADDRNOTAVAIL:
                    return foreign
                cause = "the port is in use" if err.errno == errno.EADDRINUSE else err.strerror
                return f"cannot listen on {host}:{port}: {cause}; pick another --port"
    return f"cannot listen on {host}:{port}; pick another --port or --host"


def start_server(servicer: FutureRTCPolicyServer, server: grpc.Server) -> None:
    """Serve ``servicer`` on ``server`` (from :func:`listen`)."""
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(servicer, server)
    server.start()


def stop_server(servicer: FutureRTCPolicyServer, server: grpc.Server, grace: float = 1.0) -> None:
    """Stop taking calls, end the calls in flight (at most ``grace`` s) and wait for them."""
    servicer.shutdown_event.set()  # LeRobot's chunked receive loops stop reading
    server.stop(grace=grace).wait(timeout=grace + 5.0)
