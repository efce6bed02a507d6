"""The ``smolvla`` encoder and frozen policy on a tiny random SmolVLA built offline.

The reference is LeRobot's own path, untouched: ``SmolVLAPolicy.from_pretrained`` + the
checkpoint's processors + ``predict_action_chunk`` / ``select_action``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_pi05, build_tiny_smolvla

B, S, A, H, A_PAD = 2, 6, 5, 8, 8
FRAME_HW = (24, 40)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_tiny_smolvla(tmp_path_factory.mktemp("smolvla") / "pretrained_model")


@pytest.fixture(scope="module")
def backend(checkpoint: Path):
    return build_policy("smolvla", checkpoint, device="cpu", task="pick up the cube")


@pytest.fixture(scope="module")
def original(checkpoint: Path):
    """LeRobot's unmodified policy and processors for the same folder."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    policy = SmolVLAPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    return policy, pre, post


def make_inputs(seed: int) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    frames = {
        cam: torch.randint(0, 256, (B, *FRAME_HW, 3), dtype=torch.uint8, generator=gen)
        for cam in DEFAULT_CAMERAS
    }
    state = torch.randn(B, S, generator=gen)
    noise = torch.randn(B, H, A_PAD, generator=gen)
    return frames, state, noise


def lerobot_batch(frames: dict[str, torch.Tensor], state: torch.Tensor, task: str) -> dict:
    """A batch as a LeRobot dataset / robot gives it: float CHW images in [0, 1]."""
    batch: dict = {cam: f.permute(0, 3, 1, 2).float() / 255.0 for cam, f in frames.items()}
    batch["observation.state"] = state.clone()
    batch["task"] = [task] * state.shape[0]
    return batch


def test_encode_returns_the_tensor_lerobots_forward_computes(backend, original) -> None:
    policy, pre, _ = original
    seen: list[torch.Tensor] = []
    connector = policy.model.vlm_with_expert.get_vlm_model().connector
    hook = connector.register_forward_hook(lambda _m, _i, out: seen.append(out.detach().clone()))
    frames, state, noise = make_inputs(0)
    try:
        policy.predict_action_chunk(pre(lerobot_batch(frames, state, "pick up the cube")), noise=noise)
    finally:
        hook.remove()
    latents = backend.encode(frames)
    assert len(seen) == len(DEFAULT_CAMERAS)
    for cam, internal in zip(DEFAULT_CAMERAS, seen, strict=True):
        assert latents[cam].shape == (B, 16, 32)
        torch.testing.assert_close(latents[cam], internal, rtol=0, atol=0)


def test_sample_with_latents_equals_predict_action_chunk(backend, original) -> None:
    policy, pre, post = original
    frames, state, noise = make_inputs(1)
    reference = post(
        policy.predict_action_chunk(pre(lerobot_batch(frames, state, "pick up the cube")), noise=noise)
    )
    chunk = backend.sample(backend.encode(frames), state, noise)
    assert chunk.shape == (B, H, A)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)


def test_sample_equals_select_action_for_the_same_noise(backend, original) -> None:
    policy, pre, post = original
    frames, state, noise = make_inputs(2)
    policy.reset()
    first = post(policy.select_action(pre(lerobot_batch(frames, state, "stack")), noise=noise))
    chunk = backend.sample(backend.encode(frames), state, noise, task="stack")
    torch.testing.assert_close(chunk[:, 0], first, rtol=1e-5, atol=1e-5)


def test_supplied_latents_and_state_change_the_chunk(backend) -> None:
    frames, state, noise = make_inputs(3)
    latents = backend.encode(frames)
    base = backend.sample(latents, state, noise)
    moved = dict(latents)
    moved[DEFAULT_CAMERAS[1]] = latents[DEFAULT_CAMERAS[1]] + 0.5
    assert not torch.allclose(backend.sample(moved, state, noise), base, atol=1e-4)
    assert not torch.allclose(backend.sample(latents, state + 1.0, noise), base, atol=1e-4)


def test_velocity_is_consistent_with_one_euler_step(backend) -> None:
    frames, state, noise = make_inputs(4)
    latents = backend.encode(frames)
    v = backend.velocity(noise, torch.ones(B), latents, state)
    assert v.shape == (B, H, A_PAD)
    one_step = backend.sample(latents, state, noise, steps=1)
    torch.testing.assert_close(one_step, backend.from_policy_actions(noise - v), rtol=1e-5, atol=1e-5)


def test_velocity_carries_gradients_to_latents_and_state(backend) -> None:
    frames, state, noise = make_inputs(5)
    latents = {cam: z.requires_grad_(True) for cam, z in backend.encode(frames).items()}
    state = state.requires_grad_(True)
    backend.velocity(noise, torch.full((B,), 0.5), latents, state).square().sum().backward()
    assert state.grad is not None and state.grad.abs().sum() > 0
    for z in latents.values():
        assert z.grad is not None and z.grad.abs().sum() > 0
    assert all(p.grad is None for p in backend.policy.parameters())


def test_policy_action_space_round_trips_raw_chunks(backend) -> None:
    chunk = torch.randn(B, H, A) * 3
    inner = backend.to_policy_actions(chunk)
    assert inner.shape == (B, H, A_PAD)
    assert torch.all(inner[..., A:] == 0)
    torch.testing.assert_close(backend.from_policy_actions(inner), chunk, rtol=1e-5, atol=1e-5)


def test_registered_encoder_matches_policy_encode(checkpoint: Path, backend) -> None:
    encoder = build_encoder("smolvla", checkpoint, device="cpu")
    frames, _, _ = make_inputs(6)
    cam = DEFAULT_CAMERAS[0]
    assert encoder.grid == (4, 4) and encoder.dim == 32
    torch.testing.assert_close(encoder.encode(frames[cam], cam), backend.encode(frames)[cam])
    ident = encoder.identity()
    assert ident.name == "smolvla" and len(ident.weights_sha256) == 64
    assert ident == build_encoder("smolvla", checkpoint, device="cpu").identity()


def test_moved_checkpoint_finds_its_bundled_vlm(checkpoint: Path, tmp_path: Path) -> None:
    moved = tmp_path / "elsewhere"
    shutil.copytree(checkpoint, moved)
    import json

    config = json.loads((moved / "config.json").read_text())
    config["vlm_model_name"] = str(tmp_path / "gone")
    (moved / "config.json").write_text(json.dumps(config))
    encoder = build_encoder("smolvla", moved, device="cpu")
    frames, _, _ = make_inputs(7)
    cam = DEFAULT_CAMERAS[0]
    reference = build_encoder("smolvla", checkpoint, device="cpu").encode(frames[cam], cam)
    torch.testing.assert_close(encoder.encode(frames[cam], cam), reference)


def test_bfloat16_vlm_runs_and_stays_close(checkpoint: Path, backend) -> None:
    half = build_policy("smolvla", checkpoint, device="cpu", dtype="bfloat16", task="pick up the cube")
    frames, state, noise = make_inputs(8)
    latents = half.encode(frames)
    assert latents[DEFAULT_CAMERAS[0]].dtype == torch.float32
    chunk = half.sample(latents, state, noise)
    assert torch.isfinite(chunk).all()
    reference = backend.sample(backend.encode(frames), state, noise)
    assert (chunk - reference).abs().max() < 0.25 * reference.abs().max()


def test_user_errors_name_the_problem(checkpoint: Path, backend, tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="does not exist"):
        build_encoder("smolvla", tmp_path / "missing")
    with pytest.raises(FrtcUserError, match="needs a checkpoint"):
        build_encoder("smolvla", None)
    pi05 = build_tiny_pi05(tmp_path / "pi05")
    with pytest.raises(FrtcUserError, match="'pi05' policy, not 'smolvla'"):
        build_encoder("smolvla", pi05)
    frames, state, noise = make_inputs(9)
    with pytest.raises(FrtcUserError, match="is not an input"):
        backend.encoder.encode(frames[DEFAULT_CAMERAS[0]], "observation.images.frnt")
    latents = backend.encode(frames)
    del latents[DEFAULT_CAMERAS[1]]
    with pytest.raises(FrtcUserError, match="no latent for camera"):
        backend.sample(latents, state, noise)
    with pytest.raises(FrtcUserError, match="state must be"):
        backend.sample(backend.encode(frames), state[:, :3], noise)
