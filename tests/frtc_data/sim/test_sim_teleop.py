"""The scripted teleoperator: deterministic, driven by observable state, and it succeeds."""

from __future__ import annotations

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.sim import EpisodeSeeds, ScriptedTeleop, SimConfig, SimEnv, scene, teleop_rollout
from frtc_data.sim.teleop import LIFT_HIGH, plan_push


def _rollout(
    env: SimEnv, seed: int, index: int, operator: str = "human", **kwargs: float
) -> tuple[object, np.ndarray]:
    seeds = EpisodeSeeds.derive(seed, index)
    first = env.reset(seed=seeds.scene)
    commands: list[np.ndarray] = []
    result = teleop_rollout(
        env,
        ScriptedTeleop(seeds.teleop, operator),
        first,
        on_sample=lambda t, c: commands.append(c),
        **kwargs,
    )
    return result, np.stack(commands)


@pytest.fixture
def env() -> SimEnv:
    with SimEnv(SimConfig(render=False)) as sim:
        yield sim


def test_teleop_is_deterministic_given_the_seed(env: SimEnv) -> None:
    result_a, commands_a = _rollout(env, 3, 0)
    result_b, commands_b = _rollout(env, 3, 0)
    assert result_a == result_b
    np.testing.assert_array_equal(commands_a, commands_b)
    _, commands_c = _rollout(env, 4, 0)
    assert commands_c.shape != commands_a.shape or not np.array_equal(commands_c, commands_a)


def test_commands_are_float32_exact_joint_targets(env: SimEnv) -> None:
    _, commands = _rollout(env, 0, 1)
    assert commands.shape[1] == len(scene.JOINT_NAMES)
    np.testing.assert_array_equal(commands, commands.astype(np.float32))
    assert np.all(commands[:, 2] >= 0.0) and np.all(commands[:, 2] <= 0.12)


def test_plan_is_a_function_of_the_observable_scene() -> None:
    puck, goal = np.array([0.28, 0.0]), np.array([0.28, 0.15])
    behind = scene.inverse_kinematics(np.array([0.28, -0.047]), np.pi / 2, 0.0, np.zeros(4))
    target, lift, yaw, move = plan_push(behind, puck, goal)
    assert lift == 0.0 and move == 1.0 and yaw == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(target, [0.28, -0.047 + 0.03], atol=1e-9)  # pushes goalwards
    in_front = scene.inverse_kinematics(np.array([0.28, 0.06]), np.pi / 2, 0.0, np.zeros(4))
    target, lift, _, move = plan_push(in_front, puck, goal)
    assert lift == LIFT_HIGH and move == 0.0  # on the wrong side: lift before crossing over
    assert target[1] < 0.06
    again = plan_push(in_front, puck, goal)
    np.testing.assert_array_equal(again[0], target)


def test_plan_changes_continuously_with_the_state() -> None:
    puck, goal = np.array([0.28, 0.0]), np.array([0.28, 0.15])
    previous = None
    for y in np.linspace(-0.12, 0.0, 400):  # the tool slides up to the puck and into it
        for lift in (0.0, 0.02):
            q = scene.inverse_kinematics(np.array([0.28, y]), np.pi / 2, lift, np.zeros(4))
            target, _, _, _ = plan_push(q, puck, goal)
            if previous is not None and lift == 0.0:
                assert np.linalg.norm(target - previous) < 0.004  # no jumps between neighbours
            if lift == 0.0:
                previous = target


def test_inverse_kinematics_round_trips() -> None:
    for xy in ([0.3, 0.1], [0.2, -0.15], [0.36, 0.0]):
        q = scene.inverse_kinematics(np.array(xy), 0.3, 0.02, np.zeros(4))
        np.testing.assert_allclose(scene.tool_xy(q), xy, atol=1e-9)
        assert scene.paddle_yaw(q) % np.pi == pytest.approx(0.3 % np.pi)


def test_operators_differ_between_episodes() -> None:
    leads = {ScriptedTeleop(EpisodeSeeds.derive(0, i).teleop).style.lead for i in range(8)}
    assert len(leads) == 8 and max(leads) - min(leads) > 0.004


def test_the_steady_operator_is_a_function_of_the_scene_only(env: SimEnv) -> None:
    """Two steady operators with different seeds command the same scene identically."""
    scene_seed = EpisodeSeeds.derive(2, 0).scene
    runs = []
    for teleop_seed in (11, 12):
        first = env.reset(seed=scene_seed)
        samples: list[np.ndarray] = []
        result = teleop_rollout(
            env, ScriptedTeleop(teleop_seed, "steady"), first,
            on_sample=lambda t, c, out=samples: out.append(c),  # type: ignore[misc]
        )  # fmt: skip
        runs.append((result, np.stack(samples)))
    assert runs[0][0] == runs[1][0] and runs[0][0].success
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    _, human = _rollout(env, 2, 0)
    assert human.shape != runs[0][1].shape or not np.array_equal(human, runs[0][1])


def test_an_unknown_operator_is_refused() -> None:
    with pytest.raises(FrtcUserError, match=r"unknown operator 'calm'.*human or steady"):
        ScriptedTeleop(0, "calm")


@pytest.mark.integration
def test_the_steady_operator_succeeds(env: SimEnv) -> None:
    results = [_rollout(env, 0, i, "steady")[0] for i in range(20)]
    successes = sum(r.success for r in results)  # type: ignore[attr-defined]
    assert successes >= 19, f"{successes}/20 steady teleop episodes succeeded"


@pytest.mark.integration
def test_teleop_succeeds_in_at_least_95_percent(env: SimEnv) -> None:
    results = [_rollout(env, 0, i)[0] for i in range(40)]
    successes = sum(r.success for r in results)  # type: ignore[attr-defined]
    assert successes >= 38, f"{successes}/40 teleop episodes succeeded"


@pytest.mark.integration
def test_stale_observations_slow_the_operator_down(env: SimEnv) -> None:
    fresh = [_rollout(env, 1, i)[0] for i in range(6)]
    stale = [_rollout(env, 1, i, stale_seconds=0.2)[0] for i in range(6)]

    def mean_time(results: list) -> float:
        return float(np.mean([r.success_step or r.steps for r in results]))

    assert mean_time(stale) > 1.5 * mean_time(fresh)


def test_leader_moves_like_a_hand(env: SimEnv) -> None:
    for index in range(4):
        _, commands = _rollout(env, 5, index)
        tool = np.array([scene.tool_xy(q) for q in commands])
        speed = np.linalg.norm(np.diff(tool, axis=0), axis=1) / 0.01  # 100 Hz commands
        assert speed.max() < 2.0, f"episode {index}: the leader jumps at {speed.max():.1f} m/s"
        assert 0.05 < np.median(speed) < 0.5
