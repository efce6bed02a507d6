"""The push-relative scene: relative joint actions recorded, converted and replayed end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.convert.mapping import parse_mapping
from frtc_data.errors import FrtcUserError, MappingError
from frtc_data.presets import load_preset
from frtc_data.sim import (
    EpisodeSeeds,
    ScriptedTeleop,
    SimConfig,
    SimEnv,
    scene_variant,
    teleop_rollout,
)
from frtc_data.sim.replay import dataset_sim_options, replay_dataset


def test_the_teleoperator_solves_the_relative_scene() -> None:
    for index in range(3):
        seeds = EpisodeSeeds.derive(0, index)
        with SimEnv(SimConfig(render=False, control="relative")) as env:
            first = env.reset(seed=seeds.scene)
            result = teleop_rollout(env, ScriptedTeleop(seeds.teleop), first)
        assert result.success, f"episode {index}"


def test_relative_actions_move_from_the_reported_joints() -> None:
    with SimEnv(SimConfig(render=False, control="relative")) as env:
        obs = env.reset(seed=1)
        step = np.array([0.02, -0.01, 0.0, 0.0])
        np.testing.assert_allclose(env.target_of(step), obs.state + step)
        np.testing.assert_allclose(env.action_for(obs.state + step), step)
        for _ in range(20):
            obs = env.step(step)  # a constant relative action keeps moving the arm
        assert obs.state[0] - env.initial_state[1] > 0.1
        hold = env.config.hold_action(obs.state, last=step)
        assert not hold.any()  # holding still is zero relative motion, not the last action
        before = env.follower_position()
        for _ in range(30):
            obs = env.step(hold)
        assert np.abs(env.follower_position() - before).max() < 0.03
    absolute = SimConfig(render=False)
    np.testing.assert_array_equal(absolute.hold_action(obs.state, last=step), step)


def test_unknown_control_and_scene_are_user_errors() -> None:
    with pytest.raises(FrtcUserError, match="control must be one of absolute, relative"):
        SimConfig(control="delta")
    with pytest.raises(FrtcUserError, match="did you mean 'push-relative'"):
        scene_variant("push-relativ")


@pytest.mark.integration
def test_recorded_convert_relative_and_replay_exactly(tmp_path: Path) -> None:
    rec, rel, ab = tmp_path / "rec", tmp_path / "relative", tmp_path / "absolute"
    argv = ["record-sim", "--scene", "push-relative", "--episodes", "2", "--size", "32", "32"]
    assert frtc_data([*argv, "--output", str(rec), "--quiet"]) == 0
    inputs = sorted(str(p) for p in rec.glob("episode_*"))
    for preset, out in (("frtc-sim-relative", rel), ("frtc-sim", ab)):
        assert frtc_data(["convert", *inputs, "--preset", preset, "--output", str(out)]) == 0
    assert dataset_sim_options(rel)["control"] == "relative"
    assert dataset_sim_options(ab)["control"] == "absolute"
    table_r = pq.read_table(sorted((rel / "data").glob("*/*.parquet"))).to_pydict()
    table_a = pq.read_table(sorted((ab / "data").glob("*/*.parquet"))).to_pydict()
    state = np.asarray(table_a["observation.state"], dtype=np.float64)
    leader = np.asarray(table_a["action"], dtype=np.float64)
    relative = np.asarray(table_r["action"], dtype=np.float64)
    # the leader's targets minus the follower's joints at the same tick (float32 rounding)
    np.testing.assert_allclose(relative, leader - state, atol=2e-7)
    assert np.abs(relative).max() < 0.5  # increments, not joint positions
    for result in replay_dataset(rel):
        assert result.max_error.max() < 1e-5
        assert result.success_reproduced is not False


def test_relative_to_needs_an_existing_feature_of_the_same_width() -> None:
    base = load_preset("frtc-sim-relative")
    wrong = {**base["features"]["action"][0], "relative_to": "observation.stat"}
    with pytest.raises(MappingError, match=r"relative_to: 'observation\.stat' is not a feature"):
        parse_mapping({**base, "features": {**base["features"], "action": [wrong]}})
    itself = {**base["features"]["action"][0], "relative_to": "action"}
    with pytest.raises(MappingError, match="must be another feature read from sources"):
        parse_mapping({**base, "features": {**base["features"], "action": [itself]}})


@pytest.mark.integration
def test_a_push_slide_recording_converts_and_replays_in_its_own_physics(tmp_path: Path) -> None:
    rec, out = tmp_path / "rec", tmp_path / "slide"
    argv = ["record-sim", "--scene", "push-slide", "--operator", "steady", "--episodes", "1"]
    assert frtc_data([*argv, "--size", "32", "32", "--output", str(rec), "--quiet"]) == 0
    inputs = sorted(str(p) for p in rec.glob("episode_*"))
    assert frtc_data(["convert", *inputs, "--preset", "frtc-sim-slide", "--output", str(out)]) == 0
    assert dataset_sim_options(out) == {"control": "relative", "sliding_friction": 0.1}
    for result in replay_dataset(out):  # the puck's slide is replayed, not the default friction
        assert result.max_error.max() < 1e-5
        assert result.success_reproduced is not False
