"""``frtc-train serve --policy CKPT`` without ``--backend`` or a training run: the backend a
LeRobot checkpoint's own config names is served; another LeRobot policy type is refused in one
line saying what frtc runs (as in ``validate``; it used to be read as a demo policy folder)."""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from frtc_train.testing.tiny_vla import build_tiny_smolvla
from tests.fixtures.serving_client import LeRobotClient, robot_features

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(autouse=True)
def root_handlers():
    """Put back the root logger's handlers: LeRobot's server module, imported by serve, adds one
    bound to this test's captured stderr, which a later test's log lines would be written to."""
    saved = list(logging.root.handlers)
    yield
    logging.root.handlers[:] = saved


@pytest.fixture(scope="module")
def smolvla(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny SmolVLA where LeRobot's training writes it: ``<run>/checkpoints/last/...``."""
    run = tmp_path_factory.mktemp("train_run")
    build_tiny_smolvla(
        run / "checkpoints" / "last" / "pretrained_model", cameras=("observation.images.top",)
    )
    return run


VERBS = {
    "serve": ["serve", "--mode", "stale", "--delay", "2", "--port", "0"],
    "validate": [
        "validate",
        "--modes",
        "stale",
        "--delays",
        "2",
        "--episodes",
        "1",
        "--output",
        "o",
    ],
}


@pytest.mark.parametrize("verb", sorted(VERBS))
@pytest.mark.parametrize("policy_type", ["act", "pi0", "diffusion"])
def test_another_lerobot_policy_type_is_refused_naming_what_frtc_runs(
    smolvla: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys,
    policy_type: str,
    verb: str,
) -> None:
    monkeypatch.chdir(tmp_path)  # LeRobot's server module logs into ./logs
    from frtc_train.cli.main import main

    folder = tmp_path / "other"
    shutil.copytree(smolvla / "checkpoints" / "last" / "pretrained_model", folder)
    config = json.loads((folder / "config.json").read_text())
    config["type"] = policy_type
    (folder / "config.json").write_text(json.dumps(config))
    code = main([*VERBS[verb], "--policy", str(folder)])
    err = capsys.readouterr().err
    assert code != 0
    assert f"holds a LeRobot '{policy_type}' policy: frtc runs LeRobot SmolVLA" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.integration
def test_a_smolvla_training_run_is_served_without_backend(smolvla: Path, tmp_path: Path) -> None:
    """``frtc-train serve --policy RUN --mode stale`` serves SmolVLA to LeRobot's client."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [sys.executable, "-m", "frtc_train.cli.main", "serve", "--policy", str(smolvla),
           "--mode", "stale", "--delay", "2", "--port", "0", "--task", "pick"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        assert proc.stdout is not None
        lines = []  # LeRobot prints its own lines while the policy loads
        for _ in range(20):
            lines.append(proc.stdout.readline())
            found = re.search(r"serving smolvla policy .* on 127\.0\.0\.1:(\d+)", lines[-1])
            if found or not lines[-1]:
                break
        assert found, f"no 'serving smolvla policy ... on host:port' line: {lines!r}"
        joints = [f"j{i}.pos" for i in range(6)]
        connection = LeRobotClient(f"127.0.0.1:{found.group(1)}")
        connection.connect(robot_features(joints, {"top": (24, 40)}), actions_per_chunk=5)
        import numpy as np

        raw: dict[str, object] = {j: 0.1 * i for i, j in enumerate(joints)}
        raw["top"] = np.zeros((24, 40, 3), dtype=np.uint8)
        raw["task"] = ""
        connection.send(raw, timestep=7)
        chunk = connection.actions()
        connection.close()
        assert [a.get_timestep() for a in chunk] == list(range(9, 14))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_a_run_with_several_checkpoints_and_no_last_lists_them(
    smolvla: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """A run copied without its ``last`` link: serve says which SmolVLA folders to choose from."""
    monkeypatch.chdir(tmp_path)
    from frtc_train.cli.main import main

    run = tmp_path / "run"
    for step in ("001000", "002000"):
        source = smolvla / "checkpoints" / "last" / "pretrained_model"
        shutil.copytree(source, run / "checkpoints" / step / "pretrained_model")
    code = main(["serve", "--policy", str(run), "--mode", "stale", "--delay", "2", "--port", "0"])
    err = capsys.readouterr().err
    assert code != 0
    assert "holds 2 LeRobot pretrained_model folders" in err and "002000" in err
