"""The asynchronous control loop: exact timing per mode, the oracle's fork, TE, metrics."""

from __future__ import annotations

import numpy as np
import pytest

from frtc_data.sim import SimConfig
from frtc_train.runtime.futurertc import FutureRTCRuntime
from frtc_train.simeval.environment import MujocoEnvironment
from frtc_train.simeval.loop import LoopConfig, ensemble_action, run_episode
from frtc_train.simeval.metrics import aggregate, boundary_mask, episode_summary
from frtc_train.simeval.modes import MODES, misalignment_modes, resolve_modes
from frtc_train.simeval.oracle import Oracle
from tests.fixtures.validation_factory import RecordingPolicy, identity_adapter, tiny_policy

H, K, STEPS = 12, 4, 22


@pytest.fixture(scope="module")
def env():
    with MujocoEnvironment(SimConfig(image_size=(32, 32), render=False)) as e:
        yield e


@pytest.fixture(scope="module")
def oracle(env):
    o = Oracle(env)
    yield o
    o.close()


def _run(env, oracle, mode: str, d: int, *, measure: bool = True, scene: int = 5, policy=None,
         **loop):  # fmt: skip
    policy = policy or RecordingPolicy(tiny_policy(chunk_size=H))
    spec = MODES[mode] if mode in MODES else misalignment_modes()[mode]
    adapter = identity_adapter()
    runtime = FutureRTCRuntime(
        policy, adapter if spec.needs_adapter else None, execute=K, delay=d, mode=spec.runtime,
        rollforward=adapter.rollforward,
    )  # fmt: skip
    first = env.reset(seed=scene)
    config = LoopConfig(delay=d, execute=K, max_steps=STEPS, measure_errors=measure, **loop)
    trace = run_episode(env, first, runtime, spec, config, noise_seed=11, oracle=oracle)
    return trace, [c.double().numpy() for c in policy.chunks]


@pytest.mark.parametrize("mode", ["stale", "rtc", "futurertc_rtc"])
def test_the_instruction_reaches_every_policy_call(env, oracle, mode):
    """The loop's task goes with every chunk: to sample, and to RTC's guided velocity calls."""
    told, untold = (RecordingPolicy(tiny_policy(chunk_size=H)) for _ in range(2))
    _run(env, oracle, mode, 2, measure=False, policy=told, task="push the puck")
    assert told.tasks and set(told.tasks) == {"push the puck"}
    _run(env, oracle, mode, 2, measure=False, policy=untold)
    assert untold.tasks and set(untold.tasks) == {None}  # no task: the policy's default


@pytest.mark.parametrize("d", [1, 3])
def test_stale_mode_timing(env, oracle, d):
    trace, chunks = _run(env, oracle, "stale", d)
    actions, states = trace.action_array(), np.asarray(trace.states)
    assert trace.steps == STEPS and trace.stall_steps == 0
    assert [c.observed for c in trace.chunks] == list(range(0, STEPS, K))
    assert [c.handoff for c in trace.chunks] == [g + d for g in range(0, STEPS, K)]
    np.testing.assert_array_equal(actions[:d], np.repeat(states[:1], d, 0))  # first-chunk holds
    assert trace.boundaries == [c.handoff for c in trace.chunks if c.handoff < STEPS]
    for chunk, record in zip(chunks, trace.chunks, strict=True):
        h = record.handoff
        n = max(0, min(K, STEPS - h))
        np.testing.assert_array_equal(actions[h : h + n], chunk[:n])  # A[0:K]
        np.testing.assert_allclose(record.state_used, states[record.observed], atol=1e-6)


@pytest.mark.parametrize("mode", ["naive_async", "stale_obs/stale_state/A[d:d+K]"])
def test_naive_async_executes_a_d_to_d_plus_k_after_the_first_chunk(env, oracle, mode):
    """The first chunk runs from its start: the robot held still while it was computed, so
    none of its actions had happened (LeRobot's async client does the same); every later
    chunk skips the ``d`` actions the committed ones overtook."""
    d = 3
    trace, chunks = _run(env, oracle, mode, d)
    actions = trace.action_array()
    for n_chunk, (chunk, record) in enumerate(zip(chunks, trace.chunks, strict=True)):
        h = record.handoff
        n = max(0, min(K, STEPS - h))
        skip = 0 if n_chunk == 0 else d
        np.testing.assert_array_equal(actions[h : h + n], chunk[skip : skip + n])
    assert trace.chunks[0].handoff == d  # the first chunk still waits d steps (holds)


def test_oracle_conditions_on_the_true_execution_time_state(env, oracle):
    d = 3
    trace, _ = _run(env, oracle, "oracle", d)
    states = np.asarray(trace.states)
    for record in trace.chunks[:-1]:  # the last look-ahead reaches past the episode's end
        np.testing.assert_allclose(record.state_used, states[record.handoff], atol=1e-6)
    moved = [not np.allclose(states[r.handoff], states[r.observed]) for r in trace.chunks[1:-1]]
    assert all(moved)  # the true state differs from the stale one once the arm moves


def test_vlash_and_futurertc_condition_on_the_committed_targets(env, oracle):
    d = 2
    for mode in ("vlash", "futurertc"):
        trace, _ = _run(env, oracle, mode, d)
        actions = trace.action_array()
        for record in trace.chunks[1:]:
            np.testing.assert_allclose(record.state_used, actions[record.handoff - 1], atol=1e-6)
            assert record.latent_error is not None and record.state_error is not None


def test_errors_of_the_stale_inputs_are_scored_on_the_same_chunks(env, oracle):
    """Each measured chunk also scores the captured frame and state against the true ones at
    its handoff; a mode conditioned on them scores the same, the episode row pools both."""
    d = 3
    stale, _ = _run(env, oracle, "stale", d)
    states = np.asarray(stale.states)
    for record in stale.chunks[1:-1]:
        assert record.stale_latent_error == pytest.approx(record.latent_error)
        moved = np.linalg.norm(states[record.observed] - states[record.handoff])
        assert record.stale_state_error == pytest.approx(moved, abs=1e-5)
    scm, _ = _run(env, oracle, "scm", d)  # the same stale frame, a corrected state
    moving = [r for r in scm.chunks[1:-1] if r.stale_state_error > 1e-3]
    assert moving and all(r.state_error != pytest.approx(r.stale_state_error) for r in moving)
    row = episode_summary(scm, fps=30.0, window=2)
    measured = [r.stale_latent_error for r in scm.chunks if r.stale_latent_error is not None]
    assert row["stale_latent_error_n"] == len(measured) == len(scm.chunks)
    assert aggregate([row], fps=30.0)["stale_latent_error"] == pytest.approx(np.mean(measured))
    earlier = {k: v for k, v in row.items() if not k.startswith("stale_")}  # an older run's row
    assert aggregate([earlier], fps=30.0)["stale_latent_error"] is None
    oracle_trace, _ = _run(env, oracle, "oracle", d)  # conditioned on the true frame: none
    assert all(r.stale_latent_error is None for r in oracle_trace.chunks)


def test_sync_holds_d_steps_per_chunk_and_counts_them(env, oracle):
    d = 3
    trace, chunks = _run(env, oracle, "sync", d)
    actions, states = trace.action_array(), np.asarray(trace.states)
    period = d + K
    assert [c.observed for c in trace.chunks] == list(range(0, STEPS, period))
    assert trace.stall_steps == sum(min(d, STEPS - g) for g in range(0, STEPS, period))
    hold = states[0]
    for chunk, record in zip(chunks, trace.chunks, strict=True):
        g = record.observed
        held = min(d, STEPS - g)
        np.testing.assert_array_equal(actions[g : g + held], np.repeat(hold[None], held, 0))
        np.testing.assert_allclose(record.state_used, states[g], atol=1e-6)
        n = max(0, min(K, STEPS - g - d))
        np.testing.assert_array_equal(actions[g + d : g + d + n], chunk[:n])
        if n:
            hold = chunk[n - 1]
    assert trace.boundaries[:4] == [0, d, period, period + d]


def test_oracle_look_ahead_does_not_disturb_the_main_simulation(env, oracle):
    with_look_ahead, _ = _run(env, oracle, "stale", 3, measure=True)
    without, _ = _run(env, oracle, "stale", 3, measure=False)
    np.testing.assert_array_equal(with_look_ahead.action_array(), without.action_array())
    np.testing.assert_array_equal(np.asarray(with_look_ahead.states), np.asarray(without.states))
    assert without.chunks[0].latent_error is None


def test_oracle_future_equals_what_the_main_simulation_then_sees(env, oracle):
    env.reset(seed=3)
    committed = np.array([[-1.0, 2.2, 0.05, 0.2], [-0.95, 2.1, 0.04, 0.3]])
    before = env.snapshot()
    images, state = oracle.future(env, committed)
    np.testing.assert_array_equal(env.snapshot().physics, before.physics)
    for action in committed:
        obs = env.step(action)
    np.testing.assert_array_equal(state, obs.state)
    main = env.render()
    for camera, frame in images.items():
        np.testing.assert_array_equal(frame, main[camera])


def test_oracle_mixed_moves_only_the_robot_or_only_the_objects(env, oracle):
    env.reset(seed=3)
    committed = np.array([[-1.0, 2.2, 0.05, 0.2], [-0.95, 2.1, 0.04, 0.3]])  # the puck stays
    now, before = env.render(), env.snapshot()
    handoff, _ = oracle.future(env, committed)
    robot_moved = oracle.mixed(env, committed, robot_at_handoff=True)
    objects_moved = oracle.mixed(env, committed, robot_at_handoff=False)
    np.testing.assert_array_equal(env.snapshot().physics, before.physics)
    for camera in now:
        assert not np.array_equal(handoff[camera], now[camera])  # the arm moved
        np.testing.assert_array_equal(robot_moved[camera], handoff[camera])
        np.testing.assert_array_equal(objects_moved[camera], now[camera])


def test_same_seed_same_episode_and_every_mode_starts_alike(env, oracle):
    a, chunks_a = _run(env, oracle, "te", 2)
    b, _ = _run(env, oracle, "te", 2)
    np.testing.assert_array_equal(a.action_array(), b.action_array())
    stale, chunks_stale = _run(env, oracle, "stale", 2)
    np.testing.assert_array_equal(np.asarray(stale.states)[0], np.asarray(a.states)[0])
    np.testing.assert_array_equal(chunks_stale[0], chunks_a[0])  # same frame, same noise


def test_te_executes_the_weighted_mean_of_overlapping_chunks(env, oracle):
    d = 1
    trace, chunks = _run(env, oracle, "te", d)
    actions = trace.action_array()
    received = [  # the first chunk runs from its start (see above), the others from d
        (r.handoff, c[0 if i == 0 else d :])
        for i, (r, c) in enumerate(zip(trace.chunks, chunks, strict=True))
    ]
    t = received[2][0] + 1  # three chunks cover this step
    rows = [c[t - s] for s, c in received if 0 <= t - s < len(c)]
    assert len(rows) == 3
    w = np.exp(-0.01 * np.arange(3))
    np.testing.assert_allclose(actions[t], (np.asarray(rows) * w[:, None]).sum(0) / w.sum())


def test_ensemble_action_weights_the_oldest_most_and_drops_expired_chunks():
    old, new = np.zeros((4, 2)), np.ones((4, 2))
    received = [(0, old), (2, new), (-10, new)]
    w = np.exp(-0.5 * np.arange(2))
    np.testing.assert_allclose(ensemble_action(received, 3, 0.5), np.full(2, w[1] / w.sum()))
    assert [s for s, _ in received] == [0, 2]


def test_rtc_and_misalignment_modes_execute_their_window(env, oracle):
    d = 2
    trace, chunks = _run(env, oracle, "rtc", d)
    actions = trace.action_array()
    h = trace.chunks[1].handoff
    np.testing.assert_array_equal(actions[h : h + K], chunks[1][d : d + K])
    trace, chunks = _run(env, oracle, "true_obs/stale_state/A[d:d+K]", d)
    states, actions = np.asarray(trace.states), trace.action_array()
    h = trace.chunks[1].handoff
    record = trace.chunks[1]
    np.testing.assert_allclose(record.state_used, states[record.observed], atol=1e-6)
    np.testing.assert_array_equal(actions[h : h + K], chunks[1][d : d + K])


def test_resolve_modes_names_the_nearest_mode():
    from frtc_data.errors import FrtcUserError

    assert [m.name for m in resolve_modes(["sync", "rtc"])] == ["sync", "rtc"]
    with pytest.raises(FrtcUserError, match="futurertc"):
        resolve_modes(["futurrtc"])
    assert len(misalignment_modes()) == 8


def test_boundary_mask_marks_windows_that_span_a_segment_start():
    # 8 actions, segment starts at 0 (ignored), 3 and 6; velocity j spans a[j], a[j+1]
    assert boundary_mask(8, 1, [0, 3, 6]).tolist() == [0, 0, 1, 0, 0, 1, 0]
    assert boundary_mask(8, 2, [0, 3, 6]).tolist() == [0, 1, 1, 0, 1, 1]


def test_kinematics_separate_boundary_jumps_from_smooth_motion():
    from frtc_train.simeval.loop import EpisodeTrace

    trace = EpisodeTrace(index=0, mode="x", delay=1)
    ramp = [np.full(4, 0.1 * t) for t in range(5)]
    jump = [np.full(4, 2.0 + 0.1 * t) for t in range(5)]
    trace.actions, trace.boundaries = ramp + jump, [0, 5]
    trace.targets = trace.actions  # absolute control: the actions are the targets
    row = episode_summary(trace, fps=10.0, window=2)
    assert row["kinematics"]["velocity_boundary_n"] == 1
    inside = row["kinematics"]["velocity_inside_sum"] / row["kinematics"]["velocity_inside_n"]
    assert inside == pytest.approx(2.0)  # |0.1 * 10| over 4 dims
    assert row["kinematics"]["velocity_boundary_sum"] == pytest.approx(np.linalg.norm([16.0] * 4))
    summary = aggregate([row, {**row, "success": True, "success_step": 6}], fps=10.0)
    assert summary["successes"] == 1 and summary["time_to_success_s"] == pytest.approx(0.6)
    assert 0.0 < summary["ci95_low"] < 0.5 < summary["ci95_high"] < 1.0
    assert summary["profile"]["velocity"][2] == pytest.approx(np.linalg.norm([16.0] * 4))


# evaluate-policy's synchronous rollout before it ran on the one loop (its own planner and
# loop, commit 0d9395e): executed-action sums and last actions of episodes 0 and 1
SYNC_GOLDEN = [
    (5, 0.12104699362321189, 38.002823655784596,
     [-1.1160476207733154, 2.267547607421875, 0.12598071992397308, -0.008231575600802898]),
    (5, 0.1871218502461571, 38.33936279732734,
     [-1.0655856132507324, 2.264289617538452, 0.09496155381202698, -0.03578273952007294]),
]  # fmt: skip


def test_the_sync_loop_matches_the_rollout_evaluate_policy_had_before_the_one_loop():
    """The sync mode (what evaluate-policy and validate --modes sync run) gives, episode for
    episode, the synchronous rollout evaluate-policy had before both ran on the one loop."""
    from frtc_train.simeval.environment import MujocoEnvironment
    from frtc_train.simeval.sync_eval import evaluation_scene
    from frtc_train.simeval.validation import ValidationSettings, run_validation

    policy = tiny_policy(chunk_size=H)
    settings = ValidationSettings(
        policy_backend="demo", policy_dir="unused", adapter_dir=None, modes=["sync"], delays=[3],
        episodes=len(SYNC_GOLDEN), execute=K, seed=7, max_seconds=1.0, image_size=[32, 32],
        batch=1,
    )  # fmt: skip
    episodes = run_validation(settings, models=(policy, {}))["episodes"]
    # the same rollouts, to float rounding: BLAS kernels differ between CPUs in the last bits
    # (a different rollout differs by far more than 1e-6)
    for (chunks, distance, _, _), ours in zip(SYNC_GOLDEN, episodes, strict=True):
        assert ours["chunks"] == chunks
        assert ours["final_distance"] == pytest.approx(distance, rel=1e-6)
    runtime = FutureRTCRuntime(policy, None, execute=K, delay=3, mode="stale")
    with MujocoEnvironment(SimConfig(image_size=(32, 32), jpeg_quality=90, render=False)) as env:
        for i, (_, _, total, last) in enumerate(SYNC_GOLDEN):
            first = env.reset(seed=evaluation_scene(7, i))
            trace = run_episode(env, first, runtime, MODES["sync"],
                                LoopConfig(delay=3, execute=K, max_steps=30),
                                noise_seed=evaluation_scene(8, i))  # fmt: skip
            actions = trace.action_array()
            assert actions.sum() == pytest.approx(total, rel=1e-6)
            assert actions[-1].tolist() == pytest.approx(last, rel=1e-6, abs=1e-7)


def test_relative_scene_kinematics_are_of_the_joint_targets_and_holds_are_zero():
    """Under relative control the loop holds with zero actions and measures the targets."""
    policy = tiny_policy(chunk_size=H)
    config = SimConfig(image_size=(32, 32), render=False, control="relative")
    with MujocoEnvironment(config) as env:
        first = env.reset(seed=3)
        runtime = FutureRTCRuntime(policy, None, execute=4, delay=2, mode="stale")
        trace = run_episode(env, first, runtime, MODES["sync"], LoopConfig(delay=2, execute=4,
                            max_steps=12), noise_seed=1)  # fmt: skip
    actions, targets = trace.action_array(), trace.target_array()
    assert not actions[:2].any()  # the first stall holds still: zero relative motion
    states = np.asarray(trace.states[:-1], np.float32).astype(np.float64)
    np.testing.assert_allclose(targets, states + actions.astype(np.float32), atol=1e-9)
