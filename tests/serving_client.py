"""The client side of LeRobot's async-inference protocol, as LeRobot's ``RobotClient`` speaks it.

Built from LeRobot's own pieces (generated ``AsyncInferenceStub``, ``send_bytes_in_chunks``,
``RemotePolicyConfig``, ``TimedObservation``, ``grpc_channel_options``), without a robot, so a
test can choose every observation and timestep.
"""

from __future__ import annotations

import pickle
from typing import Any

import numpy as np


def robot_features(joints: list[str], cameras: dict[str, tuple[int, int]]) -> dict[str, Any]:
    """LeRobot dataset features of a robot with ``joints`` and ``cameras`` (name -> (H, W))."""
    from lerobot.async_inference.helpers import map_robot_keys_to_lerobot_features

    class Described:  # the one attribute map_robot_keys_to_lerobot_features reads
        def __init__(self) -> None:
            self.observation_features: dict[str, Any] = dict.fromkeys(joints, float)
            self.observation_features.update({c: (h, w, 3) for c, (h, w) in cameras.items()})

    return map_robot_keys_to_lerobot_features(Described())  # type: ignore[arg-type]


class LeRobotClient:
    """One connection: ``Ready`` + ``SendPolicyInstructions``, then observations and chunks."""

    def __init__(self, address: str) -> None:
        import grpc
        from lerobot.transport import services_pb2_grpc
        from lerobot.transport.utils import grpc_channel_options

        self.channel = grpc.insecure_channel(address, grpc_channel_options())
        self.stub = services_pb2_grpc.AsyncInferenceStub(self.channel)

    def connect(self, features: dict[str, Any], actions_per_chunk: int = 8) -> None:
        """The handshake RobotClient.start() does."""
        from lerobot.async_inference.helpers import RemotePolicyConfig
        from lerobot.transport import services_pb2

        self.stub.Ready(services_pb2.Empty())
        specs = RemotePolicyConfig("smolvla", "unused/path", features, actions_per_chunk)
        self.stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(specs)))

    def send_bytes(self, payload: bytes) -> None:
        """Stream ``payload`` as one observation (LeRobot's chunked transfer)."""
        from lerobot.transport import services_pb2
        from lerobot.transport.utils import send_bytes_in_chunks

        self.stub.SendObservations(send_bytes_in_chunks(payload, services_pb2.Observation))

    def send(self, raw: dict[str, Any], timestep: int, timestamp: float = 100.0) -> None:
        """Send ``raw`` as the must-go observation of ``timestep``."""
        from lerobot.async_inference.helpers import TimedObservation

        obs = TimedObservation(timestamp=timestamp, timestep=timestep, observation=raw)
        obs.must_go = True
        self.send_bytes(pickle.dumps(obs))

    def actions(self) -> list[Any]:
        """``GetActions``: the chunk as ``list[TimedAction]`` (``[]`` for an empty reply)."""
        from lerobot.transport import services_pb2

        reply = self.stub.GetActions(services_pb2.Empty())
        return pickle.loads(reply.data) if reply.data else []

    def close(self) -> None:
        self.channel.close()


def stacked(chunk: list[Any]) -> np.ndarray:
    """``list[TimedAction]`` -> ``[n, A]`` float64."""
    return np.stack([a.get_action().double().numpy() for a in chunk])
