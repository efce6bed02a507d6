"""``frtc-data inspect`` given a LeRobot dataset (v3.0, or v2.1 still to convert) or a latent
cache instead of a recording: one line saying what the folder is and which verb reads it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_data.cli.main import main
from tests.fixtures.dataset_factory import make_lerobot_dataset
from tests.fixtures.latent_cache_factory import write_latent_cache


def _error(path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()  # what building the inputs printed
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


@pytest.mark.integration
def test_a_dataset_is_named_with_its_size_and_tasks_and_the_verb_to_use(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(3, 2), tasks=["pick", "place"])
    err = _error(root, capsys)
    assert (
        f"{root} is a LeRobot dataset v3.0 (2 episodes, 5 frames, 10 fps, 2 tasks), not a " in err
    )
    assert "rosbag2 folder" not in err and "metadata.yaml" not in err
    assert err.endswith(
        f"cache it with 'frtc-data cache-latents {root} --encoder NAME --output CACHE'"
    )
    info = root / "meta" / "info.json"
    info.write_text(json.dumps({**json.loads(info.read_text()), "codebase_version": "v2.1"}))
    err = _error(root, capsys)
    assert "is a LeRobot dataset v2.1 (2 episodes" in err
    assert "'python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=local/ds" in err


def test_a_latent_cache_points_at_cache_info(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_latent_cache(tmp_path / "cache", [3])
    expected = (
        f"{root} is a latent cache, not a recording: describe it with 'frtc-data cache-info {root}'"
    )
    assert _error(root, capsys).endswith(expected)
    assert main(["inspect", str(tmp_path)]) == 2  # a plain folder: still the rosbag2 message
    assert "is not a rosbag2 folder" in capsys.readouterr().err


@pytest.mark.integration
def test_convert_given_a_dataset_or_a_cache_says_what_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``frtc-data convert OUTPUT_OF_AN_EARLIER_CONVERT``: it said only that the folder has no
    metadata.yaml, as if a rosbag2 recording were damaged."""
    dataset = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(3,))
    cache = write_latent_cache(tmp_path / "cache", [3])
    expected = {
        dataset: f"it is a LeRobot dataset (meta/info.json), the output of a conversion: cache "
        f"it with 'frtc-data cache-latents {dataset} --encoder NAME --output CACHE'",
        cache: f"it is a latent cache (describe it with 'frtc-data cache-info {cache}')",
    }
    for folder, hint in expected.items():
        capsys.readouterr()
        argv = ["convert", str(folder), "--preset", "frtc-sim", "--output", str(tmp_path / "o")]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.endswith(hint), err
    assert not (tmp_path / "o").exists()
