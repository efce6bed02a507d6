"""``frtc-train validate``'s files agree with each other and with the settings they record:
episodes.jsonl in the settings' order whatever ``--workers``, the delay-free count the
markdown names is the one that ran, ``--reuse`` of a file named as a file."""

from __future__ import annotations

import json

import pytest

from frtc_train.cli.main import main
from frtc_train.simeval.report import FULL_EPISODES
from frtc_train.simeval.validation import ValidationSettings, summarize
from tests.fixtures.validation_factory import write_models

FAST = ["--max-seconds", "0.4", "--execute", "4", "--quiet"]


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return write_models(tmp_path_factory.mktemp("models"))


def _validate(*argv: str) -> int:
    return main(["validate", *argv])


def _full_rows(folder) -> list[tuple[str, int, int]]:  # type: ignore[no-untyped-def]
    lines = (folder / "episodes.jsonl").read_text().splitlines()
    return [(r["mode"], r["delay"], r["index"]) for r in map(json.loads, lines)]


@pytest.mark.integration
def test_episodes_jsonl_is_in_the_settings_order_with_any_number_of_workers(models, tmp_path):
    policy, adapter = models
    files = []
    for workers in ("1", "2"):
        out = tmp_path / workers
        args = ["--modes", "stale", "sync", "--delays", "2", "4", "--episodes", "3", "--batch", "1"]
        argv = [str(adapter), "--policy", str(policy), *args, *FAST]
        assert _validate(*argv, "--workers", workers, "--output", str(out)) == 0
        files.append((out / "episodes.jsonl").read_text())
        listed = json.loads((out / "results.json").read_text())["episodes"]
        assert _full_rows(out) == [(e["mode"], e["delay"], e["index"]) for e in listed]
    assert _full_rows(tmp_path / "1") == [
        (m, d, i) for m in ("stale", "sync") for d in (2, 4) for i in range(3)
    ]
    assert files[0] == files[1]  # the same file, byte for byte
    # whatever order the pool hands the rows back in
    results = json.loads((tmp_path / "1" / "results.json").read_text())
    full = [json.loads(line) for line in files[0].splitlines()]
    again = summarize(ValidationSettings(**results["settings"]), full[::-1])
    assert again[FULL_EPISODES] == full


def test_delay_free_with_sync_at_d0_in_the_grid_is_refused(models, tmp_path, capsys):
    policy, adapter = models
    argv = [str(adapter), "--policy", str(policy), "--modes", "sync", "stale", *FAST]
    grid = ["--delays", "0", "2", "--episodes", "1", "--output", str(tmp_path / "out")]
    assert _validate(*argv, *grid, "--delay-free", "3") == 2
    err = capsys.readouterr().err
    assert "--delay-free 3" in err and "already runs the delay-free reference" in err
    assert not (tmp_path / "out" / "results.json").exists()
    # the misalignment analysis' default count steps aside for the grid's sync at d = 0
    assert _validate(*argv, *grid, "--analysis", "misalignment") == 0
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["settings"]["delay_free"] == 0
    sync0 = [r for r in results["rows"] if (r["mode"], r["delay"]) == ("sync", 0)]
    assert [r["episodes"] for r in sync0] == [1]
    assert "delay-free reference" not in (tmp_path / "out" / "results.md").read_text()


def test_reuse_of_a_file_says_it_is_a_file(models, tmp_path, capsys):
    policy, adapter = models
    (tmp_path / "results.json").write_text("{}")
    argv = [str(adapter), "--policy", str(policy), "--modes", "stale", "--delays", "2", *FAST]
    reuse = ["--reuse", str(tmp_path / "results.json"), "--output", str(tmp_path / "out")]
    assert _validate(*argv, "--episodes", "1", *reuse) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "no such folder" not in err
