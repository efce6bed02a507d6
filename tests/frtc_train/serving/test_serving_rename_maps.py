"""``frtc-train serve`` with a deployment ``rename_map`` (``--option rename_map=...``).

A map that swaps two cameras (a robot whose cameras are mounted the other way round), one onto a
renamed fine-tune composed with a client's ``rename_map``: each client frame reaches the policy
slot LeRobot's own rename step gives it (checked by content), and the served chunk is LeRobot's
``predict_action_chunk`` on the batch that step renames. An adapter trained under one map and
served under another is refused naming the map to pass.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.serving.observations import check_spec
from tests.fixtures.serving_client import LeRobotClient, robot_features

IMG = "observation.images."
FRONT, WRIST, TOP, HAND = (IMG + n for n in ("front", "wrist", "top", "hand"))
BASE = tuple(f"{IMG}camera{i}" for i in (1, 2, 3))
OWN = {FRONT: BASE[0], WRIST: BASE[1]}  # the fine-tune's own map (lerobot-train --rename_map)
SWAP = {FRONT: WRIST, WRIST: FRONT}


def test_a_swapping_map_feeds_each_client_camera_under_its_own_name() -> None:
    """Under a deployment map front <-> wrist frtc names the camera in the policy's front slot
    'wrist' (its dataset key), and the checkpoint keys front / wrist alias each other: the
    client's 'front' is the dataset's front (LeRobot renames it to the policy's wrist), not the
    alias of the policy's front slot (it used to be: the swap was silently undone)."""
    from lerobot.async_inference.helpers import RemotePolicyConfig

    aliases = {FRONT: WRIST, WRIST: FRONT}  # camera_aliases of that policy
    cameras = dict.fromkeys(("front", "wrist"), (24, 40))
    specs = RemotePolicyConfig("smolvla", "unused", robot_features(["j"], cameras), 5)
    spec = check_spec(specs, [WRIST, FRONT], 1, aliases)
    assert spec.camera_sources() == {FRONT: "front", WRIST: "wrist"}


def build(kind: str, folder: Path, layout: str) -> Path:
    """``renamed``: base cameras camera1..3 fine-tuned on front + wrist; ``direct``: front +
    wrist under those keys."""
    from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla

    builder = build_tiny_smolvla if kind == "smolvla" else build_tiny_pi05
    if layout == "renamed":
        return builder(folder, cameras=BASE, rename_map=OWN, dataset_cameras=(FRONT, WRIST))
    return builder(folder)


def lerobot_chunk(
    kind: str, folder: Path, rename_map: dict[str, str], frames: dict[str, np.ndarray],
    state: np.ndarray, task: str,
) -> torch.Tensor:  # fmt: skip
    """LeRobot's chunk ``[H, A]`` (zero noise) for a robot whose frames are keyed by the
    dataset keys its rename step reads, as ``lerobot-eval --rename_map`` builds the policy."""
    from lerobot.policies.factory import make_pre_post_processors

    if kind == "smolvla":
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

        policy = SmolVLAPolicy.from_pretrained(folder)
    else:
        from lerobot.policies.pi05.modeling_pi05 import PI05Policy

        from frtc_data.testing.tiny_pi05 import pi05_construction

        with pi05_construction(json.loads((folder / "frtc_tiny_model.json").read_text())):
            policy = PI05Policy.from_pretrained(folder)
    overrides = {"rename_observations_processor": {"rename_map": rename_map}}
    pre, post = make_pre_post_processors(
        policy.config, pretrained_path=str(folder), preprocessor_overrides=overrides
    )
    batch: dict[str, Any] = {
        k: torch.from_numpy(f).permute(2, 0, 1)[None].float() / 255.0 for k, f in frames.items()
    }
    batch["observation.state"] = torch.from_numpy(state).float()[None]
    batch["task"] = [task]
    batch = pre(batch)
    noise = torch.zeros(1, policy.config.chunk_size, policy.config.max_action_dim)
    return post(policy.predict_action_chunk(batch, noise=noise))[0]


LEFT, RIGHT = IMG + "left", IMG + "right"
CASES = {  # layout, deployment map, client cameras, client rename_map, LeRobot's batch keys
    "swap-on-direct": ("direct", SWAP, ("front", "wrist"), {}, {"front": FRONT, "wrist": WRIST}),
    "new-robot-onto-fine-tune-with-client-map": (
        "renamed",
        {TOP: BASE[0], HAND: BASE[1]},
        ("left", "right"),
        {LEFT: TOP, RIGHT: HAND},
        {"left": TOP, "right": HAND},
    ),
}


@pytest.mark.parametrize("kind", ["smolvla", "pi05"])
@pytest.mark.parametrize("case", list(CASES))
def test_a_deployment_map_serves_lerobots_chunk_for_each_frame_in_its_slot(
    kind: str, case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from lerobot.async_inference.helpers import RemotePolicyConfig
    from lerobot.transport import services_pb2

    from frtc_train.serving.setup import ServeSettings, build_runtime, build_server

    layout, rename_map, sources, client_map, batch_keys = CASES[case]
    monkeypatch.chdir(tmp_path)  # LeRobot's server logs into ./logs
    folder = build(kind, tmp_path / "ckpt", layout)
    settings = ServeSettings(
        kind, str(folder), None, delay=2, mode="stale", port=0, obs_queue_timeout=5.0,
        noise_scale=0.0, policy_options={"rename_map": rename_map},
    )  # fmt: skip
    runtime = build_runtime(settings)
    slots: list[dict[str, int]] = []
    inner, mapped = runtime.next_chunk, runtime.policy.encoder.camera_map

    def spy(images, state, committed, pending=None, **kw):  # type: ignore[no-untyped-def]
        slots.append({mapped.policy_key(c): int(f[0, 0, 0]) for c, f in images.items()})
        return inner(images, state, committed, pending, **kw)

    runtime.next_chunk = spy  # type: ignore[method-assign]
    server, _, port = build_server(settings, runtime)
    joints = [f"j{i}.pos" for i in range(runtime.policy.state_dim)]
    rng = np.random.default_rng(0)
    frames = {s: rng.integers(0, 256, (24, 40, 3), dtype=np.uint8) for s in sources}
    for value, source in zip((10, 200), sources, strict=True):
        frames[source][0, 0] = value
    raw: dict[str, Any] = {j: 0.1 * i for i, j in enumerate(joints)}
    raw.update(frames, task="stack the cubes")
    connection = LeRobotClient(f"127.0.0.1:{port}")
    try:
        connection.stub.Ready(services_pb2.Empty())
        features = robot_features(joints, dict.fromkeys(sources, (24, 40)))
        specs = RemotePolicyConfig(kind, "unused", features, 8, rename_map=client_map)
        connection.stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(specs)))
        connection.send(raw, timestep=0)
        served = torch.stack([a.get_action() for a in connection.actions()])
    finally:
        connection.close()
        server.stop(grace=None)
    # LeRobot's rename step: dataset key -> the checkpoint's slot (unmapped keys pass through)
    expected = {
        rename_map.get(batch_keys[s], batch_keys[s]): v
        for s, v in zip(sources, (10, 200), strict=True)
    }
    assert slots == [expected]
    state = np.array([raw[j] for j in joints])
    keyed = {batch_keys[s]: f for s, f in frames.items()}
    reference = lerobot_chunk(kind, folder, rename_map, keyed, state, "stack the cubes")
    torch.testing.assert_close(served, reference.float(), rtol=1e-5, atol=1e-5)


def test_an_adapter_trained_under_one_map_is_refused_naming_the_map_to_serve(
    tmp_path: Path,
) -> None:
    """Trained on a cache read with top -> camera1, hand -> camera2; served with the map swapped,
    with other camera names, and with the checkpoint's own map: each refused in one line naming
    ``--option rename_map='...'``, and that option serves it."""
    from dataclasses import replace

    from frtc_train.adapter import CameraLayout, FutureRTCAdapter
    from frtc_train.policies.base import build_policy
    from frtc_train.serving.setup import ServeSettings, build_runtime
    from frtc_train.testing.tiny_vla import tiny_vla_adapter

    folder = build("smolvla", tmp_path / "ckpt", "renamed")
    trained = {TOP: BASE[0], HAND: BASE[1]}
    policy: Any = build_policy("smolvla", folder, device="cpu", rename_map=trained)
    config = replace(
        tiny_vla_adapter().config,
        cameras=[CameraLayout(key=c, grid=[4, 4], dim=32) for c in policy.cameras],
        encoder=policy.encoder_identity().to_json(),
    )
    FutureRTCAdapter(config).save_pretrained(tmp_path / "adapter")

    def settings(options: dict[str, Any]) -> ServeSettings:
        return ServeSettings(
            "smolvla", str(folder), str(tmp_path / "adapter"), delay=2, policy_options=options
        )

    option = f"--option rename_map='{json.dumps(dict(sorted(trained.items())))}'"
    for served in ({TOP: BASE[1], HAND: BASE[0]}, {IMG + "l": BASE[0], IMG + "r": BASE[1]}, None):
        options = {} if served is None else {"rename_map": served}
        with pytest.raises(FrtcUserError) as err:
            build_runtime(settings(options))
        assert "trained on latents whose cameras were read with rename_map" in str(err.value)
        assert f"give the policy {option}" in str(err.value)
        assert "\n" not in str(err.value)
    runtime = build_runtime(settings({"rename_map": trained}))
    assert runtime.policy.cameras == [TOP, HAND]
