"""FutureRTCRuntime: conditioning per mode, execution-time alignment, RTC guidance, errors."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.runtime.futurertc import FutureRTCRuntime
from frtc_train.runtime.rtc import guidance_weight, prefix_weights, rtc_sample
from tests.fixtures.validation_factory import CAMERAS, identity_adapter, tiny_policy

H, K = 12, 4


@pytest.fixture(scope="module")
def policy():
    return tiny_policy(chunk_size=H)


def _obs(seed: int = 0):
    rng = np.random.default_rng(seed)
    images = {c: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for c in CAMERAS}
    state = np.array([-1.1, 2.3, 0.07, 0.0])
    return images, state


def _committed(d: int) -> np.ndarray:
    return np.array([[-1.0 + 0.01 * i, 2.2, 0.05, 0.1 * i] for i in range(d)])


def _chunk(policy, mode: str, d: int = 3, adapter=None, seed: int = 7, **kw):
    runtime = FutureRTCRuntime(policy, adapter, execute=K, delay=d, mode=mode, **kw)
    images, state = _obs()
    runtime.reset(images, seed=seed)
    return runtime.next_chunk(images, state, _committed(d))


def test_naive_async_drops_the_first_d_actions_of_the_same_chunk(policy):
    stale = _chunk(policy, "stale")
    naive = _chunk(policy, "naive_async")
    assert stale.actions.shape == (H, 4) and naive.shift == 3
    np.testing.assert_array_equal(naive.actions, stale.actions[3:])


def test_vlash_conditions_on_the_absolute_roll_forward(policy):
    plan = _chunk(policy, "vlash", adapter=identity_adapter())
    np.testing.assert_allclose(plan.state, _committed(3)[-1], atol=1e-6)
    stale = _chunk(policy, "stale")
    np.testing.assert_allclose(stale.state, _obs()[1], atol=1e-6)


def test_identity_adapter_makes_futurertc_and_scm_equal_vlash(policy):
    adapter = identity_adapter()
    vlash = _chunk(policy, "vlash", adapter=adapter)
    for mode in ("scm", "futurertc"):
        plan = _chunk(policy, mode, adapter=adapter)
        np.testing.assert_allclose(plan.actions, vlash.actions, atol=1e-5)
        np.testing.assert_allclose(plan.state, vlash.state, atol=1e-6)


def test_futurertc_feeds_the_adapters_latent_to_the_policy(policy):
    adapter = identity_adapter()
    with torch.no_grad():
        for p in adapter.opm.parameters():  # leave the identity: every head non-zero
            p.add_(0.05 * torch.randn_like(p))
    images, _ = _obs()
    plan = _chunk(policy, "futurertc", adapter=adapter)
    runtime = FutureRTCRuntime(policy, adapter, execute=K, delay=3, mode="futurertc")
    stale = runtime.encode(images)
    gap = max(float((plan.latents[c] - stale[c]).abs().max()) for c in CAMERAS)
    assert gap > 1e-4
    scm = _chunk(policy, "scm", adapter=adapter)
    for c in CAMERAS:
        torch.testing.assert_close(scm.latents[c], stale[c])


def test_no_committed_actions_means_the_observation_is_used_as_is(policy):
    runtime = FutureRTCRuntime(policy, identity_adapter(), execute=K, delay=0, mode="futurertc")
    images, state = _obs()
    runtime.reset(images, seed=1)
    plan = runtime.next_chunk(images, state, np.zeros((0, 4)))
    assert plan.actions.shape == (H, 4) and plan.shift == 0
    np.testing.assert_allclose(plan.state, state, atol=1e-6)


def test_same_seed_same_chunk_and_the_noise_advances(policy):
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=2, mode="stale")
    images, state = _obs()
    runtime.reset(images, seed=3)
    first = runtime.next_chunk(images, state, _committed(2)).actions
    second = runtime.next_chunk(images, state, _committed(2)).actions
    runtime.reset(images, seed=3)
    again = runtime.next_chunk(images, state, _committed(2)).actions
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, second)


def test_noise_scale_zero_makes_chunks_deterministic_and_one_is_the_default(policy):
    default = _chunk(policy, "stale", seed=3).actions
    np.testing.assert_array_equal(_chunk(policy, "stale", seed=3, noise_scale=1.0).actions, default)
    still = [_chunk(policy, "stale", seed=s, noise_scale=0.0).actions for s in (3, 4)]
    np.testing.assert_array_equal(still[0], still[1])
    assert not np.allclose(still[0], default)
    half = _chunk(policy, "stale", seed=3, noise_scale=0.5).actions
    assert np.abs(half - still[0]).max() < np.abs(default - still[0]).max()


def test_rtc_pulls_the_chunk_front_onto_the_committed_actions(policy):
    d = 3
    free = _chunk(policy, "naive_async", d=d)
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=d, mode="rtc", steps=10)
    images, state = _obs()
    runtime.reset(images, seed=7)
    committed = _committed(d)
    guided = runtime.next_chunk(images, state, committed, pending=np.repeat(committed[-1:], 4, 0))
    assert guided.actions.shape == (H - d, 4) and guided.shift == d
    # RTC's chunk starts at step g: its first row after the committed prefix continues them
    free_gap = np.abs(free.actions[0] - committed[-1]).max()
    guided_gap = np.abs(guided.actions[0] - committed[-1]).max()
    assert guided_gap < 0.5 * free_gap


def _perturbed_adapter():
    adapter = identity_adapter()
    with torch.no_grad():
        for p in adapter.opm.parameters():  # leave the identity: every head non-zero
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    return adapter


def test_futurertc_rtc_without_a_previous_plan_is_futurertc(policy):
    adapter = _perturbed_adapter()
    plain = _chunk(policy, "futurertc", adapter=adapter)
    combined = _chunk(policy, "futurertc_rtc", adapter=adapter)
    assert combined.shift == 0 and combined.actions.shape == (H, 4)
    np.testing.assert_allclose(combined.actions, plain.actions, atol=1e-6)
    np.testing.assert_allclose(combined.state, plain.state, atol=1e-6)


def test_futurertc_rtc_conditions_as_futurertc_and_pulls_row_0_onto_the_previous_plan(policy):
    d, adapter = 3, _perturbed_adapter()
    images, state = _obs()
    committed = _committed(d)
    pending = np.repeat(committed[-1:] + 0.2, 4, 0)  # the previous plan for h, h + 1, ...
    plans = {}
    for mode in ("futurertc", "futurertc_rtc"):
        runtime = FutureRTCRuntime(policy, adapter, execute=K, delay=d, mode=mode, steps=10)
        runtime.reset(images, seed=7)
        plans[mode] = runtime.next_chunk(images, state, committed, pending=pending)
    free, guided = plans["futurertc"], plans["futurertc_rtc"]
    assert guided.shift == 0 and guided.actions.shape == (H, 4)
    np.testing.assert_allclose(guided.state, free.state, atol=1e-6)
    for c in CAMERAS:
        torch.testing.assert_close(guided.latents[c], free.latents[c])
    # the chunk starts at the handoff: its row 0 is pulled onto the previous plan's action for h
    free_gap = np.abs(free.actions[0] - pending[0]).max()
    guided_gap = np.abs(guided.actions[0] - pending[0]).max()
    assert guided_gap < 0.5 * free_gap
    # past the overlap the weights are 0: the rows are the policy's own (not the pending ones)
    assert np.abs(guided.actions[-1] - pending[-1]).max() > guided_gap


def test_rtc_with_zero_weights_is_plain_sampling(policy):
    images, _ = _obs()
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=2, mode="stale")
    latents = runtime.encode(images)
    state = torch.tensor([[-1.1, 2.3, 0.07, 0.0]])
    noise = torch.randn(1, H, 4, generator=torch.Generator().manual_seed(0))
    plain = policy.sample(latents, state, noise, 3)
    target = torch.zeros(1, H, 4)
    guided = rtc_sample(policy, latents, state, noise, 3, target, torch.zeros(H))
    torch.testing.assert_close(guided, plain, atol=1e-5, rtol=1e-5)


def test_prefix_weights_are_one_then_decay_then_zero():
    w = prefix_weights(10, 3, 7).tolist()
    assert w[:3] == [1.0, 1.0, 1.0]
    assert w[7:] == [0.0, 0.0, 0.0]
    assert all(a > b > 0 for a, b in itertools.pairwise(w[3:7]))
    assert w[3] < 1.0
    assert guidance_weight(1.0, 5.0) == 5.0
    assert guidance_weight(0.5, 5.0) == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("mode", "adapter", "delay", "message"),
    [
        ("futurertc", False, 2, "needs an adapter"),
        ("futurertc_rtc", False, 2, "needs an adapter"),
        ("naive_async", False, 9, "executes A[9:13]"),
        ("scm", True, 9, "above the adapter's d_max"),
        ("bogus", False, 2, "unknown runtime mode"),
    ],
)
def test_impossible_settings_fail_with_one_clear_line(policy, mode, adapter, delay, message):
    with pytest.raises(FrtcUserError, match=message.replace("[", r"\[")):
        FutureRTCRuntime(
            policy, identity_adapter(d_max=8) if adapter else None, execute=K, delay=delay,
            mode=mode,
        )  # fmt: skip


def test_a_negative_noise_scale_is_refused(policy):
    with pytest.raises(FrtcUserError, match="noise scale must be in"):
        FutureRTCRuntime(policy, None, execute=K, delay=1, mode="stale", noise_scale=-0.5)


@pytest.mark.parametrize("mode", ["futurertc", "futurertc_rtc"])
def test_an_adapter_that_predicts_fewer_cameras_than_the_policy_reads_is_refused(policy, mode):
    """The camera it does not predict would get its stale latent as if predicted (serve, a
    robot's own loop); ``scm``, which feeds every stale latent by design, still runs."""
    full = identity_adapter()
    adapter = FutureRTCAdapter(replace(full.config, cameras=full.config.cameras[:1]))
    with pytest.raises(
        FrtcUserError, match=rf"mode {mode}: the policy reads camera '{CAMERAS[1]}'"
    ):
        FutureRTCRuntime(policy, adapter, execute=K, delay=3, mode=mode)
    assert _chunk(policy, "scm", adapter=adapter).actions.shape == (H, 4)


def test_missing_camera_is_named(policy):
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=1, mode="stale")
    images, state = _obs()
    with pytest.raises(FrtcUserError, match=r"observation\.images\.wrist"):
        runtime.next_chunk({CAMERAS[0]: images[CAMERAS[0]]}, state, _committed(1))


@pytest.mark.integration
def test_runtime_drives_a_lerobot_smolvla_backend(tmp_path):
    """The same runtime serves LeRobot SmolVLA through frtc's backend (tiny random model)."""
    from frtc_train.policies.base import build_policy
    from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla, tiny_vla_adapter

    folder = build_tiny_smolvla(tmp_path / "smolvla", chunk_size=8, state_dim=6, action_dim=5)
    vla = build_policy("smolvla", folder, device="cpu", task="push the puck")
    adapter = tiny_vla_adapter()
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 255, (24, 40, 3), dtype=np.uint8) for c in DEFAULT_CAMERAS}
    state = rng.normal(size=6)
    committed = rng.normal(size=(2, 5))
    plans = {}
    pending = rng.normal(size=(3, 5))
    for mode in ("stale", "naive_async", "futurertc", "rtc", "futurertc_rtc"):
        runtime = FutureRTCRuntime(vla, adapter, execute=4, delay=2, mode=mode, rtc_beta=5.0)
        runtime.reset(images, seed=5)
        plans[mode] = runtime.next_chunk(images, state, committed, pending)
    assert plans["stale"].actions.shape == (8, 5) and plans["rtc"].actions.shape == (6, 5)
    np.testing.assert_allclose(plans["naive_async"].actions, plans["stale"].actions[2:], atol=1e-5)
    np.testing.assert_allclose(plans["futurertc"].state[:5], committed[-1], atol=1e-5)
    assert not np.allclose(plans["rtc"].actions, plans["naive_async"].actions)
    guided, free = plans["futurertc_rtc"], plans["futurertc"]
    assert guided.actions.shape == (8, 5)
    np.testing.assert_allclose(guided.state, free.state, atol=1e-5)
    assert np.abs(guided.actions[0] - pending[0]).max() < np.abs(free.actions[0] - pending[0]).max()
