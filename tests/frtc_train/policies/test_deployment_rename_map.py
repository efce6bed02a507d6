"""A ``rename_map`` given at deployment only (``lerobot-eval --rename_map``, ``lerobot-rollout
--rename_map``): a new robot's cameras ``top`` / ``hand`` read as the checkpoint's keys.

LeRobot 0.6.1 passes such a map as the ``rename_observations_processor`` override of
``make_pre_post_processors`` and ``DataProcessorPipeline._instantiate_step`` merges
``{**saved_config, **override}``: the map *replaces* the checkpoint's own (``lerobot-train
--rename_map``) whole. The reference is LeRobot's untouched ``from_pretrained`` + the
checkpoint's processors with that override (as ``lerobot-eval`` builds them) +
``predict_action_chunk`` on a batch keyed by the new robot's cameras.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla
from tests.fixtures.lerobot_inputs import lerobot_batch, make_inputs

IMAGES = "observation.images."
FRONT, WRIST = IMAGES + "front", IMAGES + "wrist"
TOP, HAND, SIDE = IMAGES + "top", IMAGES + "hand", IMAGES + "side"
BASE = tuple(f"{IMAGES}camera{i}" for i in (1, 2, 3))
OWN = {FRONT: BASE[0], WRIST: BASE[1]}  # the fine-tune's own map (lerobot-train --rename_map)
BUILDERS: dict[str, Callable[..., Path]] = {"smolvla": build_tiny_smolvla, "pi05": build_tiny_pi05}


def checkpoint(kind: str, folder: Path, layout: str) -> Path:
    """``renamed``: base cameras camera1..3 fine-tuned on front + wrist (camera3 never fed);
    ``direct``: a checkpoint that reads front + wrist under those keys."""
    if layout == "renamed":
        return BUILDERS[kind](folder, cameras=BASE, rename_map=OWN, dataset_cameras=(FRONT, WRIST))
    return BUILDERS[kind](folder)


def lerobot_deployment(kind: str, folder: Path, rename_map: dict[str, str]) -> tuple:
    """LeRobot's policy and processors as ``lerobot-eval --rename_map`` builds them."""
    from lerobot.policies.factory import make_pre_post_processors

    if kind == "smolvla":
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

        policy = SmolVLAPolicy.from_pretrained(folder)
    else:
        from lerobot.policies.pi05.modeling_pi05 import PI05Policy

        from frtc_data.testing.tiny_pi05 import pi05_construction

        spec = json.loads((folder / "frtc_tiny_model.json").read_text())
        with pi05_construction(spec):
            policy = PI05Policy.from_pretrained(folder)
    overrides = {"rename_observations_processor": {"rename_map": rename_map}}
    pre, post = make_pre_post_processors(
        policy.config, pretrained_path=str(folder), preprocessor_overrides=overrides
    )
    return policy, pre, post


CASES = {  # layout, deployment map, frtc's cameras under it
    "new-robot-onto-fine-tune": ("renamed", {TOP: BASE[0], HAND: BASE[1]}, [TOP, HAND]),
    "third-camera-onto-unfed": (
        "renamed",
        {TOP: BASE[0], HAND: BASE[1], SIDE: BASE[2]},
        [TOP, HAND, SIDE],
    ),
    "empty-map-drops-own": ("renamed", {}, [BASE[0], BASE[1]]),
    "new-robot-onto-direct": ("direct", {TOP: FRONT, HAND: WRIST}, [TOP, HAND]),
    "partial-map-passes-through": ("direct", {TOP: FRONT}, [TOP, WRIST]),
}


@pytest.mark.parametrize("kind", ["smolvla", "pi05"])
@pytest.mark.parametrize("case", list(CASES))
def test_a_deployment_rename_map_gives_lerobots_chunks(
    kind: str, case: str, tmp_path: Path
) -> None:
    layout, rename_map, cameras = CASES[case]
    folder = checkpoint(kind, tmp_path / "ckpt", layout)
    backend: Any = build_policy(kind, folder, device="cpu", task="stack", rename_map=rename_map)
    assert backend.cameras == cameras
    frames, state, noise = make_inputs(backend, 5)
    policy, pre, post = lerobot_deployment(kind, folder, rename_map)
    batch = pre(lerobot_batch(frames, state, "stack"))  # LeRobot's own rename step
    assert all(key in batch for key in backend.encoder.camera_map.policy_keys)
    reference = post(policy.predict_action_chunk(batch, noise=noise))
    chunk = backend.sample(backend.encode(frames), state, noise)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind", ["smolvla", "pi05"])
def test_the_encoder_takes_the_map_and_gives_the_checkpoints_latents(
    kind: str, tmp_path: Path
) -> None:
    """cache-latents' ``--option rename_map='{...}'`` (parsed as JSON) reaches the encoder; its
    latents of ``top`` are the checkpoint's own encoder's latents of what it reads as front."""
    from frtc_data.cli.cache_latents import parse_options

    folder = checkpoint(kind, tmp_path / "ckpt", "renamed")
    options = parse_options([f"rename_map={json.dumps({TOP: BASE[0], HAND: BASE[1]})}"])
    mapped: Any = build_encoder(kind, folder, device="cpu", **options)
    own: Any = build_encoder(kind, folder, device="cpu")
    assert mapped.cameras == [TOP, HAND] and own.cameras == [FRONT, WRIST]
    frames = torch.randint(0, 256, (2, 24, 40, 3), dtype=torch.uint8)
    torch.testing.assert_close(mapped.encode(frames, TOP), own.encode(frames, FRONT))
    config = mapped.identity().config
    assert config["camera_rename"] == {HAND: BASE[1], TOP: BASE[0]}
    assert config["unfed_cameras"] == [BASE[2]]
    assert own.identity().config["camera_rename"] == OWN
    with pytest.raises(FrtcUserError, match=r"from the dataset's '.*top' \(the rename_map option"):
        mapped.encode(frames, BASE[0])


def test_a_cache_made_with_one_map_is_refused_for_a_recipe_with_another(tmp_path: Path) -> None:
    from frtc_data.cache.build import CacheRequest, build_cache
    from frtc_data.cache.format import LatentCache
    from frtc_train.adapter.options import FrozenPolicyConfig
    from frtc_train.adapter.task import _check_encoder, load_frozen_policy
    from tests.fixtures.dataset_factory import make_lerobot_dataset

    folder = checkpoint("smolvla", tmp_path / "ckpt", "renamed")
    dataset = make_lerobot_dataset(
        tmp_path / "ds",
        episode_lengths=(4, 3),
        state_dim=6,
        cameras={"top": (24, 40), "hand": (24, 40)},
    )
    rename_map = {TOP: BASE[0], HAND: BASE[1]}
    out = tmp_path / "cache"
    request = CacheRequest(
        dataset,
        "smolvla",
        out,
        checkpoint=folder,
        device="cpu",
        options={"rename_map": rename_map},
        progress=False,
    )
    build_cache(request)
    cache = LatentCache(out)
    assert cache.cameras == [TOP, HAND]
    assert cache.manifest.encoder.config["camera_rename"] == rename_map

    def recipe_policy(options: dict[str, Any]) -> tuple[Any, Any]:
        config = FrozenPolicyConfig("smolvla", str(folder), options)
        return load_frozen_policy(config, torch.device("cpu")), config

    policy, config = recipe_policy({"rename_map": rename_map})  # recipe policy.options
    _check_encoder(cache, policy, config)  # the same map: accepted
    rows = np.arange(3)
    latents = {c: torch.from_numpy(cache.latents_as_float32(c, rows)) for c in cache.cameras}
    noise = torch.randn(3, policy.chunk_size, policy.policy_action_dim)
    state = torch.from_numpy(np.array(cache.state[:3]))
    assert torch.isfinite(policy.sample(latents, state, noise)).all()
    for other in ({TOP: BASE[1], HAND: BASE[0]}, {}):
        policy, config = recipe_policy({"rename_map": other})
        with pytest.raises(FrtcUserError, match=r"differ in config \(camera_rename\)"):
            _check_encoder(cache, policy, config)
    policy, config = recipe_policy({})  # the checkpoint's own map (front, wrist)
    with pytest.raises(FrtcUserError, match=r"differ in config \(camera_rename\)"):
        _check_encoder(cache, policy, config)


BAD_MAPS = {  # layout, rename_map, the error
    "not-a-mapping": ("direct", f"{TOP}:{FRONT}", r"rename_map must map .* got '"),
    "a-list": ("direct", [TOP, FRONT], r"rename_map must map dataset camera keys"),
    "not-strings": ("direct", {TOP: 3}, r"rename_map must map dataset camera keys"),
    "short-name": ("direct", {"top": FRONT}, r"names 'top', which is not a camera key"),
    "unread-key": (
        "direct",
        {TOP: IMAGES + "frnt"},
        r"'.*frnt', which this checkpoint does not read \(did you mean '.*front'.*\); its "
        r"cameras are",
    ),
    "training-dataset-key": (
        "renamed",
        {TOP: FRONT},
        r"reads as '.*camera1' through its own rename_map; a rename_map given at deployment "
        r"replaces .*: map '.*top' onto '.*camera1'",
    ),
    "two-onto-one": ("renamed", {TOP: BASE[0], HAND: BASE[0]}, r"sends both '.*hand' and '.*top'"),
    "fed-camera-renamed-away": (
        "direct",
        {WRIST: FRONT},
        r"renames '.*wrist' to '.*front', so no dataset camera feeds the checkpoint's camera",
    ),
}


@pytest.mark.parametrize("builder", ["encoder", "policy"])
@pytest.mark.parametrize("kind", ["smolvla", "pi05"])
@pytest.mark.parametrize("case", list(BAD_MAPS))
def test_a_bad_rename_map_is_one_line_naming_it(
    builder: str, kind: str, case: str, tmp_path: Path
) -> None:
    layout, rename_map, message = BAD_MAPS[case]
    folder = checkpoint(kind, tmp_path / "ckpt", layout)
    build = build_encoder if builder == "encoder" else build_policy
    with pytest.raises(FrtcUserError, match=message) as caught:
        build(kind, folder, device="cpu", rename_map=rename_map)
    assert "\n" not in str(caught.value)


def test_a_bad_map_is_refused_before_the_weights_load(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import frtc_data.encoders.smolvla as smolvla

    folder = checkpoint("smolvla", tmp_path / "ckpt", "direct")
    loads = SimpleNamespace(count=0)

    def counting(*args: Any, **kwargs: Any) -> Any:
        loads.count += 1
        raise AssertionError("weights loaded")

    monkeypatch.setattr(smolvla, "load_smolvla_weights", counting)
    with pytest.raises(FrtcUserError, match="does not read"):
        build_encoder("smolvla", folder, device="cpu", rename_map={TOP: IMAGES + "frnt"})
    assert loads.count == 0
