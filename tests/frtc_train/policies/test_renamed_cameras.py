"""A LeRobot fine-tune that reads its dataset's cameras under other names (``--rename_map``).

The usual SmolVLA fine-tune: the base model's cameras are ``camera1``..``camera3``, the
dataset has ``front`` and ``wrist``, ``lerobot-train --rename_map`` maps them onto ``camera1``
and ``camera2`` and ``camera3`` is never fed. frtc must name the cameras as the dataset does
and give the policy exactly what LeRobot's own path gives it: the reference is LeRobot's
untouched ``from_pretrained`` + the checkpoint's processors + ``predict_action_chunk`` on a
batch keyed by the dataset's cameras.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla
from tests.fixtures.lerobot_inputs import lerobot_batch, lerobot_reference, make_inputs

FRONT, WRIST = "observation.images.front", "observation.images.wrist"
BASE = tuple(f"observation.images.camera{i}" for i in (1, 2, 3))
RENAME = {FRONT: BASE[0], WRIST: BASE[1]}
BUILDERS = {"smolvla": build_tiny_smolvla, "pi05": build_tiny_pi05}


def fine_tune(kind: str, folder: Path, empty_cameras: int = 0) -> Path:
    """A tiny ``kind`` checkpoint with the base cameras, fine-tuned on front + wrist."""
    path = BUILDERS[kind](folder, cameras=BASE, rename_map=RENAME, dataset_cameras=(FRONT, WRIST))
    if empty_cameras:
        import json

        config = json.loads((path / "config.json").read_text())
        config["empty_cameras"] = empty_cameras
        (path / "config.json").write_text(json.dumps(config))
    return path


@pytest.mark.parametrize("kind", ["smolvla", "pi05"])
@pytest.mark.parametrize("empty", [0, 1])
def test_a_renamed_fine_tune_reads_the_dataset_cameras_as_lerobot_does(
    kind: str, empty: int, tmp_path: Path
) -> None:
    folder = fine_tune(kind, tmp_path / "ckpt", empty)
    backend = build_policy(kind, folder, device="cpu", task="stack")
    assert backend.cameras == [FRONT, WRIST]  # the dataset's names, camera3 never fed
    policy, pre, post = lerobot_reference(kind, folder)
    frames, state, noise = make_inputs(backend, 3)
    assert sorted(frames) == [FRONT, WRIST]
    reference = post(
        policy.predict_action_chunk(pre(lerobot_batch(frames, state, "stack")), noise=noise)
    )
    chunk = backend.sample(backend.encode(frames), state, noise)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)


def test_the_cache_records_the_rename_and_the_encoder_names_dataset_cameras(
    tmp_path: Path,
) -> None:
    from frtc_data.cache.build import CacheRequest, build_cache
    from frtc_data.cache.format import LatentCache
    from tests.fixtures.dataset_factory import make_lerobot_dataset

    folder = fine_tune("smolvla", tmp_path / "ckpt")
    dataset = make_lerobot_dataset(
        tmp_path / "ds",
        episode_lengths=(4, 3),
        state_dim=6,
        cameras={"front": (24, 40), "wrist": (24, 40)},
    )
    out = tmp_path / "cache"
    build_cache(
        CacheRequest(dataset, "smolvla", out, checkpoint=folder, device="cpu", progress=False)
    )
    cache = LatentCache(out)
    assert cache.cameras == [FRONT, WRIST]
    config = cache.manifest.encoder.config
    assert config["camera_rename"] == RENAME and config["unfed_cameras"] == [BASE[2]]
    policy = build_policy("smolvla", folder, device="cpu")
    rows = np.arange(3)
    latents = {c: torch.from_numpy(cache.latents_as_float32(c, rows)) for c in cache.cameras}
    state = torch.from_numpy(np.array(cache.state[:3]))
    noise = torch.randn(3, policy.chunk_size, policy.policy_action_dim)
    assert torch.isfinite(policy.sample(latents, state, noise)).all()


def test_policy_names_and_unfed_cameras_are_refused_with_what_to_pass(tmp_path: Path) -> None:
    folder = fine_tune("smolvla", tmp_path / "ckpt")
    encoder = build_encoder("smolvla", folder, device="cpu")
    frames = torch.zeros(1, 24, 40, 3, dtype=torch.uint8)
    with pytest.raises(FrtcUserError, match=r"from the dataset's 'observation\.images\.front'"):
        encoder.encode(frames, BASE[0])
    with pytest.raises(FrtcUserError, match="never fed in its training"):
        encoder.encode(frames, BASE[2])


def test_a_rename_onto_one_camera_twice_is_refused(tmp_path: Path) -> None:
    folder = build_tiny_smolvla(
        tmp_path / "ckpt", cameras=BASE, rename_map={FRONT: BASE[0], WRIST: BASE[0]}
    )
    with pytest.raises(FrtcUserError, match=r"renames both .* to the camera"):
        build_encoder("smolvla", folder, device="cpu")


def test_without_camera_statistics_every_declared_camera_is_read(tmp_path: Path) -> None:
    """A checkpoint whose normaliser has no image statistics: nothing says a camera was
    unfed, so all three are read, the renamed two under the dataset's names."""
    folder = build_tiny_smolvla(tmp_path / "ckpt", cameras=BASE, rename_map=RENAME)
    backend = build_policy("smolvla", folder, device="cpu")
    assert backend.cameras == [FRONT, WRIST, BASE[2]]


def test_serve_takes_a_client_rename_onto_the_checkpoint_keys(tmp_path: Path) -> None:
    """LeRobot's own server needs a client rename_map onto the checkpoint's keys
    (``front`` -> ``camera1``); frtc's server takes that client as it is, and one that sends
    the dataset's names with no rename_map too."""
    from lerobot.async_inference.helpers import RemotePolicyConfig

    from frtc_train.policies.base import camera_aliases
    from frtc_train.serving.observations import check_spec

    backend = build_policy("smolvla", fine_tune("smolvla", tmp_path / "ckpt"), device="cpu")
    aliases = camera_aliases(backend)
    assert aliases == {BASE[0]: FRONT, BASE[1]: WRIST}
    names = [f"j{i}.pos" for i in range(backend.state_dim)]
    image = {"dtype": "video", "shape": (24, 40, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": names},
        "observation.images.top": image,
        "observation.images.hand": image,
    }
    client = RemotePolicyConfig("smolvla", "unused", features, 8)
    client.rename_map = {"observation.images.top": BASE[0], "observation.images.hand": BASE[1]}
    spec = check_spec(client, backend.cameras, backend.state_dim, aliases)
    assert spec.camera_sources() == {FRONT: "top", WRIST: "hand"}
    client.rename_map = {"observation.images.top": FRONT, "observation.images.hand": WRIST}
    assert check_spec(client, backend.cameras, 6, aliases).camera_sources() == {
        FRONT: "top",
        WRIST: "hand",
    }
