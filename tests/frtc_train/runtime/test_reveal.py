"""Revealing true inputs to the adapter modes (the gap analysis' runtime side)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frtc_train.runtime.futurertc import ChunkRequest, FutureRTCRuntime
from frtc_train.runtime.reveal import Reveal, apply_reveals, revealed
from tests.fixtures.validation_factory import CAMERAS, identity_adapter, tiny_policy

H, K, D = 12, 4, 3


@pytest.fixture(scope="module")
def policy():
    return tiny_policy(chunk_size=H)


def _images(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {c: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for c in CAMERAS}


STALE_STATE = np.array([-1.1, 2.3, 0.07, 0.0])
TRUE_STATE = np.array([-0.9, 2.1, 0.1, 0.3])
COMMITTED = np.array([[-1.0 + 0.01 * i, 2.2, 0.05, 0.1 * i] for i in range(D)])


def _plan(policy, mode: str, images, state, reveal=None, adapter=None):
    runtime = FutureRTCRuntime(policy, adapter, execute=K, delay=D, mode=mode)
    runtime.reset(_images(0), seed=11)
    request = ChunkRequest(images, state, COMMITTED, reveal=reveal)
    return runtime, runtime.next_chunks([request], [runtime.episode])[0]


def test_revealing_every_input_makes_futurertc_the_oracle(policy):
    """futurertc with the true latents and state samples the chunk the oracle samples."""
    runtime, _ = _plan(policy, "stale", _images(2), TRUE_STATE)
    true_latents = runtime.encode(_images(2))
    oracle = _plan(policy, "stale", _images(2), TRUE_STATE)[1]
    reveal = Reveal(latents=true_latents, state=TRUE_STATE)
    _, plan = _plan(policy, "futurertc", _images(1), STALE_STATE, reveal, identity_adapter())
    np.testing.assert_allclose(plan.actions, oracle.actions, atol=1e-5)
    np.testing.assert_allclose(plan.state, TRUE_STATE, atol=1e-6)
    _, plain = _plan(policy, "futurertc", _images(1), STALE_STATE, None, identity_adapter())
    assert not np.allclose(plain.actions, oracle.actions, atol=1e-3)


def test_revealing_one_camera_keeps_the_others_predictions(policy):
    runtime, _ = _plan(policy, "stale", _images(2), TRUE_STATE)
    true_latents = runtime.encode(_images(2))
    wrist = revealed("camera:wrist", true_latents, TRUE_STATE, seed=0)
    assert list(wrist.latents) == ["observation.images.wrist"] and wrist.state is None
    adapter = identity_adapter()
    _, plan = _plan(policy, "futurertc", _images(1), STALE_STATE, wrist, adapter)
    _, plain = _plan(policy, "futurertc", _images(1), STALE_STATE, None, adapter)
    key_w, key_s = "observation.images.wrist", "observation.images.scene"
    torch.testing.assert_close(plan.latents[key_w], true_latents[key_w])
    torch.testing.assert_close(plan.latents[key_s], plain.latents[key_s])
    np.testing.assert_allclose(plan.state, plain.state)


def test_matched_noise_has_the_predictions_error_size_and_not_its_direction():
    gen = torch.Generator().manual_seed(0)
    true = {"cam": torch.randn(3, 16, 8, generator=gen)}
    predicted = {"cam": true["cam"] + torch.linspace(0.1, 0.5, 3)[:, None, None]}
    reveals = [Reveal(latents={"cam": true["cam"][i : i + 1]}, noise_seed=i, matched_noise=True)
               for i in range(3)]  # fmt: skip
    z, s = apply_reveals(reveals, predicted, torch.zeros(3, 4))
    error = (z["cam"] - true["cam"]).pow(2).mean(dim=(1, 2))
    wanted = (predicted["cam"] - true["cam"]).pow(2).mean(dim=(1, 2))
    torch.testing.assert_close(error, wanted)
    offsets = (z["cam"] - true["cam"]).mean(dim=(1, 2))
    assert bool((offsets.abs() < 0.2 * wanted.sqrt()).all())  # not the prediction's shift
    again, _ = apply_reveals(reveals, predicted, torch.zeros(3, 4))
    torch.testing.assert_close(again["cam"], z["cam"])  # the seed fixes the noise
    torch.testing.assert_close(s, torch.zeros(3, 4))  # the state is left alone


def test_a_camera_the_latents_do_not_have_is_named():
    latents = {c: torch.zeros(1, 4, 2) for c in CAMERAS}
    with pytest.raises(ValueError, match=r"observation\.images\.scene, observation\.images\.wrist"):
        revealed("camera:top", latents, TRUE_STATE, seed=0)


def test_a_batch_that_mixes_revealed_and_plain_requests_is_refused(policy):
    runtime = FutureRTCRuntime(policy, identity_adapter(), execute=K, delay=D, mode="futurertc")
    episodes = runtime.start_episodes([_images(0), _images(0)], [1, 2])
    reveal = Reveal(state=TRUE_STATE)
    requests = [
        ChunkRequest(_images(1), STALE_STATE, COMMITTED, reveal=reveal),
        ChunkRequest(_images(1), STALE_STATE, COMMITTED),
    ]
    with pytest.raises(ValueError, match="mixes revealed and plain"):
        runtime.next_chunks(requests, episodes)
