"""FutureRTCRuntime's arguments as library users pass them: seeds, the RTC clip, the task,
frames not in a dict, bfloat16 tensors and an adapter cast to half precision."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.runtime.futurertc import FutureRTCRuntime
from tests.fixtures.validation_factory import CAMERAS, identity_adapter, tiny_policy

K, D = 4, 2


@pytest.fixture(scope="module")
def policy():
    return tiny_policy()


def _images() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {c: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for c in CAMERAS}


def _committed() -> np.ndarray:
    return np.array([[-1.0, 2.2, 0.05, 0.0], [-0.99, 2.2, 0.05, 0.1]])


@pytest.mark.parametrize("seed", ["x", 1.5, -1, True])
def test_a_seed_that_is_no_whole_number_is_refused(policy, seed) -> None:
    with pytest.raises(FrtcUserError, match=r"seed must be (a whole number|>= 0), got"):
        FutureRTCRuntime(policy, None, execute=K, delay=D, mode="stale", seed=seed)
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=D, mode="stale")
    with pytest.raises(FrtcUserError, match=r"seed must be (a whole number|>= 0), got"):
        runtime.reset(seed=seed)
    with pytest.raises(FrtcUserError, match=r"seed must be (a whole number|>= 0), got"):
        runtime.start_episodes([_images()], [seed])


@pytest.mark.parametrize("beta", [float("nan"), -1.0, float("inf")])
def test_an_rtc_clip_that_is_no_number_at_least_0_is_refused(policy, beta) -> None:
    with pytest.raises(FrtcUserError, match=r"rtc_beta .* must be a number >= 0"):
        FutureRTCRuntime(policy, None, execute=K, delay=D, mode="rtc", rtc_beta=beta)


@pytest.mark.parametrize("task", [3, ["pick"], b"pick"])
def test_a_task_that_is_no_string_is_refused(policy, task) -> None:
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=D, mode="stale")
    with pytest.raises(FrtcUserError, match=r"task is .*; pass the instruction as a string"):
        runtime.next_chunk(_images(), np.zeros(4), _committed(), task=task)


@pytest.mark.parametrize("images", [None, np.zeros((32, 32, 3), np.uint8), [np.zeros(3)]])
def test_frames_not_in_a_dict_name_the_cameras(policy, images) -> None:
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=D, mode="stale")
    with pytest.raises(FrtcUserError, match=rf"images is .*; pass \{{'{CAMERAS[0]}': frame"):
        runtime.next_chunk(images, np.zeros(4), _committed())
    if images is not None:  # reset() without images is an episode's start from its 1st call
        with pytest.raises(FrtcUserError, match="images is"):
            runtime.reset(images)


def test_bfloat16_tensors_are_read_as_their_float32_values(policy) -> None:
    """A bf16 pipeline's state and actions (numpy has no bfloat16) give the float32 chunk."""
    committed = torch.tensor(_committed(), dtype=torch.bfloat16)
    state = torch.tensor([-1.1, 2.3, 0.07, 0.0], dtype=torch.bfloat16)
    plans = []
    for c, s in ((committed, state), (committed.float().numpy(), state.float().numpy())):
        runtime = FutureRTCRuntime(policy, identity_adapter(), execute=K, delay=D, seed=3)
        runtime.reset(_images())
        plans.append(runtime.next_chunk(_images(), s, c, pending=c))
    np.testing.assert_array_equal(plans[0].actions, plans[1].actions)


@pytest.mark.parametrize("mode", ["futurertc", "scm", "futurertc_rtc"])
def test_an_adapter_cast_to_half_precision_runs_as_the_float32_one(policy, mode) -> None:
    plans = []
    for adapter in (identity_adapter().half(), identity_adapter()):
        runtime = FutureRTCRuntime(policy, adapter, execute=K, delay=D, mode=mode, seed=3)
        runtime.reset(_images())
        plans.append(runtime.next_chunk(_images(), np.zeros(4), _committed(), _committed()))
        assert next(adapter.parameters()).dtype == torch.float32
    np.testing.assert_allclose(plans[0].actions, plans[1].actions, atol=1e-5)


def test_a_policy_that_returns_nan_gives_no_chunk() -> None:
    """A broken checkpoint (NaN weights): the runtime refuses to return the chunk, so a
    library user's control loop never sends a NaN target to the robot."""
    from frtc_train.runtime.futurertc import NonFiniteChunkError

    broken = tiny_policy()
    with torch.no_grad():
        for weight in broken.net.head.parameters():
            weight.fill_(float("nan"))
    runtime = FutureRTCRuntime(broken, None, execute=K, delay=D, mode="stale")
    with pytest.raises(NonFiniteChunkError, match=r"non-finite action \(NaN or inf\)"):
        runtime.next_chunk(_images(), np.zeros(4), _committed())
