"""`frtc-data replay` on datasets that are not readable LeRobot v3 roots: the same one-line
errors as `cache-latents` (``check_layout``), before replay looks for its sim features."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError
from frtc_data.sim.replay import replay_dataset
from tests.fixtures.dataset_factory import make_lerobot_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("replay-formats") / "ds"
    return make_lerobot_dataset(root, episode_lengths=(5, 4), cameras={"front": (16, 16)})


def _cli_error(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _with_version(dataset: Path, root: Path, version: str) -> Path:
    shutil.copytree(dataset, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    info["codebase_version"] = version
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return root


def test_a_lerobot_v21_dataset_is_named_an_older_format(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    old = _with_version(dataset, tmp_path / "v21", "v2.1")
    err = _cli_error(["replay", str(old)], capsys)
    assert "is in LeRobot format v2.1 (meta/info.json codebase_version)" in err
    assert f"lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=local/v21 --root={old}" in err
    assert "sim.initial_state" not in err  # what replay said before it checked the format
    # the very message cache-latents gives for the same dataset
    cache = _cli_error(["cache-latents", str(old), "--encoder", "pixels", "--output",
                        str(tmp_path / "cache"), "--no-progress"], capsys)  # fmt: skip
    assert err == cache and err.startswith("frtc-data: error: dataset ")


def test_corrupt_info_unfinalised_and_paths_inside_are_refused_as_by_cache_latents(
    dataset: Path, tmp_path: Path
) -> None:
    corrupt = tmp_path / "corrupt"
    shutil.copytree(dataset, corrupt)
    (corrupt / "meta" / "info.json").write_text('{"codebase_version": "v3.0", "fps": ')
    with pytest.raises(FrtcUserError, match=r"meta/info\.json is corrupt"):
        replay_dataset(corrupt)
    unfinalised = tmp_path / "unfinalised"
    shutil.copytree(dataset, unfinalised)
    shutil.rmtree(unfinalised / "meta" / "episodes")
    with pytest.raises(FrtcUserError, match="it was not finalised"):
        replay_dataset(unfinalised)
    inside = re.escape(f"pass the dataset's root folder {dataset}, not a path inside it")
    with pytest.raises(FrtcUserError, match=inside):
        replay_dataset(dataset / "meta")
    # a readable v3 dataset without the sim features still gets replay's own message
    with pytest.raises(FrtcUserError, match=r"no 'sim\.initial_state' feature"):
        replay_dataset(dataset)
