"""A demo policy trained at another control rate than the scene runs is refused by
``evaluate-policy`` and ``validate`` (each chunk step would last another time: a policy trained
on ``record-sim --fps 50`` data ran 30 steps a second, silently)."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.cli.main import main as frtc_train
from frtc_train.policies.demo_policy.model import save_demo_policy
from tests.fixtures.validation_factory import tiny_policy_net


def _policy(folder: Path, fps: float | None) -> Path:
    net = tiny_policy_net(8)
    net.config.fps = fps
    return save_demo_policy(net, folder)


VERBS = {
    "evaluate-policy": lambda p: ["evaluate-policy", str(p)],
    "validate": lambda p: ["validate", "--policy", str(p), "--modes", "sync", "--delays", "2"],
}


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_a_policy_trained_at_another_rate_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], verb: str
) -> None:
    policy = _policy(tmp_path / "p50", 50.0)
    argv = [*VERBS[verb](policy), "--episodes", "1", "--max-seconds", "0.2", "--execute", "4"]
    out = ["--output", str(tmp_path / "out")] if verb == "validate" else []
    assert frtc_train([*argv, *out, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trained on data at 50 fps" in err[0] and "runs at 30 fps" in err[0]


def test_a_policy_at_the_scenes_rate_or_of_no_recorded_rate_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for fps in (30.0, None):
        policy = _policy(tmp_path / f"p{fps}", fps)
        argv = ["evaluate-policy", str(policy), "--episodes", "1", "--max-seconds", "0.2"]
        assert frtc_train([*argv, "--execute", "4", "--quiet"]) == 0
