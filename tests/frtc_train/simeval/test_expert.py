"""The perfect-forecast chunker: the scene's regime without a policy (``validate --expert``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from frtc_data.sim import SimConfig
from frtc_train.cli.main import main
from frtc_train.simeval.environment import MujocoEnvironment
from frtc_train.simeval.expert import ExpertRuntime, expert_misalignment, expert_settings


def test_the_expert_chunk_is_what_the_teleoperator_then_does_and_leaves_the_scene_alone():
    config = SimConfig(render=False, cameras=(), control="relative")
    with MujocoEnvironment(config) as env:
        env.reset(seed=3)
        before = env.snapshot()
        runtime = ExpertRuntime(env, "steady", 6, mode="stale", look_ahead=False)
        runtime.reset(seed=1)
        plan = runtime.next_chunk({}, env.observe().state, np.zeros((0, 4)))
        assert plan.actions.shape == (6, 4) and plan.shift == 0
        np.testing.assert_array_equal(env.snapshot().physics, before.physics)  # untouched
        for action in plan.actions:  # the chunk, executed, is the teleoperator's own rollout
            env.step(action)
        runtime.close()
        replay = ExpertRuntime(env, "steady", 6, mode="naive_async", look_ahead=False)
        replay.reset(seed=1)
        env.restore(before)
        shifted = replay.next_chunk({}, env.observe().state, np.zeros((2, 4)))
        np.testing.assert_array_equal(shifted.actions, plan.actions[2:])  # A[d:H]
        replay.close()


def test_with_perfect_forecasts_the_relative_scene_shows_the_papers_pattern():
    """Relative actions: a stale chunk run from its start replays motion, its tail does not."""
    settings = expert_settings("push-relative", "steady", [8], 3, max_seconds=6.0)
    results = expert_misalignment(settings, "steady", 16)
    rate = {(r["mode"], r["delay"]): r["success_rate"] for r in results["rows"]}
    assert rate[("sync", 0)] == 1.0
    assert rate[("stale_obs/stale_state/A[d:d+K]", 8)] > rate[("stale_obs/stale_state/A[0:K]", 8)]
    assert rate[("true_obs/true_state/A[0:K]", 8)] > rate[("true_obs/true_state/A[d:d+K]", 8)]


def test_validate_expert_writes_the_table_and_refuses_a_policy(tmp_path, capsys):
    out = tmp_path / "expert"
    argv = ["validate", "--analysis", "misalignment", "--expert", "steady", "--delays", "2",
            "--episodes", "1", "--max-seconds", "1", "--output", str(out)]  # fmt: skip
    assert main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["policy_backend"] == "expert"
    assert len(results["rows"]) == 5 and "Misalignment analysis" in capsys.readouterr().out
    assert main(["validate", "--expert", "steady", "--output", str(out)]) == 2  # no --analysis
    assert "--expert runs the misalignment analysis" in capsys.readouterr().err


@pytest.mark.parametrize("horizon", [0])
def test_a_horizon_below_one_is_refused(horizon):
    with MujocoEnvironment(SimConfig(render=False, cameras=())) as env, pytest.raises(ValueError):
        ExpertRuntime(env, "steady", horizon, mode="stale", look_ahead=False)


def test_horizon_without_expert_is_refused(tmp_path, capsys):
    """``--horizon`` applies to ``--expert`` only; next to a policy it was silently ignored."""
    argv = ["validate", "--policy", str(tmp_path), "--horizon", "8"]
    argv += ["--output", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--horizon sets the chunk the --expert plans" in err[0]
