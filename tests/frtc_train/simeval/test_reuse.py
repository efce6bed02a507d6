"""validate --reuse: an earlier run's episodes taken over exactly where they would repeat."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.cli.main import main
from frtc_train.simeval.report import write_outputs
from frtc_train.simeval.reuse import EPISODES_FILE
from frtc_train.simeval.validation import ValidationSettings, run_validation
from tests.fixtures.validation_factory import write_models

MISALIGNMENT = ["sync", "stale_obs/stale_state/A[0:K]", "stale_obs/stale_state/A[d:d+K]",
                "true_obs/true_state/A[0:K]"]  # fmt: skip
VALIDATION = ["sync", "naive_async", "stale", "futurertc", "oracle"]


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return write_models(tmp_path_factory.mktemp("models"))


def _settings(models, modes, **overrides) -> ValidationSettings:
    policy, adapter = models
    base = {"policy_backend": "demo", "policy_dir": str(policy), "adapter_dir": str(adapter)}
    grid = {"modes": modes, "delays": [2], "episodes": 3, "execute": 4, "max_seconds": 0.6}
    return ValidationSettings(**{**base, **grid, "image_size": [32, 32], "batch": 2, **overrides})


def _run(settings: ValidationSettings, folder: Path, reuse: Path | None = None) -> dict:
    results = run_validation(settings, reuse=reuse)
    write_outputs(results, folder)
    return json.loads((folder / "results.json").read_text())


@pytest.fixture(scope="module")
def earlier(models, tmp_path_factory) -> Path:
    """A misalignment-style run: sync and three of the eight pairs, 3 episodes each."""
    folder = tmp_path_factory.mktemp("misalignment")
    _run(_settings(models, MISALIGNMENT), folder)
    return folder


def test_every_validation_writes_its_full_episode_rows(earlier):
    rows = [json.loads(line) for line in (earlier / EPISODES_FILE).read_text().splitlines()]
    assert len(rows) == 4 * 3 and all("kinematics" in r and "profile" in r for r in rows)


def test_reused_episodes_give_the_results_of_running_them(models, earlier, tmp_path):
    """sync, stale, naive_async and oracle come from the earlier run; every row (success,
    kinematics, errors, profiles) equals the same validation run from scratch."""
    settings = _settings(models, VALIDATION)
    fresh = _run(settings, tmp_path / "fresh")
    reused = _run(settings, tmp_path / "reused", reuse=earlier)
    assert reused["reused"] == {"from": str(earlier), "episodes": 4 * 3, "refused": None}
    assert reused["rows"] == fresh["rows"]
    assert reused["episodes"] == fresh["episodes"]
    stale = next(r for r in reused["rows"] if r["mode"] == "stale")
    assert stale["latent_error"] is not None  # scored as stale is, in the earlier run too


def test_a_changed_setting_reuses_nothing_and_says_which(models, earlier, tmp_path):
    results = _run(_settings(models, VALIDATION, seed=99), tmp_path / "other", reuse=earlier)
    assert results["reused"]["episodes"] == 0
    assert "seed" in results["reused"]["refused"]
    assert sum(r["episodes"] for r in results["rows"]) == len(VALIDATION) * 3


def test_only_groups_the_earlier_run_ran_exactly_are_taken_over(models, earlier, tmp_path):
    """With 5 episodes side by side in twos the groups are [0, 1], [2, 3], [4]; the earlier run
    of 3 ran [0, 1] and [2]: only [0, 1] repeats (episode 2 ran in another batch)."""
    results = _run(_settings(models, ["sync", "oracle"], episodes=5), tmp_path / "five",
                   reuse=earlier)  # fmt: skip
    assert results["reused"]["episodes"] == 2 * 2


def test_reuse_of_a_missing_folder_is_refused(models, tmp_path):
    with pytest.raises(FrtcUserError, match="no such folder"):
        run_validation(_settings(models, ["sync"]), reuse=tmp_path / "missing")


def test_the_cli_says_what_it_reused(models, tmp_path, capsys):
    policy, adapter = models
    common = ["--delays", "2", "--episodes", "3", "--execute", "4", "--max-seconds", "0.6",
              "--size", "32", "32", "--batch", "2", "--quiet"]  # fmt: skip
    first = ["validate", "--policy", str(policy), "--analysis", "misalignment", "--modes", "sync",
             "--output", str(tmp_path / "misalignment"), *common]  # fmt: skip
    assert main(first) == 0
    argv = [
        "validate",
        str(adapter),
        "--policy",
        str(policy),
        "--modes",
        "sync",
        "oracle",
        "--reuse",
        str(tmp_path / "misalignment"),
        "--output",
        str(tmp_path / "v"),
        *common,
    ]
    capsys.readouterr()
    assert main(argv) == 0
    assert f"reused 6 episodes from {tmp_path / 'misalignment'}" in capsys.readouterr().out
