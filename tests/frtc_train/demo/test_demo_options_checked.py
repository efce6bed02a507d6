"""The demo's options as a new user passes them: overrides, devices, --env, --plan into a pipe.

Each is refused (or honoured) before any stage runs: nothing here records or trains.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from frtc_train.demo.cli import main as demo_main
from frtc_train.demo.metaworld import QUICK as METAWORLD_QUICK
from frtc_train.demo.metaworld import build_metaworld_stages
from frtc_train.demo.reuse import plan
from frtc_train.demo.sizes import QUICK
from frtc_train.demo.stages import build_stages
from tests.fixtures.demo_factory import finished_demo

ROOT = Path(__file__).resolve().parents[3]


def _error(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err  # one line, no traceback
    return err


@pytest.mark.parametrize(
    ("option", "override", "named"),
    [
        ("--policy-set", "train.stepz=3", "did you mean 'train.steps'"),
        ("--policy-set", "train.steps=abc", "'train.steps' must be int"),
        ("--adapter-set", "loss.polcy=0", "'loss.polcy'"),
        ("--adapter-set", "steps", "is not key=value"),
    ],
)
def test_a_mistyped_override_is_refused_before_any_stage_runs(
    option: str, override: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # it was accepted by --plan and refused only by the training stage, after recording and
    # converting the dataset (400 episodes at the full size)
    root = tmp_path / "demo"
    assert demo_main(["--quick", "--output", str(root), "--plan", option, override]) == 2
    assert named in _error(capsys)
    assert demo_main(["--quick", "--output", str(root), option, override]) == 2
    err = _error(capsys)
    assert err.startswith(f"python -m frtc_train.demo: error: {option}: ") and named in err
    assert not root.exists()  # nothing recorded, no demo folder


@pytest.mark.parametrize(
    ("option", "override"),
    [
        ("--policy-set", "output_dir=/tmp/elsewhere"),
        ("--policy-set", "data.dataset=/data/other"),
        ("--adapter-set", "policy.checkpoint=/models/other"),
        ("--adapter-set", "device=cpu"),
    ],
)
def test_an_override_of_a_key_the_demo_sets_is_refused(
    option: str, override: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # output_dir=... trained into another folder, then the stage failed ("did not write
    # policy/model/config.json"); data.dataset=... trained on other data than the demo chains
    argv = ["--quick", "--output", str(tmp_path / "demo"), "--plan", option, override]
    assert demo_main(argv) == 2
    err = _error(capsys)
    assert f"{option} {override}: the demo sets {override.split('=')[0]} itself" in err


def test_the_env_demo_applies_the_overrides(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # --env ignored --policy-set and --adapter-set without a word
    argv = ["--env", "metaworld:push-v3", "--quick", "--output", str(tmp_path / "mw"), "--plan"]
    assert demo_main([*argv, "--policy-set", "train.stepz=3"]) == 2
    err = _error(capsys)
    assert "--policy-set: " in err and "unknown key 'train.stepz'" in err
    stages = build_metaworld_stages(
        METAWORLD_QUICK, tmp_path / "mw", "metaworld:push-v3",
        policy_set=["train.steps=7"], adapter_set=["train.steps=3"],
    )  # fmt: skip
    by_name = {s.name: s for s in stages}
    assert by_name["policy"].command.split()[-1] == "train.steps=7"  # after the size's
    for name in ("adapter", "ablation"):
        words = by_name[name].command.split()
        assert words.index("train.steps=3") > words.index("train.steps=20")


def test_plan_refuses_a_rerun_stage_the_env_demo_lacks(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # --plan listed the stages (exit 0) where the run itself refuses --rerun gap
    argv = ["--env", "metaworld:push-v3", "--quick", "--output", str(tmp_path / "mw"), "--plan"]
    assert demo_main([*argv, "--rerun", "gap"]) == 2
    assert "unknown stage 'gap' in --rerun" in _error(capsys)


def test_a_bad_device_is_refused_before_any_stage_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # it was refused by the policy stage, after recording and conversion
    root = tmp_path / "demo"
    assert demo_main(["--quick", "--output", str(root), "--device", "gpu"]) == 2
    assert "device 'gpu' is not a torch device" in _error(capsys)
    assert not root.exists()


def test_naming_the_device_auto_picks_reuses_a_default_run(tmp_path: Path) -> None:
    # `--device cpu` after `make demo` (device auto) on a CPU-only machine trained the policy,
    # the cache and both adapters again, for the same device
    finished_demo(tmp_path)  # --device auto
    same = "cuda:0" if torch.cuda.is_available() else "cpu"
    assert {d.action for d in plan(build_stages(QUICK, tmp_path, device=same), tmp_path)} == {
        "reuse"
    }
    if torch.cuda.is_available():  # another device than auto's is another result
        other = {d.stage: d.action for d in plan(build_stages(QUICK, tmp_path, "cpu"), tmp_path)}
        assert other["policy"] == "run" and other["record"] == "reuse"


def test_plan_into_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    # `python -m frtc_train.demo --plan | head -1` ended with a BrokenPipeError traceback
    read, write = os.pipe()
    os.close(read)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "frtc_train.demo", "--quick", "--plan", "--output",
             str(tmp_path / "demo")],
            stdout=write, stderr=subprocess.PIPE, text=True, cwd=ROOT, timeout=120,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip
    finally:
        os.close(write)
    assert done.returncode == 141, done.stderr
    assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr
