"""Episodes run side by side: one policy call per chunk for all, each episode as if alone."""

from __future__ import annotations

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.sim import SimConfig
from frtc_train.runtime.futurertc import ChunkRequest, FutureRTCRuntime
from frtc_train.simeval.environment import MujocoEnvironment
from frtc_train.simeval.loop import LoopConfig, episode_loop, run_episode
from frtc_train.simeval.modes import MODES
from frtc_train.simeval.oracle import Oracle
from frtc_train.simeval.side_by_side import run_side_by_side
from frtc_train.simeval.validation import ValidationSettings
from tests.fixtures.validation_factory import RecordingPolicy, identity_adapter, tiny_policy

H, K, D, STEPS = 12, 4, 2, 26
SCENES = (3, 5, 8)


@pytest.fixture(scope="module")
def envs():
    opened = [MujocoEnvironment(SimConfig(image_size=(32, 32), render=False)) for _ in SCENES]
    yield opened
    for env in opened:
        env.close()


@pytest.fixture(scope="module")
def oracle(envs):
    o = Oracle(envs[0])
    yield o
    o.close()


def _runtime(mode: str, policy) -> FutureRTCRuntime:
    spec, adapter = MODES[mode], identity_adapter()
    return FutureRTCRuntime(
        policy, adapter if spec.needs_adapter else None, execute=K, delay=D, mode=spec.runtime,
        rollforward=adapter.rollforward,
    )  # fmt: skip


def _loop(env, oracle, runtime, mode: str, scene: int):
    first = env.reset(seed=scene)
    config = LoopConfig(delay=D, execute=K, max_steps=STEPS)
    return episode_loop(env, first, runtime, MODES[mode], config, index=scene,
                        noise_seed=100 + scene, oracle=oracle)  # fmt: skip


def _alone(env, oracle, mode: str, scene: int, policy):
    first = env.reset(seed=scene)
    config = LoopConfig(delay=D, execute=K, max_steps=STEPS)
    runtime = _runtime(mode, policy)
    return run_episode(env, first, runtime, MODES[mode], config, index=scene,
                       noise_seed=100 + scene, oracle=oracle)  # fmt: skip


MODE_NAMES = [
    "sync", "stale", "naive_async", "vlash", "scm", "futurertc", "oracle", "te", "rtc",
    "futurertc_rtc",
]  # fmt: skip


@pytest.mark.parametrize("mode", MODE_NAMES)
def test_one_episode_side_by_side_is_the_episode_run_alone_bit_for_bit(envs, oracle, mode):
    policy = tiny_policy(chunk_size=H)
    alone = _alone(envs[0], oracle, mode, SCENES[0], policy)
    (together,) = run_side_by_side(
        [_loop(envs[0], oracle, _runtime(mode, policy), mode, SCENES[0])], _runtime(mode, policy)
    )
    np.testing.assert_array_equal(together.action_array(), alone.action_array())
    assert [c.latent_error for c in together.chunks] == [c.latent_error for c in alone.chunks]
    assert together.success == alone.success and together.steps == alone.steps


@pytest.mark.parametrize("mode", MODE_NAMES)
def test_episodes_side_by_side_share_policy_calls_and_each_follows_its_own_run(envs, oracle, mode):
    """Three scenes together: one sample call per chunk round, not one per episode, and each
    episode executes what it executes alone (up to float rounding of the batched products)."""
    base = tiny_policy(chunk_size=H)
    alone = [_alone(env, oracle, mode, s, base) for env, s in zip(envs, SCENES, strict=True)]
    policy = RecordingPolicy(base)
    runtime = _runtime(mode, policy)
    loops = [_loop(env, oracle, runtime, mode, s) for env, s in zip(envs, SCENES, strict=True)]
    together = run_side_by_side(loops, runtime)
    for one, both in zip(alone, together, strict=True):
        assert both.index == one.index and both.steps == one.steps
        np.testing.assert_allclose(both.action_array(), one.action_array(), atol=1e-5)
        assert len(both.chunks) == len(one.chunks)
    rounds = max(len(t.chunks) for t in together)
    calls = len(policy.states) if mode != "rtc" else len(policy.chunks)
    assert calls <= rounds + 1 < sum(len(t.chunks) for t in together)


def test_next_chunks_batches_requests_of_different_delays_apart():
    """Requests with different committed lengths are planned in separate batches; each row is
    the chunk the request gets alone (same noise, up to float rounding)."""
    policy = tiny_policy(chunk_size=H)
    runtime = _runtime("futurertc", policy)
    rng = np.random.default_rng(0)
    frames = [{c: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for c in policy.cameras}
              for _ in range(3)]  # fmt: skip
    requests = [
        ChunkRequest(f, rng.normal(size=4), rng.normal(size=(d, 4)) * 0.01)
        for f, d in zip(frames, (1, 3, 1), strict=True)
    ]
    plans = runtime.next_chunks(requests, runtime.start_episodes(frames, [7, 8, 9]))
    for request, frame, seed, plan in zip(requests, frames, (7, 8, 9), plans, strict=True):
        runtime.reset(frame, seed=seed)
        alone = runtime.next_chunk(request.images, request.state, request.committed)
        np.testing.assert_allclose(plan.actions, alone.actions, atol=1e-5)
        np.testing.assert_allclose(plan.state, alone.state, atol=1e-6)


def _settings(**overrides) -> ValidationSettings:
    base = {"policy_backend": "demo", "policy_dir": "p", "adapter_dir": None}
    grid = {"modes": ["sync", "stale"], "delays": [2, 4], "episodes": 5}
    return ValidationSettings(**{**base, **grid, **overrides})


def test_task_groups_are_consecutive_episodes_of_one_mode_and_delay():
    groups = _settings(batch=2).task_groups()
    assert groups[:3] == [
        [("sync", 2, 0), ("sync", 2, 1)], [("sync", 2, 2), ("sync", 2, 3)], [("sync", 2, 4)],
    ]  # fmt: skip
    assert [t for g in groups for t in g] == _settings().tasks()
    assert all(len({t[:2] for t in g}) == 1 and len(g) <= 2 for g in groups)
    assert len(_settings(batch=16).task_groups()) == 4  # one per (mode, delay)


def test_a_batch_below_one_is_refused():
    with pytest.raises(FrtcUserError, match="--batch must be >= 1"):
        _settings(batch=0)
