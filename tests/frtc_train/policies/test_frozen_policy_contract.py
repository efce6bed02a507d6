"""The frozen-policy contract (``frtc_train/policies/base.py``) over every backend.

Each backend is loaded the way users load it, ``build_policy(name, folder)``, from a tiny local
checkpoint: the demo policy (``tests/fixtures/validation_factory.py``), a random SmolVLA and a
random pi0.5 (``frtc_train/testing/tiny_vla.py``). What only one backend does (equality with
LeRobot's own forward, pi0.5's state tokens, the demo's relative flow) stays in its own file.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.identity import EncoderIdentity
from frtc_train.policies.base import FrozenPolicy, build_policy, noise_dim, policy_device
from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla
from tests.fixtures.validation_factory import FRAME, write_models

B = 2


@dataclass(frozen=True)
class Backend:
    """How to build one backend and what the contract allows it to differ in."""

    name: str
    frame_hw: tuple[int, int]  # the camera frames its encoder takes
    language: bool  # reads ``task`` (else ignores it)
    state_gradients: bool  # v is differentiable in the state (pi0.5 tokenises the state)


BACKENDS = [
    Backend("demo", (FRAME[0], FRAME[1]), language=False, state_gradients=True),
    Backend("smolvla", (24, 40), language=True, state_gradients=True),
    Backend("pi05", (24, 40), language=True, state_gradients=False),
]


def _checkpoint(name: str, root: Path) -> Path:
    if name == "demo":
        return write_models(root)[0]
    build = build_tiny_smolvla if name == "smolvla" else build_tiny_pi05
    return build(root / "pretrained_model")


@pytest.fixture(scope="module", params=BACKENDS, ids=[b.name for b in BACKENDS])
def backend(request: pytest.FixtureRequest) -> Backend:
    return request.param


@pytest.fixture(scope="module")
def policy(backend: Backend, tmp_path_factory: pytest.TempPathFactory) -> FrozenPolicy:
    folder = _checkpoint(backend.name, tmp_path_factory.mktemp(backend.name))
    return build_policy(backend.name, folder, device="cpu")


def _weights(policy: FrozenPolicy) -> Iterator[torch.nn.Parameter]:
    """The frozen network's parameters (``net`` for the demo, LeRobot's ``policy`` for VLAs)."""
    module = getattr(policy, "net", None) or getattr(policy, "policy", None)
    assert isinstance(module, torch.nn.Module)
    return module.parameters()


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _inputs(
    policy: FrozenPolicy, backend: Backend, seed: int
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """uint8 frames ``[B, h, w, 3]`` per camera, state ``[B, S]``, flow noise ``[B, H, A']``."""
    gen = _gen(seed)
    frames = {
        cam: torch.randint(0, 256, (B, *backend.frame_hw, 3), dtype=torch.uint8, generator=gen)
        for cam in policy.cameras
    }
    state = torch.randn(B, policy.state_dim, generator=gen) * 0.5
    noise = torch.randn(B, policy.chunk_size, noise_dim(policy), generator=gen)
    return frames, state, noise


def test_sizes_cameras_and_device(policy: FrozenPolicy) -> None:
    assert policy.cameras and all(isinstance(c, str) for c in policy.cameras)
    assert len(set(policy.cameras)) == len(policy.cameras)
    for size in (policy.chunk_size, policy.action_dim, policy.state_dim):
        assert isinstance(size, int) and size > 0
    assert noise_dim(policy) >= policy.action_dim
    assert policy_device(policy) == torch.device("cpu")


def test_encode_gives_one_latent_grid_per_camera(policy: FrozenPolicy, backend: Backend) -> None:
    frames, _, _ = _inputs(policy, backend, 0)
    latents = policy.encode(frames)
    assert list(latents) == policy.cameras
    for z in latents.values():
        assert z.dtype == torch.float32 and z.ndim == 3 and z.shape[0] == B
        assert torch.isfinite(z).all()
    assert not torch.equal(*latents[policy.cameras[0]])  # two different frames, two latents
    torch.testing.assert_close(policy.encode(frames), latents, rtol=0, atol=0)
    readout = getattr(policy, "readout", None)
    if readout is not None:
        features = readout(latents)
        assert features.ndim == 2 and features.shape[0] == B and torch.isfinite(features).all()


def test_encoder_identity_is_stable(policy: FrozenPolicy, backend: Backend) -> None:
    ident = policy.encoder_identity()  # type: ignore[attr-defined]
    assert isinstance(ident, EncoderIdentity)
    assert ident.name == backend.name and len(ident.weights_sha256) == 64
    assert ident == policy.encoder_identity()  # type: ignore[attr-defined]


def test_sample_is_a_raw_chunk_determined_by_the_noise(
    policy: FrozenPolicy, backend: Backend
) -> None:
    frames, state, noise = _inputs(policy, backend, 1)
    latents = policy.encode(frames)
    chunk = policy.sample(latents, state, noise, 3)
    assert chunk.shape == (B, policy.chunk_size, policy.action_dim)
    assert torch.isfinite(chunk).all()
    torch.testing.assert_close(policy.sample(latents, state, noise, 3), chunk, rtol=0, atol=0)
    assert not torch.allclose(policy.sample(latents, state, noise + 0.5, 3), chunk, atol=1e-4)


def test_latents_and_state_change_the_chunk(policy: FrozenPolicy, backend: Backend) -> None:
    frames, state, noise = _inputs(policy, backend, 2)
    latents = policy.encode(frames)
    base = policy.sample(latents, state, noise, 3)
    moved = dict(latents)
    last = latents[policy.cameras[-1]]  # a random change (a constant shift may cancel in a softmax)
    moved[policy.cameras[-1]] = last + 0.5 * torch.randn(last.shape, generator=_gen(6))
    assert not torch.allclose(policy.sample(moved, state, noise, 3), base, atol=1e-5)
    assert not torch.allclose(policy.sample(latents, state + 0.5, noise, 3), base, atol=1e-5)


def test_one_euler_step_is_the_one_step_estimate_at_tau_one(
    policy: FrozenPolicy, backend: Backend
) -> None:
    """``A_hat = x_tau - tau * v`` at tau = 1, mapped back to raw units."""
    frames, state, noise = _inputs(policy, backend, 3)
    latents = policy.encode(frames)
    v = policy.velocity(noise, torch.ones(B), latents, state)
    assert v.shape == noise.shape
    one_step = policy.sample(latents, state, noise, 1)
    torch.testing.assert_close(
        one_step, policy.from_policy_actions(noise - v), rtol=1e-5, atol=1e-5
    )


def test_task_is_one_string_or_one_per_row(policy: FrozenPolicy, backend: Backend) -> None:
    frames, state, noise = _inputs(policy, backend, 4)
    latents = policy.encode(frames)
    tau = torch.full((B,), 0.5)
    one = policy.velocity(noise, tau, latents, state, task="pick up the cube")
    rows = policy.velocity(noise, tau, latents, state, task=["pick up the cube"] * B)
    torch.testing.assert_close(rows, one, rtol=1e-5, atol=1e-5)
    other = policy.velocity(noise, tau, latents, state, task="open the drawer")
    if backend.language:
        assert not torch.allclose(other, one, atol=1e-4)
    else:
        torch.testing.assert_close(other, one, rtol=0, atol=0)
    chunk = policy.sample(latents, state, noise, 2, task=["stack", "open the drawer"])
    assert chunk.shape == (B, policy.chunk_size, policy.action_dim)


def test_velocity_carries_gradients_to_the_inputs_only(
    policy: FrozenPolicy, backend: Backend
) -> None:
    frames, state, noise = _inputs(policy, backend, 5)
    latents = {cam: z.clone().requires_grad_(True) for cam, z in policy.encode(frames).items()}
    state = state.clone().requires_grad_(True)
    policy.velocity(noise, torch.full((B,), 0.5), latents, state).square().sum().backward()
    for z in latents.values():
        assert z.grad is not None and z.grad.abs().sum() > 0
    if backend.state_gradients:
        assert state.grad is not None and state.grad.abs().sum() > 0
    assert all(p.grad is None for p in _weights(policy))


def test_policy_action_space_round_trips_raw_chunks(policy: FrozenPolicy) -> None:
    chunk = torch.randn(B, policy.chunk_size, policy.action_dim) * 3
    inner = policy.to_policy_actions(chunk)
    assert inner.shape == (B, policy.chunk_size, noise_dim(policy))
    assert torch.all(inner[..., policy.action_dim :] == 0)  # LeRobot's padding stays zero
    torch.testing.assert_close(policy.from_policy_actions(inner), chunk, rtol=1e-5, atol=1e-4)
