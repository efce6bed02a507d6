"""``frtc-train serve`` with the cameras and motor values a user's robot brings.

Which client frame reaches which policy camera (a renamed fine-tune, client ``rename_map`` s
onto the dataset's names, onto the checkpoint's own keys, a swap, two cameras landing on one
slot), checked by the frames' content; and a motor value that is no number, named.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import grpc
import numpy as np
import pytest

from frtc_train.serving.observations import ObservationError, check_spec
from tests.fixtures.serving_client import LeRobotClient, robot_features
from tests.fixtures.serving_robot import (
    JOINTS,
    SOURCES,
    D,
    connected,
    raw_observation,
)

FRONT, WRIST = "observation.images.front", "observation.images.wrist"
BASE = tuple(f"observation.images.camera{i}" for i in (1, 2, 3))


def instructions(features: dict[str, Any], rename: dict[str, str], per_chunk: int = 5) -> Any:
    """The ``PolicySetup`` message ``RobotClient`` sends with ``--rename_map``."""
    from lerobot.async_inference.helpers import RemotePolicyConfig
    from lerobot.transport import services_pb2

    specs = RemotePolicyConfig("smolvla", "unused", features, per_chunk, rename_map=rename)
    return services_pb2.PolicySetup(data=pickle.dumps(specs))


def test_two_client_cameras_renamed_onto_one_policy_camera_are_refused(served) -> None:
    """``rename_map`` side -> scene on a robot that also has a 'scene' camera: either frame
    could have reached the policy's scene slot (the one listed last did); now refused."""
    from lerobot.transport import services_pb2

    cameras = dict.fromkeys(("side", *SOURCES), (32, 32))  # 'side' listed before 'scene'
    features = robot_features(JOINTS, cameras)
    connection = LeRobotClient(served[1])
    try:
        connection.stub.Ready(services_pb2.Empty())
        rename = {"observation.images.side": f"observation.images.{SOURCES[0]}"}
        with pytest.raises(grpc.RpcError) as err:
            connection.stub.SendPolicyInstructions(instructions(features, rename))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "cameras 'side' and 'scene' both feed camera 'observation.images.scene'" in (
            err.value.details()
        )
    finally:
        connection.close()


def test_a_camera_named_after_the_checkpoint_key_beside_the_dataset_name_is_refused() -> None:
    """A renamed fine-tune (front -> camera1): a robot with both a 'front' and a 'camera1'
    camera feeds the policy's front slot twice."""
    from lerobot.async_inference.helpers import RemotePolicyConfig

    aliases = {BASE[0]: FRONT, BASE[1]: WRIST}
    cameras = dict.fromkeys(("front", "camera1", "wrist"), (24, 40))
    specs = RemotePolicyConfig("smolvla", "unused", robot_features(JOINTS, cameras), 5)
    with pytest.raises(ObservationError, match="cameras 'front' and 'camera1' both feed camera"):
        check_spec(specs, [FRONT, WRIST], len(JOINTS), aliases)
    renamed = RemotePolicyConfig(
        "smolvla", "unused", robot_features(JOINTS, cameras), 5,
        rename_map={"observation.images.camera1": "observation.images.spare"},
    )  # fmt: skip
    spec = check_spec(renamed, [FRONT, WRIST], len(JOINTS), aliases)
    assert spec.camera_sources()[FRONT] == "front"


@pytest.mark.parametrize(
    "value, shown",
    [
        (None, "None"),
        ("0.5", "'0.5'"),
        ("abc", "'abc'"),
        (np.array([1.0, 2.0]), "ndarray of shape (2,)"),
    ],
    ids=["none", "numeric_string", "string", "array"],
)
def test_a_motor_value_that_is_no_number_is_refused_naming_the_motor(served, value, shown) -> None:
    with connected(served[1]) as client:
        with pytest.raises(grpc.RpcError) as err:
            client.send(raw_observation(**{JOINTS[1]: value}), timestep=1)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert f"the observation's '{JOINTS[1]}' is not a number ({shown}" in err.value.details()
        client.send(raw_observation(), timestep=2)
        assert client.actions()[0].get_timestep() == 2 + D


@pytest.mark.integration
def test_a_renamed_fine_tune_gets_each_client_frame_in_its_camera_slot(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SmolVLA fine-tuned with front -> camera1, wrist -> camera2, served without an adapter to
    robots whose cameras are 'top' and 'hand': a rename_map onto the dataset's names, onto the
    checkpoint's keys, and a swap each put the right frame (by content) in the right slot."""
    from lerobot.transport import services_pb2

    from frtc_train.serving.setup import ServeSettings, build_runtime, build_server
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    monkeypatch.chdir(tmp_path)
    folder = build_tiny_smolvla(
        tmp_path / "ckpt", cameras=BASE, rename_map={FRONT: BASE[0], WRIST: BASE[1]},
        dataset_cameras=(FRONT, WRIST),
    )  # fmt: skip
    settings = ServeSettings(
        "smolvla", str(folder), None, delay=2, mode="naive_async", port=0, obs_queue_timeout=5.0
    )
    runtime = build_runtime(settings)
    assert runtime.policy.cameras == [FRONT, WRIST]
    seen: list[dict[str, int]] = []
    inner = runtime.next_chunk

    def spy(images, state, committed, pending=None, **kw):  # type: ignore[no-untyped-def]
        seen.append({k: int(v[0, 0, 0]) for k, v in images.items()})
        return inner(images, state, committed, pending, **kw)

    runtime.next_chunk = spy  # type: ignore[method-assign]
    server, _, port = build_server(settings, runtime)
    joints = [f"j{i}.pos" for i in range(runtime.policy.state_dim)]
    features = robot_features(joints, {"top": (30, 50), "hand": (30, 50)})
    top, hand = "observation.images.top", "observation.images.hand"
    renames = [
        {top: FRONT, hand: WRIST},
        {top: BASE[0], hand: BASE[1]},
        {top: BASE[1], hand: FRONT},
    ]
    expected = [{FRONT: 10, WRIST: 200}, {FRONT: 10, WRIST: 200}, {FRONT: 200, WRIST: 10}]
    connection = LeRobotClient(f"127.0.0.1:{port}")
    try:
        for step, rename in enumerate(renames):
            connection.stub.Ready(services_pb2.Empty())
            connection.stub.SendPolicyInstructions(instructions(features, rename))
            raw: dict[str, Any] = {j: 0.1 * i for i, j in enumerate(joints)}
            raw.update(
                top=np.full((30, 50, 3), 10, np.uint8), hand=np.full((30, 50, 3), 200, np.uint8)
            )
            raw["task"] = "stack"
            connection.send(raw, timestep=step)
            chunk = connection.actions()
            assert [a.get_timestep() for a in chunk] == list(range(step + 2, step + 7))
    finally:
        connection.close()
        server.stop(grace=None)
    assert seen == expected
