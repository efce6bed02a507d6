"""``frtc-train record-rollouts`` with a user's own policy, adapter and delays."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_train.cli.main import main as frtc_train
from frtc_train.policies.demo_policy.model import save_demo_policy
from tests.fixtures.validation_factory import tiny_policy_net, write_models


@pytest.mark.integration
def test_rollouts_default_to_the_policys_frame_size(tmp_path: Path) -> None:
    # a policy trained on 48x64 frames (not the scene's 64x64 default): validate renders its
    # frames, and so must record-rollouts (the policy would see squashed frames, and the
    # recordings would not convert into a dataset like its training data)
    policy = save_demo_policy(tiny_policy_net(frame=[48, 64]), tmp_path / "policy")
    out = tmp_path / "rollouts"
    argv = ["record-rollouts", str(policy), "--episodes", "1", "--output", str(out),
            "--execute", "4", "--delays", "1", "4", "--quiet"]  # fmt: skip
    assert frtc_train(argv) == 0
    assert json.loads((out / "record_sim.json").read_text())["image_size"] == [48, 64]
    # --size still wins
    again = tmp_path / "sized"
    assert frtc_train([*argv[:5], str(again), *argv[6:], "--size", "32", "40"]) == 0
    assert json.loads((again / "record_sim.json").read_text())["image_size"] == [32, 40]


def test_delays_beyond_the_adapters_d_max_are_refused_naming_delays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    policy, adapter = write_models(tmp_path / "models", d_max=4)
    out = tmp_path / "o"
    argv = ["record-rollouts", str(policy), "--adapter", str(adapter), "--episodes", "1",
            "--output", str(out), "--execute", "8", "--delays", "1", "6"]  # fmt: skip
    assert frtc_train(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--delays 1 6: the --adapter was trained for delays up to its d_max = 4" in err, err
    assert len(err.splitlines()) == 1 and not out.exists()


def test_a_policy_of_other_cameras_is_refused_as_validate_refuses_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # trained on a dataset whose camera the scene does not render (scene, wrist)
    policy = save_demo_policy(
        tiny_policy_net(cameras=["observation.images.top"]), tmp_path / "policy"
    )
    out = tmp_path / "o"
    argv = ["record-rollouts", str(policy), "--episodes", "1", "--output", str(out)]
    assert frtc_train(argv) == 2
    err = capsys.readouterr().err.strip()
    fit = "the policy (cameras observation.images.top; state 4, action 4) does not fit the "
    assert fit + "MuJoCo scene (cameras scene, wrist; 4 joints)" in err, err
    assert len(err.splitlines()) == 1 and not out.exists()
