"""``frtc-train record-rollouts``: the policy's asynchronous rollouts, recorded like teleop."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_data.sim import Observation, SimConfig, SimEnv
from frtc_data.sim.env import JointSampleHook
from frtc_data.sim.replay import load_episodes
from frtc_train.cli.main import main as frtc_train
from frtc_train.runtime.futurertc import FutureRTCRuntime, Plan
from tests.fixtures.validation_factory import write_models


@pytest.mark.integration
def test_rollouts_convert_and_replay_exactly(tmp_path: Path, capsys) -> None:
    policy, _ = write_models(tmp_path / "models")
    out = tmp_path / "rollouts"
    argv = ["record-rollouts", str(policy), "--episodes", "2", "--output", str(out), "--size",
            "32", "32", "--execute", "4", "--delays", "1", "4", "--quiet"]  # fmt: skip
    assert frtc_train(argv) == 0
    printed = capsys.readouterr().out
    assert "recorded 2 policy rollouts" in printed
    summary = json.loads((out / "record_sim.json").read_text())
    # the convert command it prints names the preset of the scene it recorded in
    assert printed.rstrip().endswith(f"frtc-data convert {out}/episode_* --preset frtc-sim")
    assert [Path(e["path"]).name for e in summary["episodes"]] == [
        "episode_000000.mcap", "episode_000001.mcap",
    ]  # fmt: skip
    assert (summary["scene"], summary["preset"]) == ("push", "frtc-sim")  # as record-sim's
    dataset = tmp_path / "dataset"
    inputs = sorted(str(p) for p in out.glob("episode_*"))
    assert frtc_data(["convert", *inputs, "--preset", "frtc-sim", "--output", str(dataset),
                      "--quiet"]) == 0  # fmt: skip
    # the leader stream holds the executed actions: replaying them reproduces every state
    assert frtc_data(["replay", str(dataset)]) == 0
    assert "max state error 0 rad" in capsys.readouterr().out
    episode = load_episodes(dataset, [0])[0]
    assert len(episode.actions) == summary["episodes"][0]["frames"]
    assert np.isfinite(episode.actions).all()


def test_delays_beyond_the_chunk_are_refused(tmp_path: Path, capsys) -> None:
    policy, _ = write_models(tmp_path / "models")
    argv = ["record-rollouts", str(policy), "--episodes", "1", "--output", str(tmp_path / "o"),
            "--execute", "4", "--delays", "1", "6"]  # fmt: skip
    assert frtc_train(argv) == 2
    assert "d_max <= K = 4" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


class _StepLog(SimEnv):
    """The real scene, keeping every action it executed (row ``t`` = the action of step ``t``)."""

    def __init__(self, config: SimConfig) -> None:
        super().__init__(config)
        self.executed: list[np.ndarray] = []

    def step(
        self, action: np.ndarray, on_joint_sample: JointSampleHook | None = None
    ) -> Observation:
        self.executed.append(np.asarray(action, dtype=np.float64).copy())
        return super().step(action, on_joint_sample)


class _PlanLog:
    """Wraps a real runtime's ``next_chunk``: keeps ``(images, state, committed, actions)``."""

    def __init__(self, runtime: FutureRTCRuntime) -> None:
        self.calls: list[tuple[dict, np.ndarray, np.ndarray, np.ndarray]] = []
        self._next_chunk = runtime.next_chunk
        runtime.next_chunk = self

    def __call__(
        self, images: dict[str, np.ndarray], state: np.ndarray, committed: np.ndarray,
        pending: np.ndarray | None = None, **kw: Any,
    ) -> Plan:  # fmt: skip
        plan = self._next_chunk(images, state, committed, pending, **kw)
        frames = {key: frame.copy() for key, frame in images.items()}
        self.calls.append((frames, np.array(state), np.array(committed), plan.actions.copy()))
        return plan


@pytest.mark.parametrize("delay", [1, 3, 4])
def test_each_chunk_is_planned_from_the_observation_d_steps_before_it_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, delay: int
) -> None:
    from frtc_data.sim.env import jpeg_round_trip
    from frtc_data.sim.rollout import EpisodeSeeds
    from frtc_train.simeval import recording as policy_rollouts
    from frtc_train.simeval.recording import JPEG_QUALITY, PolicyDriver

    monkeypatch.setattr(policy_rollouts, "MAX_SECONDS", 1.5)  # 45 steps: the untrained policy
    policy, _ = write_models(tmp_path / "models")  # never succeeds, so each episode times out
    k = 4
    driver = PolicyDriver(str(policy), execute=k, delays=(delay, delay))
    log = _PlanLog(driver.runtime())  # the real stale-mode runtime the driver plans with
    ticks: list = []
    seeds = EpisodeSeeds.derive(1, 0)
    env = _StepLog(SimConfig(image_size=(32, 32)))
    with env:
        first = env.reset(seed=seeds.scene)
        result = driver(env, first, seeds, lambda t_ns, command: None, ticks.append)
        executed = np.stack(env.executed)
    assert [obs.step for obs in ticks] == list(range(46)) and len(executed) == result.steps == 45
    assert len(log.calls) > 10
    for j, (images, state, committed, actions) in enumerate(log.calls):
        start = j * k  # chunk j runs steps start .. start + K - 1
        seen = 0 if j == 0 else start - delay  # the first chunk comes from the reset frame
        obs = ticks[seen]
        np.testing.assert_array_equal(state, obs.state)
        for camera, frame in obs.images.items():
            expected = jpeg_round_trip(frame, JPEG_QUALITY)
            np.testing.assert_array_equal(images[f"observation.images.{camera}"], expected)
        # committed: the d actions that run while it is computed, steps seen .. start - 1
        assert len(committed) == (0 if j == 0 else delay)
        meanwhile = executed[seen:start]  # (the last chunk may be cut off by the episode's end)
        np.testing.assert_array_equal(committed[: len(meanwhile)], meanwhile)
        ran = executed[start : start + k]
        np.testing.assert_array_equal(ran, actions[: len(ran)].astype(np.float32))
    moving = [not np.array_equal(ticks[s - delay].state, ticks[s].state) for s in range(k, 40, k)]
    assert all(moving)  # a fresh observation would have shown another state


def test_with_an_adapter_the_policy_runs_on_its_predictions(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--adapter``: the rollouts run the futurertc mode (DAgger data for the adapter's next
    round): each chunk is conditioned on the adapter's rolled-forward state, not the stale one."""
    from frtc_data.sim.rollout import EpisodeSeeds
    from frtc_train.simeval import recording as policy_rollouts
    from frtc_train.simeval.recording import PolicyDriver

    monkeypatch.setattr(policy_rollouts, "MAX_SECONDS", 1.0)
    policy, adapter = write_models(tmp_path / "models")
    driver = PolicyDriver(str(policy), execute=4, delays=(3, 3), adapter_dir=str(adapter))
    assert driver.mode == "futurertc" and driver.runtime().adapter is not None
    plans: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    next_chunk = driver.runtime().next_chunk

    def logged(images, state, committed, pending=None, **kw):  # type: ignore[no-untyped-def]
        plan = next_chunk(images, state, committed, pending, **kw)
        plans.append((np.array(state), np.array(committed), plan.state.copy()))
        return plan

    driver.runtime().next_chunk = logged
    seeds = EpisodeSeeds.derive(1, 0)
    with SimEnv(SimConfig(image_size=(32, 32))) as env:
        driver(env, env.reset(seed=seeds.scene), seeds, lambda t_ns, command: None, lambda o: None)
    later = [(s, c, used) for s, c, used in plans if len(c)]
    assert len(later) > 3
    for _, committed, used in later:  # the toy adapter's absolute roll-forward
        np.testing.assert_allclose(used, committed[-1], atol=1e-6)
    assert any(not np.allclose(used, stale, atol=1e-3) for stale, _, used in later)


def test_adapter_options_are_checked_before_recording(tmp_path: Path, capsys) -> None:
    policy, _ = write_models(tmp_path / "models")
    out = tmp_path / "o"
    base = ["record-rollouts", str(policy), "--episodes", "1", "--output", str(out)]
    assert frtc_train([*base, "--adapter", str(tmp_path / "missing")]) == 2
    assert "holds no exported adapter" in capsys.readouterr().err  # as validate and serve say
    assert frtc_train([*base, "--adapter", str(tmp_path), "--env", "metaworld:push-v3"]) == 2
    assert "--adapter runs in the built-in scene only" in capsys.readouterr().err
    assert not out.exists()


def test_scene_only_options_are_refused_with_an_env(tmp_path: Path, capsys) -> None:
    """--format and --workers shape the built-in scene's recordings; with --env they would be
    ignored, so they are refused before anything loads."""
    policy, _ = write_models(tmp_path / "models")
    out = tmp_path / "o"
    base = ["record-rollouts", str(policy), "--episodes", "1", "--output", str(out)]
    for extra in (["--workers", "2"], ["--format", "bag"]):
        assert frtc_train([*base, "--env", "metaworld:push-v3", *extra]) == 2
        assert "apply to the built-in scene's recordings" in capsys.readouterr().err
    assert not out.exists()
