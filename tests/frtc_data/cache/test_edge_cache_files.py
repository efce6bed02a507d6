"""Odd cache folders: a damaged manifest or array, a path beside the cache, a writer racing."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from frtc_data.cache import format as cache_format
from frtc_data.cache import info as cache_info
from frtc_data.cache.format import LatentCache, completed_episodes
from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError
from tests.fixtures.latent_cache_factory import write_latent_cache

CAMS = {"a": ((1, 2), 3, "float16"), "b": ((1, 2), 3, "bfloat16")}


def _cli_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("content", "message"),
    [("[]", r"a JSON list, not an object"), (None, r"no field 'encoder'")],
)
def test_a_manifest_that_is_not_one_is_one_line(tmp_path, capsys, content, message) -> None:
    root = write_latent_cache(tmp_path / "c", [4])
    manifest = json.loads((root / "manifest.json").read_text())
    del manifest["encoder"]
    (root / "manifest.json").write_text(json.dumps(manifest) if content is None else content)
    err = _cli_error(["cache-info", str(root)], capsys)
    assert "is not a latent cache manifest (" in err and message.split("'")[0] in err
    with pytest.raises(FrtcUserError, match=message):
        LatentCache(root)


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        (lambda r: (r / "latents" / "b.npy").unlink(), "latents/b.npy is missing"),
        (lambda r: (r / "state.npy").unlink(), "state.npy is missing"),
        (lambda r: (r / "task_index.npy").unlink(), "task_index.npy is missing"),
        (
            lambda r: (r / "latents" / "a.npy").write_bytes(
                (r / "latents" / "a.npy").read_bytes()[:200]
            ),
            "latents/a.npy is unreadable",
        ),
        (
            lambda r: np.save(r / "action.npy", np.zeros((3, 2), np.float32)),
            r"action.npy has shape [3, 2], expected [10, 2]",
        ),
    ],
)
def test_a_missing_or_short_array_is_named(tmp_path, capsys, damage, named) -> None:
    root = write_latent_cache(tmp_path / "c", [5, 5], cameras=CAMS, tasks=["x", "y"])
    damage(root)
    with pytest.raises(FrtcUserError, match="is damaged") as err:
        LatentCache(root)
    assert named in str(err.value) and "delete the folder and build it again" in str(err.value)
    assert main(["cache-info", str(root)]) == 0
    assert f"status     DAMAGED ({named}" in capsys.readouterr().out


def test_paths_beside_a_cache_say_what_to_pass(tmp_path, capsys) -> None:
    root = write_latent_cache(tmp_path / "c", [4])
    err = _cli_error(["cache-info", str(root / "manifest.json")], capsys)
    assert f"pass the cache folder {root}" in err
    creating = tmp_path / "creating"
    (creating / "latents").mkdir(parents=True)  # what cache-latents makes before the manifest
    err = _cli_error(["cache-info", str(creating)], capsys)
    assert "a cache-latents run is creating it or was interrupted" in err


def test_a_run_finalising_while_read_is_seen_complete(tmp_path, monkeypatch) -> None:
    """cache-latents finalises by writing the complete manifest, then removing .progress; a
    reader caught in between must not see every episode missing."""
    root = write_latent_cache(tmp_path / "c", [3, 4])
    done = cache_format.read_manifest(root)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["complete_episodes"] = []
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / ".progress").mkdir()
    for e in (0, 1):
        (root / ".progress" / f"episode-{e:06d}.npz").write_bytes(b"")
    real = cache_format.read_manifest

    def read_then_finalise(path: Path) -> cache_format.CacheManifest:
        seen = real(path)  # the interim manifest ...
        cache_format.write_manifest(root, done)  # ... then the writer finalises
        shutil.rmtree(root / ".progress", ignore_errors=True)
        return seen

    monkeypatch.setattr(cache_format, "read_manifest", read_then_finalise)
    assert completed_episodes(root) == {0, 1}


def test_cache_info_skips_a_file_renamed_while_it_counts(tmp_path, monkeypatch, capsys) -> None:
    root = write_latent_cache(tmp_path / "c", [3])
    real = os.walk

    def walk_with_a_vanished_marker(top):  # a marker's .tmp renamed after it was listed
        for dirpath, dirs, files in real(top):
            yield dirpath, dirs, [*files, "episode-000000.tmp"]

    monkeypatch.setattr(cache_info.os, "walk", walk_with_a_vanished_marker)
    assert main(["cache-info", str(root), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["bytes_apparent"] > 0


def test_a_misspelt_camera_names_the_nearest(tmp_path: Path) -> None:
    """``data.cameras=[frnt]`` in a recipe ends here: the nearest key or short name is named."""
    cams = {"observation.images.front": ((1, 2), 3, "float16")}
    cache = LatentCache(write_latent_cache(tmp_path / "c", [4], cameras=cams))
    with pytest.raises(FrtcUserError, match=r"camera 'frnt' is not in the cache \(did you mean"):
        cache.camera("frnt")


@pytest.mark.parametrize(
    ("field", "value"),
    [("length", "x"), ("start", None), ("grid", ["a", 2]), ("dim", [64]), ("format_version", None)],
)
def test_a_hand_edited_manifest_field_of_the_wrong_type_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], field: str, value: object
) -> None:
    """``cache-info`` used to crash with a TypeError traceback on a string episode length."""
    root = write_latent_cache(tmp_path / "cache", [3, 2])
    manifest = json.loads((root / "manifest.json").read_text())
    if field == "format_version":  # ``{}`` was "format version -1 is not supported"
        manifest = {}
    else:
        part = "episodes" if field in ("length", "start") else "cameras"
        manifest[part][0][field] = value
    (root / "manifest.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert main(["cache-info", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "is not a latent cache manifest" in err, err
