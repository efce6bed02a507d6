"""The ``smolvla`` encoder and frozen policy on a tiny random SmolVLA built offline.

The reference is LeRobot's own path, untouched: ``SmolVLAPolicy.from_pretrained`` + the
checkpoint's processors + ``predict_action_chunk`` / ``select_action``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_pi05, build_tiny_smolvla
from tests.fixtures.lerobot_inputs import B, lerobot_batch, make_inputs

REAL = os.environ.get("FRTC_SMOLVLA_CHECKPOINT")  # optionally also test a real local checkpoint


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_tiny_smolvla(tmp_path_factory.mktemp("smolvla") / "pretrained_model")


@pytest.fixture(scope="module", params=["tiny", "real"] if REAL else ["tiny"])
def checkpoint(request: pytest.FixtureRequest, tiny: Path) -> Path:
    return Path(str(REAL)) if request.param == "real" else tiny


@pytest.fixture(scope="module")
def backend(checkpoint: Path):
    return build_policy("smolvla", checkpoint, device="cpu", task="pick up the cube")


@pytest.fixture(scope="module")
def tiny_backend(tiny: Path):
    return build_policy("smolvla", tiny, device="cpu", task="pick up the cube")


@pytest.fixture(scope="module")
def original(checkpoint: Path):
    """LeRobot's unmodified policy and processors for the same folder."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    policy = SmolVLAPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    return policy, pre, post


def test_encode_returns_the_tensor_lerobots_forward_computes(backend, original) -> None:
    policy, pre, _ = original
    seen: list[torch.Tensor] = []
    connector = policy.model.vlm_with_expert.get_vlm_model().connector
    hook = connector.register_forward_hook(lambda _m, _i, out: seen.append(out.detach().clone()))
    frames, state, noise = make_inputs(backend, 0)
    try:
        policy.predict_action_chunk(
            pre(lerobot_batch(frames, state, "pick up the cube")), noise=noise
        )
    finally:
        hook.remove()
    latents = backend.encode(frames)
    assert len(seen) == len(backend.cameras)
    for cam, internal in zip(backend.cameras, seen, strict=True):
        tokens = backend.encoder.grid[0] * backend.encoder.grid[1]
        assert latents[cam].shape == (B, tokens, backend.encoder.dim)
        torch.testing.assert_close(latents[cam], internal, rtol=0, atol=0)


def test_sample_with_latents_equals_predict_action_chunk(backend, original) -> None:
    policy, pre, post = original
    frames, state, noise = make_inputs(backend, 1)
    reference = post(
        policy.predict_action_chunk(
            pre(lerobot_batch(frames, state, "pick up the cube")), noise=noise
        )
    )
    chunk = backend.sample(backend.encode(frames), state, noise)
    assert chunk.shape == (B, backend.chunk_size, backend.action_dim)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)


def test_sample_equals_select_action_for_the_same_noise(backend, original) -> None:
    policy, pre, post = original
    frames, state, noise = make_inputs(backend, 2)
    policy.reset()
    first = post(policy.select_action(pre(lerobot_batch(frames, state, "stack")), noise=noise))
    chunk = backend.sample(backend.encode(frames), state, noise, task="stack")
    torch.testing.assert_close(chunk[:, 0], first, rtol=1e-5, atol=1e-5)


def test_registered_encoder_matches_policy_encode(checkpoint: Path, backend) -> None:
    encoder = build_encoder("smolvla", checkpoint, device="cpu")
    frames, _, _ = make_inputs(backend, 6)
    cam = backend.cameras[0]
    torch.testing.assert_close(encoder.encode(frames[cam], cam), backend.encode(frames)[cam])
    assert not hasattr(encoder.policy.model.vlm_with_expert, "lm_expert")  # vision only
    ident = encoder.identity()
    assert ident.name == "smolvla" and len(ident.weights_sha256) == 64
    assert ident == build_encoder("smolvla", checkpoint, device="cpu").identity()


def test_tiny_model_has_the_documented_layout(tiny_backend) -> None:
    assert tiny_backend.encoder.grid == (4, 4) and tiny_backend.encoder.dim == 32
    assert tiny_backend.cameras == list(DEFAULT_CAMERAS)
    assert (tiny_backend.state_dim, tiny_backend.action_dim) == (6, 5)
    assert (tiny_backend.chunk_size, tiny_backend.policy_action_dim) == (8, 8)


def test_moved_checkpoint_finds_its_bundled_vlm(tiny: Path, tiny_backend, tmp_path: Path) -> None:
    moved = tmp_path / "elsewhere"
    shutil.copytree(tiny, moved)
    config = json.loads((moved / "config.json").read_text())
    config["vlm_model_name"] = str(tmp_path / "gone")
    (moved / "config.json").write_text(json.dumps(config))
    encoder = build_encoder("smolvla", moved, device="cpu")
    frames, _, _ = make_inputs(tiny_backend, 7)
    cam = tiny_backend.cameras[0]
    reference = tiny_backend.encoder.encode(frames[cam], cam)
    torch.testing.assert_close(encoder.encode(frames[cam], cam), reference)


def test_bfloat16_vlm_runs_and_stays_close(tiny: Path, tiny_backend) -> None:
    half = build_policy("smolvla", tiny, device="cpu", dtype="bfloat16", task="pick up the cube")
    assert half.policy.model.vlm_with_expert.vlm.dtype == torch.bfloat16
    frames, state, noise = make_inputs(tiny_backend, 8)
    latents = half.encode(frames)
    assert latents[tiny_backend.cameras[0]].dtype == torch.float32
    chunk = half.sample(latents, state, noise)
    assert torch.isfinite(chunk).all()
    reference = tiny_backend.sample(tiny_backend.encode(frames), state, noise)
    assert not torch.equal(chunk, reference)
    assert (chunk - reference).abs().max() < 0.25 * reference.abs().max()


def test_user_errors_name_the_problem(tiny_backend, tmp_path: Path) -> None:
    backend = tiny_backend
    with pytest.raises(FrtcUserError, match="does not exist"):
        build_encoder("smolvla", tmp_path / "missing")
    with pytest.raises(FrtcUserError, match="needs a checkpoint"):
        build_encoder("smolvla", None)
    with pytest.raises(FrtcUserError, match="has no option 'grid'"):
        build_encoder("smolvla", backend.encoder.checkpoint, grid=8)
    with pytest.raises(FrtcUserError, match="did you mean 'task'"):
        build_policy("smolvla", backend.encoder.checkpoint, tsk="pick")
    pi05 = build_tiny_pi05(tmp_path / "pi05")
    with pytest.raises(FrtcUserError, match="'pi05' policy, not 'smolvla'"):
        build_encoder("smolvla", pi05)
    frames, state, noise = make_inputs(backend, 9)
    with pytest.raises(FrtcUserError, match="is not an input"):
        backend.encoder.encode(frames[backend.cameras[0]], "observation.images.frnt")
    latents = backend.encode(frames)
    del latents[backend.cameras[1]]
    with pytest.raises(FrtcUserError, match="no latent for camera"):
        backend.sample(latents, state, noise)
    with pytest.raises(FrtcUserError, match="state must be"):
        backend.sample(backend.encode(frames), state[:, :3], noise)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_bfloat16_matches_cpu_closely(tiny: Path, tiny_backend) -> None:
    gpu = build_policy("smolvla", tiny, device="cuda", dtype="bfloat16", task="pick up the cube")
    frames, state, noise = make_inputs(tiny_backend, 10)
    chunk = gpu.sample(gpu.encode(frames), state, noise).cpu()
    reference = tiny_backend.sample(tiny_backend.encode(frames), state, noise)
    assert (chunk - reference).abs().max() < 0.25 * reference.abs().max()
    moved = tiny_backend.to("cuda")
    try:
        on_gpu = moved.sample(moved.encode(frames), state, noise).cpu()
        torch.testing.assert_close(on_gpu, reference, rtol=1e-3, atol=1e-3)
    finally:
        tiny_backend.to("cpu")


@pytest.mark.integration
def test_cache_latents_with_smolvla_feeds_the_policy(tmp_path: Path) -> None:
    """``cache-latents --encoder smolvla`` stores what ``encode`` gives; ``sample`` reads it."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frtc_data.cache.build import CacheRequest, build_cache
    from frtc_data.cache.format import LatentCache
    from tests.fixtures.dataset_factory import make_lerobot_dataset

    front = "observation.images.front"
    dataset = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(5, 4), state_dim=6)
    folder = build_tiny_smolvla(tmp_path / "ckpt", cameras=(front,), image_shape=(3, 48, 64))
    out = tmp_path / "cache"
    request = CacheRequest(dataset, "smolvla", out, checkpoint=folder, device="cpu", progress=False)
    build_cache(request)
    cache = LatentCache(out)
    spec = cache.camera(front)
    assert cache.manifest.encoder.name == "smolvla"
    assert spec.grid == [4, 4] and spec.dim == 32
    ds = LeRobotDataset("frtc/tiny", root=dataset, video_backend="pyav", return_uint8=True)
    frames = torch.stack([ds[i][front].permute(1, 2, 0) for i in range(len(ds))])
    policy = build_policy("smolvla", folder, device="cpu")
    expected = policy.encode({front: frames})[front]
    stored = torch.from_numpy(cache.latents_as_float32(front, np.arange(len(ds))))
    torch.testing.assert_close(stored, expected, rtol=2**-10, atol=1e-3)
    state = torch.from_numpy(np.array(cache.state[:3]))
    noise = torch.randn(3, policy.chunk_size, policy.policy_action_dim)
    from_cache = policy.sample({front: stored[:3]}, state, noise)
    torch.testing.assert_close(
        from_cache, policy.sample({front: expected[:3]}, state, noise), rtol=0.02, atol=0.02
    )


def test_empty_cameras_are_filled_as_lerobot_does(tiny: Path, tmp_path: Path) -> None:
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    folder = tmp_path / "with-empty"
    shutil.copytree(tiny, folder)
    config = json.loads((folder / "config.json").read_text())
    config["empty_cameras"] = 1
    (folder / "config.json").write_text(json.dumps(config))
    backend = build_policy("smolvla", folder, device="cpu", task="stack")
    assert backend.cameras == list(DEFAULT_CAMERAS)
    policy = SmolVLAPolicy.from_pretrained(folder)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    frames, state, noise = make_inputs(backend, 11)
    reference = post(
        policy.predict_action_chunk(pre(lerobot_batch(frames, state, "stack")), noise=noise)
    )
    torch.testing.assert_close(
        backend.sample(backend.encode(frames), state, noise), reference, rtol=1e-5, atol=1e-5
    )
