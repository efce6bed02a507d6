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


def _copy(earlier: Path, folder: Path) -> Path:
    import shutil

    shutil.copytree(earlier, folder)
    return folder


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("results.json", "{broken", "results.json is not readable JSON"),
        (EPISODES_FILE, "{broken\n", "line 13 of episodes.jsonl is not JSON"),
        (EPISODES_FILE, '{"mode": "sync"}\n', "line 13 of episodes.jsonl lacks 'delay'"),
    ],
)
def test_an_unreadable_earlier_run_is_refused_naming_the_file(
    models, earlier, tmp_path, name, text, message
):
    folder = _copy(earlier, tmp_path / "corrupt")
    path = folder / name
    path.write_text(text if name == "results.json" else path.read_text() + text)
    with pytest.raises(FrtcUserError, match=message):
        run_validation(_settings(models, ["sync"]), reuse=folder)


def test_episodes_of_another_run_or_no_reuse_key_take_nothing_over(models, earlier, tmp_path):
    settings = _settings(models, ["sync", "oracle"])
    mixed = _copy(earlier, tmp_path / "mixed")  # episodes.jsonl of another run
    rows = [json.loads(line) for line in (mixed / EPISODES_FILE).read_text().splitlines()]
    rows[0]["success"], rows[0]["success_step"] = not rows[0]["success"], 5
    (mixed / EPISODES_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows))
    reused = run_validation(settings, reuse=mixed)["reused"]
    assert reused["episodes"] == 0
    assert reused["refused"] == "its episodes.jsonl is not the episodes its results.json lists"
    keyless = _copy(earlier, tmp_path / "keyless")  # e.g. another command's results.json
    (keyless / "results.json").write_text(json.dumps({"settings": {}}))
    reused = run_validation(settings, reuse=keyless)["reused"]
    assert reused["episodes"] == 0 and "has no reuse key" in reused["refused"]


def test_two_earlier_modes_of_one_signature_do_not_hide_its_last_group(models, tmp_path):
    """stale and the stale pair with A[0:K] execute alike: the earlier run's 3 episodes of
    each are one set of 3 (groups [0, 1] and [2]), so all 3 are taken over."""
    first = tmp_path / "both"
    _run(_settings(models, ["stale", "stale_obs/stale_state/A[0:K]"]), first)
    results = run_validation(_settings(models, ["stale"]), reuse=first)
    assert results["reused"]["episodes"] == 3


def test_a_run_made_with_other_library_versions_takes_nothing_over(models, earlier, tmp_path):
    """Another MuJoCo or torch steps or rounds differently: its episodes need not repeat."""
    folder = _copy(earlier, tmp_path / "old_torch")
    results = json.loads((folder / "results.json").read_text())
    results["reuse_key"]["libraries"]["torch"] = "1.0.0"
    (folder / "results.json").write_text(json.dumps(results))
    reused = run_validation(_settings(models, ["sync"]), reuse=folder)["reused"]
    assert reused["episodes"] == 0 and reused["refused"] == "its libraries differs from this run's"
