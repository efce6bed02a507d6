"""The ``pi05`` encoder and frozen policy on a tiny random pi0.5 built offline.

LeRobot hard-codes the real pi0.5's sizes; the tiny folder records its own
(``frtc_tiny_model.json``) and LeRobot's own code builds it at those sizes. The reference
is LeRobot's path: ``PI05Policy.from_pretrained`` + the checkpoint's processors +
``predict_action_chunk`` / ``select_action``. With ``FRTC_PI05_CHECKPOINT=DIR`` (a real
local checkpoint) the equality tests also run against that model.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.encoders.lerobot_common import tiny_spec
from frtc_data.errors import FrtcUserError
from frtc_data.testing.tiny_pi05 import pi05_construction
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_pi05
from tests.fixtures.lerobot_inputs import B, lerobot_batch, make_inputs

REAL = os.environ.get("FRTC_PI05_CHECKPOINT")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_tiny_pi05(tmp_path_factory.mktemp("pi05") / "pretrained_model")


@pytest.fixture(scope="module", params=["tiny", "real"] if REAL else ["tiny"])
def checkpoint(request: pytest.FixtureRequest, tiny: Path) -> Path:
    return Path(str(REAL)) if request.param == "real" else tiny


@pytest.fixture(scope="module")
def backend(checkpoint: Path):
    return build_policy("pi05", checkpoint, device="cpu", task="pick up the cube")


@pytest.fixture(scope="module")
def original(checkpoint: Path):
    """LeRobot's own policy (built at the tiny sizes when the folder says so) and processors."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    with pi05_construction(tiny_spec(checkpoint)):
        policy = PI05Policy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    return policy, pre, post


def test_encode_returns_the_tensor_lerobots_forward_computes(backend, original) -> None:
    policy, pre, _ = original
    seen: list[torch.Tensor] = []
    projector = policy.model.paligemma_with_expert.paligemma.model.multi_modal_projector
    hook = projector.register_forward_hook(lambda _m, _i, out: seen.append(out.detach().clone()))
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
        assert latents[cam].shape == (
            B,
            backend.encoder.grid[0] * backend.encoder.grid[1],
            backend.encoder.dim,
        )
        torch.testing.assert_close(latents[cam], internal.float(), rtol=0, atol=0)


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
    batch = pre(lerobot_batch(frames, state, "stack"))
    torch.manual_seed(123)  # select_action draws its own noise with LeRobot's sampler
    first = post(policy.select_action(batch))
    torch.manual_seed(123)
    drawn = policy.model.sample_noise(noise.shape, torch.device("cpu"))
    chunk = backend.sample(backend.encode(frames), state, drawn, task="stack")
    torch.testing.assert_close(chunk[:, 0], first, rtol=1e-5, atol=1e-5)


def test_corrected_state_is_retokenised_into_the_prompt(backend) -> None:
    frames, state, noise = make_inputs(backend, 3)
    latents = backend.encode(frames)
    base = backend.sample(latents, state, noise)
    # a change far below one of the 256 bins leaves the prompt, hence the chunk, unchanged
    torch.testing.assert_close(backend.sample(latents, state + 1e-7, noise), base, rtol=0, atol=0)
    assert not torch.allclose(backend.sample(latents, state + 0.5, noise), base, atol=1e-4)
    moved = dict(latents)
    moved[backend.cameras[-1]] = latents[backend.cameras[-1]] + 0.5
    assert not torch.allclose(backend.sample(moved, state, noise), base, atol=1e-4)


def test_registered_encoder_matches_policy_encode(checkpoint: Path, backend) -> None:
    encoder = build_encoder("pi05", checkpoint, device="cpu")
    frames, _, _ = make_inputs(backend, 6)
    cam = backend.cameras[0]
    torch.testing.assert_close(encoder.encode(frames[cam], cam), backend.encode(frames)[cam])
    assert not hasattr(encoder.policy.model.paligemma_with_expert, "gemma_expert")
    ident = encoder.identity()
    assert ident.name == "pi05" and len(ident.weights_sha256) == 64
    assert ident.config["grid"] == list(encoder.grid)


def test_tiny_model_has_the_documented_layout(tiny: Path) -> None:
    encoder = build_encoder("pi05", tiny, device="cpu")
    assert encoder.grid == (4, 4) and encoder.dim == 32
    assert encoder.cameras == list(DEFAULT_CAMERAS)


def test_bfloat16_runs_and_stays_close(tiny: Path) -> None:
    full = build_policy("pi05", tiny, device="cpu")
    half = build_policy("pi05", tiny, device="cpu", dtype="bfloat16")
    frames, state, noise = make_inputs(full, 8)
    chunk = half.sample(half.encode(frames), state, noise)
    reference = full.sample(full.encode(frames), state, noise)
    assert torch.isfinite(chunk).all()
    assert not torch.equal(chunk, reference)
    assert (chunk - reference).abs().max() < 0.25 * reference.abs().max()


def test_prompt_tokenizer_can_be_given_as_a_folder(tmp_path: Path) -> None:
    folder = build_tiny_pi05(tmp_path / "tiny")
    moved = tmp_path / "tokenizer-copy"
    shutil.move(folder / "tokenizer", moved)
    with pytest.raises(FrtcUserError, match="offline"):
        build_policy("pi05", folder, device="cpu")
    backend = build_policy("pi05", folder, device="cpu", tokenizer=moved)
    frames, state, noise = make_inputs(backend, 9)
    assert backend.sample(backend.encode(frames), state, noise).shape == (B, 8, 5)


def test_user_errors_name_the_problem(tmp_path: Path) -> None:
    folder = build_tiny_pi05(tmp_path / "tiny")
    with pytest.raises(FrtcUserError, match="does not exist"):
        build_policy("pi05", tmp_path / "missing")
    with pytest.raises(FrtcUserError, match="did you mean 'tokenizer'"):
        build_policy("pi05", folder, tokeniser="x")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrtcUserError, match=r"has no config\.json"):
        build_encoder("pi05", tmp_path / "empty")
    config = json.loads((folder / "config.json").read_text())
    config["type"] = "smolvla"
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(FrtcUserError, match="'smolvla' policy, not 'pi05'"):
        build_encoder("pi05", folder)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(tiny: Path) -> None:
    cpu = build_policy("pi05", tiny, device="cpu")
    gpu = build_policy("pi05", tiny, device="cuda", dtype="bfloat16")
    frames, state, noise = make_inputs(cpu, 10)
    reference = cpu.sample(cpu.encode(frames), state, noise)
    chunk = gpu.sample(gpu.encode(frames), state, noise).cpu()
    assert (chunk - reference).abs().max() < 0.25 * reference.abs().max()


def test_empty_cameras_are_filled_as_lerobot_does(tmp_path: Path) -> None:
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    folder = build_tiny_pi05(tmp_path / "tiny", cameras=DEFAULT_CAMERAS[:1])
    config = json.loads((folder / "config.json").read_text())
    config["empty_cameras"] = 1
    (folder / "config.json").write_text(json.dumps(config))
    backend = build_policy("pi05", folder, device="cpu", task="stack")
    assert backend.cameras == list(DEFAULT_CAMERAS[:1])
    with pi05_construction(tiny_spec(folder)):
        policy = PI05Policy.from_pretrained(folder)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    frames, state, noise = make_inputs(backend, 11)
    reference = post(
        policy.predict_action_chunk(pre(lerobot_batch(frames, state, "stack")), noise=noise)
    )
    torch.testing.assert_close(
        backend.sample(backend.encode(frames), state, noise), reference, rtol=1e-5, atol=1e-5
    )
