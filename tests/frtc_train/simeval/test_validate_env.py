"""``--env metaworld:TASK``: every mode, the oracle's look-ahead and the CLIs in MetaWorld.

Tiny untrained models (tests/fixtures/validation_factory.py) on MetaWorld's ``corner2``
camera; episodes are cut to a few steps with ``max_seconds``. Needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter
from frtc_train.policies.base import build_policy
from frtc_train.policies.demo_policy.model import save_demo_policy
from frtc_train.simeval.envs import NamedEnvironment
from frtc_train.simeval.modes import DEFAULT_MODES, gap_modes
from frtc_train.simeval.oracle import Oracle
from frtc_train.simeval.validation import ValidationSettings, run_validation
from tests.fixtures.validation_factory import DIM, FRAME, GRID, tiny_policy_net

pytestmark = pytest.mark.integration
ENV = "metaworld:push-v3"
CAMERA = "observation.images.corner2"


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    pytest.importorskip("metaworld")
    root = tmp_path_factory.mktemp("mw-models")
    policy_dir = save_demo_policy(tiny_policy_net(8, cameras=[CAMERA]), root / "policy")
    config = AdapterConfig(
        cameras=[CameraLayout(key=CAMERA, grid=GRID, dim=DIM)], state_dim=4, action_dim=4,
        d_max=4, rollforward={"mode": "delta", "state_dims": [0, 1, 2], "action_dims": [0, 1, 2]},
        hidden=16, motion_dim=16, motion_layers=1, motion_heads=2, synth_dim=8, fuse_blocks=1,
        scm_hidden=16, scm_layers=2,
    )  # fmt: skip
    adapter_dir = FutureRTCAdapter(config).save_pretrained(root / "adapter" / "model")
    return policy_dir, adapter_dir


def _settings(models: tuple[Path, Path], **kwargs: object) -> ValidationSettings:
    base: dict[str, object] = {
        "policy_backend": "demo", "policy_dir": str(models[0]), "adapter_dir": str(models[1]),
        "modes": list(DEFAULT_MODES), "delays": [2], "episodes": 1, "execute": 4,
        "max_seconds": 0.1, "image_size": list(FRAME), "jpeg_quality": None, "env": ENV,
    }  # fmt: skip
    return ValidationSettings(**{**base, **kwargs})  # type: ignore[arg-type]


def test_every_mode_runs_in_metaworld(models: tuple[Path, Path]) -> None:
    results = run_validation(_settings(models))
    assert results["fps"] == 80
    assert [r["mode"] for r in results["rows"]] == list(DEFAULT_MODES)
    for row in results["episodes"]:
        assert row["steps"] == 8  # max_seconds 0.1 at 80 fps (under the 400-step limit)
        assert np.isfinite(row["final_distance"]) and row["final_distance"] > 0
    by_mode = {r["mode"]: r for r in results["rows"]}
    assert by_mode["futurertc"]["latent_error"] is not None  # measured against the oracle
    assert by_mode["sync"]["mean_stall_steps"] > 0


def test_the_gap_analysis_runs_in_metaworld(models: tuple[Path, Path]) -> None:
    """One camera: the true state, the true latent and the matched noise, revealed by
    MetaWorld's own look-ahead."""
    modes = ["futurertc", *gap_modes([CAMERA]), "oracle"]
    results = run_validation(_settings(models, modes=modes))
    by_mode = {r["mode"]: r for r in results["rows"]}
    assert list(by_mode) == [
        "futurertc", "futurertc/true_state", "futurertc/true_obs", "futurertc/matched_noise",
        "oracle",
    ]  # fmt: skip
    assert by_mode["futurertc/true_obs"]["latent_error"] == pytest.approx(0.0, abs=1e-9)
    assert by_mode["futurertc/true_state"]["state_error"] == pytest.approx(0.0, abs=1e-6)
    # each chunk's noise has that chunk's adapter error (the episodes may drift apart a little)
    noisy, plain = by_mode["futurertc/matched_noise"], by_mode["futurertc"]
    assert noisy["latent_error"] == pytest.approx(plain["latent_error"], rel=0.2)


def test_oracle_sees_the_execution_time_frame() -> None:
    pytest.importorskip("metaworld")
    from frtc_data.envs import make_env

    with make_env(ENV, image_size=(24, 24), render=False) as env:
        env.reset(seed=7)
        committed = np.array([[1.0, 0.0, -0.5, -1.0], [0.5, 0.5, 0.0, 1.0], [0.0, -1.0, 0.2, 1.0]])
        oracle = Oracle(NamedEnvironment(env))
        frames, state = oracle.future(NamedEnvironment(env), committed)
        assert env.observe().step == 0  # the look-ahead left the env where it was
        for action in committed:
            env.step(action)
        np.testing.assert_array_equal(state, env.state())
        np.testing.assert_array_equal(frames["corner2"], env.render()["corner2"])
        oracle.close()


def test_a_scene_policy_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("metaworld")
    scene_policy = save_demo_policy(tiny_policy_net(8), tmp_path / "policy")  # scene + wrist
    settings = _settings((scene_policy, Path()), adapter_dir=None, modes=["sync"])
    with pytest.raises(FrtcUserError, match="unknown MetaWorld camera 'scene'"):
        run_validation(settings, models=(build_policy("demo", scene_policy), {}))


def test_cli_validate_and_evaluate_policy(models: tuple[Path, Path], tmp_path: Path) -> None:
    from frtc_train.cli.main import main

    policy_dir, adapter_dir = models
    out = tmp_path / "validation"
    argv = ["validate", str(adapter_dir), "--policy", str(policy_dir), "--env", ENV]
    argv += ["--modes", "sync", "futurertc", "oracle", "--delays", "2", "--episodes", "1"]
    argv += ["--execute", "4", "--max-seconds", "0.05", "--output", str(out), "--quiet"]
    assert main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["env"] == ENV
    assert "# Asynchronous execution in metaworld:push-v3" in (out / "results.md").read_text()
    report = tmp_path / "eval.json"
    argv = ["evaluate-policy", str(policy_dir), "--env", ENV, "--episodes", "2"]
    argv += ["--execute", "4", "--max-seconds", "0.05", "--report", str(report), "--quiet"]
    assert main(argv) == 0
    evaluated = json.loads(report.read_text())
    assert evaluated["summary"]["env"] == ENV
    assert [e["steps"] for e in evaluated["episodes"]] == [4, 4]
    assert main([*argv[:3], "gym:nope", *argv[4:]]) == 2


def test_cli_record_rollouts_in_metaworld(models: tuple[Path, Path], tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frtc_data.envs import make_env
    from frtc_train.cli.main import main
    from frtc_train.simeval.sync_eval import evaluation_scene

    out = tmp_path / "rollouts"
    argv = ["record-rollouts", str(models[0]), "--env", ENV, "--episodes", "2", "--seed", "5"]
    argv += [
        "--execute",
        "4",
        "--delays",
        "1",
        "4",
        "--max-seconds",
        "0.05",
        "--size",
        *map(str, FRAME),
    ]
    assert main([*argv, "--output", str(out)]) == 0
    ds = LeRobotDataset("frtc/rollouts", root=out)
    assert (ds.num_episodes, ds.num_frames, ds.fps) == (2, 8, 80)
    assert ds.meta.features["observation.images.corner2"]["shape"] == (*FRAME, 3)
    with make_env(ENV, render=False) as env:
        first = env.reset(seed=evaluation_scene(5, 0)).state
    np.testing.assert_allclose(ds[0]["observation.state"].numpy(), first, atol=1e-6)


@pytest.mark.parametrize(
    ("env", "seed", "message"),
    [("metaworld:psh-v3", 1, "did you mean push-v3"), (ENV, -1, "non-negative integer, got -1")],
)
def test_record_rollouts_refuses_a_bad_env_or_seed_before_loading(
    tmp_path: Path, env: str, seed: int, message: str
) -> None:
    """No policy at POLICY: the env name and the seed are checked first (a misspelt task used
    to cost the policy's load, a negative seed crashed in numpy after it)."""
    from frtc_train.simeval.env_rollouts import record_env_rollouts

    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError, match=message):
        record_env_rollouts(tmp_path / "no-policy", tmp_path / "out", 1, env=env, seed=seed)
    assert not (tmp_path / "out").exists()
