"""FutureRTCRuntime at its edges: what a robot loop may pass, and what it is refused (one line)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import AdapterConfig, FutureRTCAdapter
from frtc_train.adapter.rollforward import build_rollforward
from frtc_train.runtime.futurertc import FutureRTCRuntime
from tests.fixtures.validation_factory import CAMERAS, identity_adapter, tiny_policy

H, K, D = 12, 4, 3


@pytest.fixture(scope="module")
def policy():
    return tiny_policy(chunk_size=H)


def _obs(seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    images = {c: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for c in CAMERAS}
    state = np.array([-1.1, 2.3, 0.07, 0.0])
    committed = np.array([[-1.0 + 0.01 * i, 2.2, 0.05, 0.1 * i] for i in range(D)])
    return images, state, committed


def _runtime(policy, mode: str = "futurertc", **kw) -> FutureRTCRuntime:
    adapter = kw.pop("adapter", identity_adapter())
    return FutureRTCRuntime(policy, adapter, execute=K, delay=D, mode=mode, **kw)


def _actions(runtime: FutureRTCRuntime, images, state, committed, pending=None) -> np.ndarray:
    runtime.reset(_obs()[0], seed=5)
    return runtime.next_chunk(images, state, committed, pending).actions


NON_FINITE = r"has a non-finite value"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s, c: (np.r_[s, 0.0], c), r"state has shape \[5\] but the policy reads .* 4"),
        (lambda s, c: (np.stack([s, s]), c), r"state has shape \[2, 4\]"),
        (lambda s, c: (np.r_[np.nan, s[1:]], c), rf"state {NON_FINITE} \(nan\) at index \[0\]"),
        (lambda s, c: (np.r_[s[:3], np.inf], c), rf"state {NON_FINITE} \(inf\) at index \[3\]"),
        (lambda s, c: (s, c[:, :3]), r"committed has shape \[3, 3\] but the policy's actions"),
        (lambda s, c: (s, np.c_[c, c[:, :1]]), r"committed has shape \[3, 5\]"),
        (lambda s, c: (s, np.where(np.eye(3, 4) > 0, np.nan, c)), rf"committed {NON_FINITE}"),
    ],
)
def test_a_state_or_actions_of_the_wrong_shape_or_not_finite_are_named(policy, change, message):
    images, state, committed = _obs()
    state, committed = change(state, committed)
    with pytest.raises(FrtcUserError, match=message):
        _runtime(policy).next_chunk(images, state, committed)


def test_pending_actions_of_another_width_are_named(policy):
    images, state, committed = _obs()
    with pytest.raises(FrtcUserError, match=r"pending has shape \[4, 3\]"):
        _runtime(policy, "rtc", adapter=None).next_chunk(images, state, committed, np.ones((4, 3)))


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (lambda f: f.transpose(2, 0, 1).copy(), r"channels-first \[3, 32, 32\].*\(1, 2, 0\)"),
        (lambda f: f / 255.0, r"is float64, not uint8; pass \(frame \* 255\)"),
        (lambda f: f.astype(np.int64), r"is int64, not uint8; pass frame.astype\(np.uint8\)"),
        (lambda f: f[..., 0], r"has shape \[32, 32\]; pass one RGB image"),
        (lambda f: np.concatenate([f, f[..., :1]], -1), r"has shape \[32, 32, 4\]"),
        (lambda f: f[None], r"has shape \[1, 32, 32, 3\]"),
    ],
)  # fmt: skip
def test_a_frame_in_another_layout_names_its_camera_and_the_conversion(policy, frame, message):
    images, state, committed = _obs()
    images[CAMERAS[1]] = frame(images[CAMERAS[1]])
    with pytest.raises(FrtcUserError, match=rf"camera '{CAMERAS[1]}': .*{message}"):
        _runtime(policy).next_chunk(images, state, committed)


def test_numpy_torch_lists_and_other_float_widths_give_the_same_chunk(policy):
    images, state, committed = _obs()
    runtime = _runtime(policy)
    reference = _actions(runtime, images, state, committed)
    same = [
        ({k: torch.from_numpy(v) for k, v in images.items()}, torch.tensor(state),
         torch.tensor(committed)),
        (images, state.tolist(), committed.tolist()),
        (images, state[None], committed[None]),  # a batch of one
        (images, state.astype(np.float32), committed.astype(np.float32)),
    ]  # fmt: skip
    for args in same:
        np.testing.assert_allclose(_actions(runtime, *args), reference, atol=1e-6)
    half = _actions(runtime, images, state.astype(np.float16), committed.astype(np.float16))
    np.testing.assert_allclose(half, reference, atol=5e-3)
    one = _actions(runtime, images, state, committed[-1])  # one [A] action is d = 1
    np.testing.assert_allclose(one, _actions(runtime, images, state, committed[-1:]), atol=0)
    bigger = {k: np.repeat(np.repeat(v, 2, 0), 3, 1) for k, v in images.items()}  # 64 x 96
    assert _actions(runtime, bigger, state, committed).shape == (H, 4)
    extra = {**images, "observation.images.top": images[CAMERAS[0]]}  # ignored
    np.testing.assert_array_equal(_actions(runtime, extra, state, committed), reference)


@pytest.mark.parametrize(
    ("mode", "d", "message"),
    [
        ("naive_async", 9, r"drops the first d = 9 of the policy's 12 actions, .*\(K\) = 4"),
        ("rtc", 12, r"drops the first d = 12"),
        ("futurertc", 9, r"9 committed actions \(delay d = 9\) is above the adapter's d_max \(8\)"),
        ("scm", 13, r"13 committed actions"),
    ],
)
def test_a_calls_delay_the_mode_cannot_serve_is_refused(policy, mode, d, message):
    """The delay of a call is its number of committed actions; it may exceed the runtime's."""
    images, state, _ = _obs()
    runtime = _runtime(policy, mode)
    with pytest.raises(FrtcUserError, match=message):
        runtime.next_chunk(images, state, np.zeros((d, 4)))


def test_a_delay_that_changes_from_chunk_to_chunk_is_the_one_of_each_call(policy):
    images, state, _ = _obs()
    runtime = _runtime(policy, "naive_async", adapter=None)
    for d in (0, 1, 3, 8, 2):
        plan = runtime.next_chunk(images, state, np.zeros((d, 4)))
        assert plan.shift == d and plan.actions.shape == (H - d, 4)


def _config(**changes) -> AdapterConfig:
    data = identity_adapter().config.to_json()
    return AdapterConfig.from_json({**data, **changes})


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"state_dim": 5, "rollforward": {"mode": "absolute", "state_dims": [0, 1, 2, 3]}},
         "the adapter was built for states of 5 values but the policy's states have 4"),
        ({"action_dim": 6, "rollforward": {"mode": "absolute", "action_dims": [0, 1, 2, 3]}},
         "the adapter was built for actions of 6 values but the policy's actions have 4"),
        ({"chunk_size": 10},
         "the adapter was built for chunks of 10 actions but the policy's chunks have 12"),
    ],
)  # fmt: skip
def test_an_adapter_for_another_policy_is_refused_naming_both_sizes(policy, changes, message):
    with pytest.raises(FrtcUserError, match=message):
        FutureRTCRuntime(policy, FutureRTCAdapter(_config(**changes)), execute=K, delay=D)
    FutureRTCRuntime(policy, FutureRTCAdapter(_config(chunk_size=H)), execute=K, delay=D)


def test_a_roll_forward_for_another_state_is_refused(policy):
    with pytest.raises(FrtcUserError, match="roll-forward was built for states of 6 values"):
        FutureRTCRuntime(policy, None, execute=K, delay=D, mode="vlash",
                         rollforward=build_rollforward("absolute", 6, 4))  # fmt: skip


def test_latents_of_another_grid_are_named(policy):
    config = _config(cameras=[{"key": c, "grid": [2, 2], "dim": 16} for c in CAMERAS])
    images, state, committed = _obs()
    runtime = FutureRTCRuntime(policy, FutureRTCAdapter(config), execute=K, delay=D)
    with pytest.raises(FrtcUserError, match=r"of shape \[4, 16\] \(a 2x2 grid .* gives \[16, 16\]"):
        runtime.next_chunk(images, state, committed)


@pytest.mark.parametrize(
    ("kw", "message"),
    [({"execute": 4.5}, r"execute \(K\) must be a whole number .* 4.5"),
     ({"delay": True}, r"delay \(d\) must be a whole number"),
     ({"delay": -1}, r"delay \(d\) must be >= 0, got -1")],
)  # fmt: skip
def test_execute_and_delay_must_be_whole_steps(policy, kw, message):
    with pytest.raises(FrtcUserError, match=message):
        FutureRTCRuntime(policy, None, **{"execute": K, "delay": D, "mode": "stale", **kw})
    whole = FutureRTCRuntime(policy, None, execute=4.0, delay=np.int64(3), mode="stale")  # type: ignore[arg-type]
    assert (whole.execute, whole.delay) == (4, 3)


def test_a_call_from_another_thread_is_the_same_chunk(policy):
    images, state, committed = _obs()
    runtime = _runtime(policy)
    here = _actions(runtime, images, state, committed)
    there: list[np.ndarray] = []
    job = threading.Thread(target=lambda: there.append(_actions(runtime, images, state, committed)))
    job.start()
    job.join()
    np.testing.assert_array_equal(there[0], here)
