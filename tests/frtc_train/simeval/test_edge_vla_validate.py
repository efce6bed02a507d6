"""``frtc-train validate --backend smolvla|pi05 --env metaworld:push-v3``: a user's VLA path.

Tiny random LeRobot checkpoints (``frtc_train.testing.tiny_vla``) reading MetaWorld's ``corner2``
camera with MetaWorld's 4-D state and action, an untrained adapter of their latent layout
(4 x 4 grid, D = 32), episodes cut to a few steps. Needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from frtc_train.adapter import FutureRTCAdapter
from tests.fixtures.validation_factory import tiny_metaworld_adapter_config

pytestmark = pytest.mark.integration
ENV = "metaworld:push-v3"
CAMERA = "observation.images.corner2"
FRAMES = (3, 24, 40)  # (C, H, W) of the tiny checkpoints' training frames
BACKENDS = ("smolvla", "pi05")
SHORT = ["--delays", "2", "--episodes", "1", "--execute", "4", "--max-seconds", "0.05", "--quiet"]


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Both tiny VLAs on MetaWorld's camera and dims, and an adapter for their latents."""
    pytest.importorskip("metaworld")
    from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla

    root = tmp_path_factory.mktemp("vla-mw")
    mw = {"cameras": [CAMERA], "image_shape": FRAMES, "state_dim": 4, "action_dim": 4}
    config = tiny_metaworld_adapter_config(CAMERA)
    return {
        "smolvla": build_tiny_smolvla(root / "smolvla", **mw),
        "pi05": build_tiny_pi05(root / "pi05", **mw),
        "adapter": FutureRTCAdapter(config).save_pretrained(root / "adapter" / "model"),
        "root": root,
    }


def _validate(argv: list[str], out: Path) -> dict[str, Any]:
    from frtc_train.cli.main import main

    assert main(["validate", *argv, "--env", ENV, *SHORT, "--output", str(out)]) == 0
    results: dict[str, Any] = json.loads((out / "results.json").read_text())
    return results


def _env_task() -> str:
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    return str(TASK_DESCRIPTIONS["push-v3"])


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_vla_and_its_adapter_validate_in_metaworld(
    folders: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    """Every adapter mode runs; the camera renders at the checkpoint's training frame size and
    the instruction defaults to the env's own (what record-env writes and lerobot-eval sends)."""
    policy = ["--policy", str(folders[backend]), "--backend", backend]
    modes = ["sync", "vlash", "scm", "futurertc", "oracle"]
    results = _validate([str(folders["adapter"]), *policy, "--modes", *modes], tmp_path / "out")
    assert [r["mode"] for r in results["rows"]] == modes
    assert [(e["mode"], e["steps"]) for e in results["episodes"]] == [(m, 4) for m in modes]
    assert results["settings"]["policy_backend"] == backend
    assert results["settings"]["image_size"] == list(FRAMES[1:])  # not a fixed 96 x 96
    assert results["settings"]["task"] == _env_task()
    by_mode = {r["mode"]: r for r in results["rows"]}
    assert by_mode["futurertc"]["latent_error"] is not None  # scored against the oracle's frame


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_misalignment_analysis_of_a_vla_without_an_adapter(
    folders: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    from frtc_train.simeval.modes import misalignment_modes

    policy = ["--policy", str(folders[backend]), "--backend", backend]
    results = _validate([*policy, "--analysis", "misalignment"], tmp_path / "out")
    rows = [(r["mode"], r["delay"]) for r in results["rows"]]
    assert rows == [("sync", 0)] + [(m, 2) for m in misalignment_modes()]
    assert results["settings"]["adapter_dir"] is None
    assert len(results["episodes"]) == 1 + len(misalignment_modes())


def _actions(out: Path) -> dict[str, Any]:
    """The sync episode's kinematics (sums over its executed actions) from episodes.jsonl."""
    row: dict[str, Any] = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert row["mode"] == "sync"
    kinematics: dict[str, Any] = row["kinematics"]
    return kinematics


def test_the_instruction_reaches_the_vla(folders: dict[str, Path], tmp_path: Path) -> None:
    """Deterministic chunks (noise scale 0): the executed actions follow ``--task``, and without
    it they are those of the env's own instruction, not of an empty one."""
    base = ["--policy", str(folders["pi05"]), "--backend", "pi05", "--modes", "sync"]
    base += ["--noise-scale", "0"]
    runs = {"default": [], "env": ["--task", _env_task()], "empty": ["--task", ""]}
    actions = {}
    for name, extra in runs.items():
        results = _validate([*base, *extra], tmp_path / name)
        assert results["settings"]["task"] == (_env_task() if name != "empty" else "")
        actions[name] = _actions(tmp_path / name)
    assert actions["default"] == actions["env"]
    assert actions["default"] != actions["empty"]


def test_a_vla_of_other_dims_is_refused_before_any_episode(
    folders: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from frtc_train.cli.main import main
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    policy = build_tiny_smolvla(tmp_path / "six", cameras=[CAMERA], image_shape=FRAMES)
    out = tmp_path / "out"
    argv = ["validate", "--policy", str(policy), "--backend", "smolvla", "--env", ENV]
    assert main([*argv, "--modes", "sync", *SHORT, "--output", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "state 6, action 5" in error and "state 4, action 4" in error, error
    assert not out.exists()


@pytest.mark.parametrize(("camera", "hint"), [("observation.images.front", "'front'")])
def test_a_vla_camera_the_env_lacks_is_refused_with_the_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], camera: str, hint: str
) -> None:
    """The policy's key, the env's cameras and how keys map to them, in one line (LeRobot's
    ``observation.image`` reads corner2: test_edge_lerobot_metaworld_keys.py)."""
    pytest.importorskip("metaworld")
    from frtc_train.cli.main import main
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    policy = build_tiny_smolvla(
        tmp_path / "cam", cameras=[camera], image_shape=FRAMES, state_dim=4, action_dim=4
    )
    argv = ["validate", "--policy", str(policy), "--backend", "smolvla", "--env", ENV]
    assert main([*argv, "--modes", "sync", *SHORT, "--output", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"the policy reads camera {camera}" in error and hint in error, error
    assert "corner2" in error and "record-env" in error, error


def test_every_verb_in_an_env_sends_its_instruction_by_default() -> None:
    """evaluate-policy and record-rollouts build the same settings as validate: without a task
    they carry the env's own; a given one (even empty) is kept."""
    pytest.importorskip("metaworld")
    from frtc_train.simeval.validation import ValidationSettings

    base: dict[str, Any] = {
        "policy_backend": "pi05", "policy_dir": ".", "adapter_dir": None, "modes": ["sync"],
        "delays": [0], "env": ENV,
    }  # fmt: skip
    assert ValidationSettings(**base).task == _env_task()
    assert ValidationSettings(**base, task="").task == ""
    assert ValidationSettings(**{**base, "env": None}).task is None  # the built-in scene's CLI
