"""An adapter of another latent grid than the policy's is refused before any chunk is produced.

An adapter exported without an encoder identity cannot be told apart from the policy's own
by the identity check; before, it ran the first chunk (``d = 0`` skips the adapter) and then
failed every chunk with the adapter's own input error.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import CameraLayout, FutureRTCAdapter
from frtc_train.runtime.futurertc import ChunkRequest, FutureRTCRuntime
from tests.fixtures.validation_factory import CAMERAS, DIM, identity_adapter, tiny_policy

REFUSED = r"adapter was trained on latents of camera .* \[4, 16\] \(a 2x2 grid .* gives \[16, 16\]"


def _coarse_adapter() -> FutureRTCAdapter:
    """The toy adapter on a 2x2 grid (the policy's encoder gives 4x4), no encoder recorded."""
    config = identity_adapter().config
    cameras = [CameraLayout(key=c, grid=[2, 2], dim=DIM) for c in CAMERAS]
    return FutureRTCAdapter(replace(config, cameras=cameras, encoder=None))


def _images() -> dict[str, np.ndarray]:
    return {c: np.zeros((32, 32, 3), np.uint8) for c in CAMERAS}


@pytest.mark.parametrize("mode", ["futurertc", "scm", "futurertc_rtc"])
def test_the_first_chunk_of_a_control_loop_is_refused_not_the_second(mode: str) -> None:
    runtime = FutureRTCRuntime(tiny_policy(), _coarse_adapter(), execute=4, delay=2, mode=mode)
    runtime.reset()  # the server's reset: the first observation becomes z[0]
    with pytest.raises(FrtcUserError, match=REFUSED):
        runtime.next_chunk(_images(), np.zeros(4), np.zeros((0, 4)))  # d = 0: adapter unused


def test_a_reset_with_the_first_frame_is_refused() -> None:
    runtime = FutureRTCRuntime(tiny_policy(), _coarse_adapter(), execute=4, delay=2)
    with pytest.raises(FrtcUserError, match=REFUSED):
        runtime.reset(_images(), seed=0)
    with pytest.raises(FrtcUserError, match=REFUSED):
        runtime.start_episodes([_images()], [0])


def test_latents_passed_in_are_checked_too() -> None:
    policy = tiny_policy()
    runtime = FutureRTCRuntime(policy, _coarse_adapter(), execute=4, delay=2, mode="stale")
    ok = FutureRTCRuntime(policy, None, execute=4, delay=2, mode="stale")
    latents = ok.encode(_images())
    episode = ok.start_episodes([_images()], [0])[0]
    request = ChunkRequest(_images(), np.zeros(4), np.zeros((0, 4)), latents=latents)
    with pytest.raises(FrtcUserError, match=REFUSED):
        runtime.next_chunks([request], [episode])


def test_the_policys_own_grid_still_runs() -> None:
    runtime = FutureRTCRuntime(tiny_policy(), identity_adapter(), execute=4, delay=2)
    runtime.reset(_images(), seed=0)
    plan = runtime.next_chunk(_images(), np.zeros(4), np.zeros((2, 4)))
    assert plan.actions.shape == (12, 4) and np.isfinite(plan.actions).all()


@pytest.mark.integration
def test_a_vla_declaring_its_grid_refuses_the_adapter_at_construction(tmp_path: Path) -> None:
    from frtc_train.policies.base import build_policy
    from frtc_train.testing.tiny_vla import build_tiny_smolvla, tiny_vla_adapter

    policy = build_policy("smolvla", build_tiny_smolvla(tmp_path / "ckpt"), device="cpu")
    config = tiny_vla_adapter().config
    cameras = [CameraLayout(key=c.key, grid=[2, 2], dim=c.dim) for c in config.cameras]
    adapter = FutureRTCAdapter(replace(config, cameras=cameras, chunk_size=None))
    with pytest.raises(FrtcUserError, match=r"\[4, 32\] \(a 2x2 grid of width 32\) .* \[16, 32\]"):
        FutureRTCRuntime(policy, adapter, execute=4, delay=2)
