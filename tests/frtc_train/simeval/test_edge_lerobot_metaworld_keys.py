"""LeRobot's MetaWorld key ``observation.image`` (corner2); the instruction evaluate-policy sends.

LeRobot's MetaWorld datasets and the checkpoints fine-tuned on them read corner2 as
``observation.image`` (``lerobot.envs.utils.preprocess_observation``: an env's one ``pixels``
array); frtc's verbs map that key to corner2 (``frtc_data.envs.keys``), and the datasets they
write carry the key the policy read. Tiny random LeRobot checkpoints
(``frtc_train.testing.tiny_vla``), episodes cut to a few steps. The MetaWorld tests need
``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.integration
ENV = "metaworld:push-v3"
LEROBOT = "observation.image"
FRAMES = (3, 24, 40)  # (C, H, W) of the tiny checkpoints' training frames
SHORT = ["--execute", "4", "--max-seconds", "0.05", "--quiet"]  # one chunk of 4 steps (80 Hz)
SCENE_TASK = "push the red puck onto the green disc"  # the built-in scene presets' task


def _main(argv: list[str]) -> int:
    from frtc_train.cli.main import main

    return main(argv)


def _env_task() -> str:
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    return str(TASK_DESCRIPTIONS["push-v3"])


@pytest.fixture(scope="module")
def vlas(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same random pi0.5 (seed 0) keyed three ways, and a SmolVLA on LeRobot's key."""
    pytest.importorskip("metaworld")
    from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla

    root = tmp_path_factory.mktemp("vla-keys")
    keys = {"lerobot": LEROBOT, "corner2": "observation.images.corner2"}
    keys["corner3"] = "observation.images.corner3"
    dims = {"image_shape": FRAMES, "state_dim": 4, "action_dim": 4}
    folders = {name: build_tiny_pi05(root / name, cameras=[k], **dims) for name, k in keys.items()}
    folders["smolvla"] = build_tiny_smolvla(root / "smolvla", cameras=[LEROBOT], **dims)
    return folders


def _validate(folder: Path, backend: str, out: Path, *extra: str) -> dict[str, Any]:
    argv = ["validate", "--policy", str(folder), "--backend", backend, "--env", ENV]
    argv += ["--modes", "sync", "--delays", "2", "--episodes", "1", *SHORT, *extra]
    assert _main([*argv, "--output", str(out)]) == 0
    results: dict[str, Any] = json.loads((out / "results.json").read_text())
    return results


def _kinematics(out: Path) -> dict[str, Any]:
    """The sync episode's sums over its executed actions (validate's episodes.jsonl)."""
    row: dict[str, Any] = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    kinematics: dict[str, Any] = row["kinematics"]
    return kinematics


@pytest.mark.parametrize("backend", ["smolvla", "pi05"])
def test_a_checkpoint_on_lerobots_key_validates_in_metaworld(
    vlas: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    folder = vlas["smolvla" if backend == "smolvla" else "lerobot"]
    results = _validate(folder, backend, tmp_path / "out")
    assert [(r["mode"], r["delay"]) for r in results["rows"]] == [("sync", 2)]
    assert [e["steps"] for e in results["episodes"]] == [4]


def test_lerobots_key_reads_corner2(vlas: dict[str, Path], tmp_path: Path) -> None:
    """Deterministic chunks (noise scale 0) of one network: keyed observation.image it acts
    exactly as keyed observation.images.corner2, and otherwise on corner3's picture."""
    actions = {}
    for name in ("lerobot", "corner2", "corner3"):
        _validate(vlas[name], "pi05", tmp_path / name, "--noise-scale", "0")
        actions[name] = _kinematics(tmp_path / name)
    assert actions["lerobot"] == actions["corner2"]
    assert actions["lerobot"] != actions["corner3"]


def test_evaluate_policy_in_metaworld_on_lerobots_key(
    vlas: dict[str, Path], tmp_path: Path
) -> None:
    """The summary names the instruction sent: the env's own, or ``--task``."""
    report = tmp_path / "eval.json"
    argv = ["evaluate-policy", str(vlas["lerobot"]), "--backend", "pi05", "--env", ENV]
    argv += ["--episodes", "1", *SHORT, "--report", str(report)]
    assert _main(argv) == 0
    evaluated = json.loads(report.read_text())
    assert [e["steps"] for e in evaluated["episodes"]] == [4]
    assert (evaluated["summary"]["env"], evaluated["summary"]["task"]) == (ENV, _env_task())
    assert _main([*argv, "--task", "push it"]) == 0
    assert json.loads(report.read_text())["summary"]["task"] == "push it"


def test_record_rollouts_writes_the_key_the_policy_read(
    vlas: dict[str, Path], tmp_path: Path
) -> None:
    """The rollouts' camera is ``observation.image``, so a cache of them fits the policy."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "rollouts"
    argv = ["record-rollouts", str(vlas["lerobot"]), "--backend", "pi05", "--env", ENV]
    argv += ["--episodes", "1", "--execute", "4", "--delays", "1", "4", "--max-seconds", "0.05"]
    assert _main([*argv, "--size", "32", "32", "--output", str(out)]) == 0
    ds = LeRobotDataset("frtc/rollouts", root=out)
    assert ds.meta.video_keys == [LEROBOT]
    assert ds.meta.features[LEROBOT]["shape"] == (32, 32, 3)
    assert tuple(ds[0][LEROBOT].shape) == (3, 32, 32)
    assert ds.num_frames == 4
    assert ds[0]["task"] == _env_task()


@pytest.mark.slow
def test_record_env_writes_lerobots_key(tmp_path: Path) -> None:
    """``--lerobot-keys``: the expert dataset names corner2 as LeRobot's datasets do."""
    pytest.importorskip("metaworld")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "expert"
    argv = ["record-env", "--env", ENV, "--episodes", "1", "--size", "32", "32"]
    from frtc_data.cli.main import main

    assert main([*argv, "--lerobot-keys", "--output", str(out), "--quiet"]) == 0
    ds = LeRobotDataset("frtc/expert", root=out)
    assert ds.meta.video_keys == [LEROBOT]
    assert ds.meta.features["observation.state"]["shape"] == (4,)
    assert tuple(ds[0][LEROBOT].shape) == (3, 32, 32)


def test_record_env_refuses_lerobots_key_without_corner2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("metaworld")
    from frtc_data.cli.main import main

    argv = ["record-env", "--env", ENV, "--episodes", "1", "--cameras", "corner3"]
    assert main([*argv, "--lerobot-keys", "--output", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--lerobot-keys writes corner2 as observation.image" in error, error
    assert not (tmp_path / "out").exists()


# ---- evaluate-policy's instruction in the built-in scene ---------------------------------


@pytest.fixture(scope="module")
def scene_pi05(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny pi0.5 on the built-in scene's camera and four joints."""
    from frtc_train.testing.tiny_vla import build_tiny_pi05

    root = tmp_path_factory.mktemp("vla-scene")
    return build_tiny_pi05(
        root / "pi05", cameras=["observation.images.scene"], image_shape=FRAMES, state_dim=4,
        action_dim=4,
    )  # fmt: skip


SCENE_ARGS = ["--backend", "pi05", "--episodes", "1", "--execute", "4", "--max-seconds", "0.1"]


def test_evaluate_policy_sends_the_scenes_task(scene_pi05: Path, tmp_path: Path) -> None:
    """As validate: the scene preset's task by default, ``--task`` otherwise."""
    report = tmp_path / "eval.json"
    argv = ["evaluate-policy", str(scene_pi05), *SCENE_ARGS, "--quiet", "--report", str(report)]
    assert _main(argv) == 0
    summary = json.loads(report.read_text())["summary"]
    assert summary["task"] == SCENE_TASK
    assert _main([*argv, "--task", ""]) == 0
    assert json.loads(report.read_text())["summary"]["task"] == ""


def test_evaluate_policys_task_changes_the_actions(scene_pi05: Path) -> None:
    """The episodes evaluate-policy runs: the default executes the preset task's actions, an
    empty instruction other ones (its flow noise is seeded per episode, so only the task
    differs)."""
    from frtc_train.cli import evaluate_policy
    from frtc_train.policies.base import build_policy
    from frtc_train.simeval.report import FULL_EPISODES
    from frtc_train.simeval.validation import run_validation

    policy = build_policy("pi05", str(scene_pi05))
    parser = argparse.ArgumentParser()
    evaluate_policy.add_arguments(parser)
    actions = {}
    runs = {"default": [], "preset": ["--task", SCENE_TASK], "empty": ["--task", ""]}
    for name, extra in runs.items():
        args = parser.parse_args([str(scene_pi05), *SCENE_ARGS, *extra])
        settings = evaluate_policy.validation_settings(args, policy)
        assert settings.task == ("" if name == "empty" else SCENE_TASK)
        (row,) = run_validation(settings, models=(policy, {}))[FULL_EPISODES]
        assert row["steps"] == 3
        actions[name] = row["kinematics"]
    assert actions["default"] == actions["preset"]
    assert actions["default"] != actions["empty"]
