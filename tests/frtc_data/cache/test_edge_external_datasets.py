"""`cache-latents` on LeRobot datasets that frtc did not write (LeRobot's own API, in process).

Each test builds or damages a dataset the way a team brings one: a 1-wide state or action,
a broken or older ``meta/info.json``, a dataset that was never finalised, a path inside the
dataset, an ``--output`` folder of someone's own files.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from frtc_data.cache.build import CacheRequest, build_cache
from frtc_data.cache.format import LatentCache
from frtc_data.cli.main import main
from frtc_data.sampler import DelaySampler
from tests.fixtures.dataset_factory import make_lerobot_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("edge-ds") / "ds"
    return make_lerobot_dataset(root, episode_lengths=(5, 4), cameras={"front": (16, 16)})


def _copy(dataset: Path, root: Path) -> Path:
    shutil.copytree(dataset, root)
    return root


def _cli_error(argv: list[str], capsys) -> str:
    capsys.readouterr()
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _cache_latents(dataset: Path, out: Path) -> list[str]:
    return ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out)]


def test_one_wide_state_and_action_are_cached_as_columns(tmp_path) -> None:
    # LeRobot stores a feature of shape (1,) as a plain float column, not a list column
    ds = make_lerobot_dataset(
        tmp_path / "ds", episode_lengths=(5, 4), cameras={"front": (16, 16)}, state_dim=1,
        action_dim=1,
    )  # fmt: skip
    (data,) = sorted(ds.glob("data/*/*.parquet"))
    table = pq.read_table(data)
    state = table.column("observation.state").to_numpy().astype(np.float32)
    action = table.column("action").to_numpy().astype(np.float32)
    assert state.ndim == 1  # what makes this dataset an edge case
    out = tmp_path / "cache"
    build_cache(CacheRequest(ds, "pixels", out, progress=False))
    cache = LatentCache(out)
    assert cache.state.shape == (9, 1) and cache.action.shape == (9, 1)
    np.testing.assert_array_equal(cache.state[:, 0], state)
    np.testing.assert_array_equal(cache.action[:, 0], action)
    assert len(cache.stats()["state"]["mean"]) == 1
    sampler = DelaySampler(cache, d_max=2, chunk_size=3)
    index = sampler.indices(6, step=0)
    batch = sampler.gather(index)
    assert batch["s_stale"].shape == (6, 1) and batch["actions_committed"].shape == (6, 2, 1)
    assert batch["chunk_future"].shape == (6, 3, 1)
    np.testing.assert_array_equal(batch["s_future"][:, 0].numpy(), state[index.future_row])
    np.testing.assert_array_equal(batch["chunk_future"][..., 0].numpy(), action[index.chunk_rows])
    # a cache written before the fix holds state.npy as [N]: it reads as [N, 1]
    np.save(out / "state.npy", state)
    assert LatentCache(out).state.shape == (9, 1)


def test_corrupt_or_incomplete_info_json_is_one_line(dataset, tmp_path, capsys) -> None:
    for name, text, expected in [
        ("cut", '{"codebase_version": "v3.0", "fps": ', "meta/info.json is corrupt (Expecting"),
        ("empty", "", "meta/info.json is corrupt"),
        ("partial", '{"codebase_version": "v3.0", "fps": 10}', "no features"),
        ("list", "[]", "no codebase_version, fps, features"),
    ]:
        broken = _copy(dataset, tmp_path / name)
        (broken / "meta" / "info.json").write_text(text)
        out = tmp_path / f"out-{name}"
        err = _cli_error(_cache_latents(broken, out), capsys)
        assert expected in err and "re-create the dataset" in err, err
        assert not out.exists()


def test_a_damaged_parquet_file_is_one_line(dataset, tmp_path, capsys) -> None:
    for part, expected in [("meta/episodes", "LeRobot cannot read its metadata"), ("data", "")]:
        broken = _copy(dataset, tmp_path / part.replace("/", "-"))
        (path,) = sorted((broken / part).glob("*/*.parquet"))
        path.write_bytes(b"not parquet")
        out = tmp_path / "out"
        err = _cli_error(_cache_latents(broken, out), capsys)
        assert "magic bytes" in err and "re-create or re-download it" in err and expected in err
        assert part == "meta/episodes" or f"data file {path} cannot be read" in err
        assert not out.exists()


def test_an_older_lerobot_format_names_lerobots_converter(dataset, tmp_path, capsys) -> None:
    for version in ("v2.1", "v2.0"):
        old = _copy(dataset, tmp_path / version)
        info = json.loads((old / "meta" / "info.json").read_text())
        info["codebase_version"] = version
        (old / "meta" / "info.json").write_text(json.dumps(info))
        out = tmp_path / f"out-{version}"
        err = _cli_error(_cache_latents(old, out), capsys)
        assert f"is in LeRobot format {version}" in err and "frtc reads v3.0" in err
        assert f"lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=local/{version}" in err
        assert f"--root={old} --push-to-hub=false" in err
        assert ("older formats to v2.1 first" in err) == (version == "v2.0")
        assert not out.exists()


def test_a_dataset_that_was_never_finalised_is_refused_offline(tmp_path, capsys) -> None:
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.images.front": {"dtype": "video", "shape": (16, 16, 3), "names": None},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    root = tmp_path / "unfinished"
    ds = LeRobotDataset.create(
        "team/unfinished", fps=10, features=features, root=root, use_videos=True,
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="h264"),
    )  # fmt: skip
    for step in range(3):
        frame = {"observation.images.front": np.full((16, 16, 3), 9 * step, np.uint8)}
        frame |= {"observation.state": np.zeros(2, np.float32), "task": "t"}
        ds.add_frame(frame | {"action": np.zeros(2, np.float32)})
    ds.save_episode()  # no ds.finalize(): the episodes metadata is still in LeRobot's buffer
    out = tmp_path / "cache"
    err = _cli_error(_cache_latents(root, out), capsys)
    assert f"dataset {root} has no meta/episodes/: it was not finalised" in err
    assert "LeRobotDataset.finalize()" in err and not out.exists()
    ds.finalize()
    (root / "meta" / "tasks.parquet").unlink()
    err = _cli_error(_cache_latents(root, out), capsys)
    assert "has no meta/tasks.parquet" in err and not out.exists()


def test_a_path_inside_a_dataset_names_its_root(dataset, tmp_path, capsys) -> None:
    (parquet,) = sorted(dataset.glob("data/*/*.parquet"))
    for inside in (dataset / "meta", parquet):
        err = _cli_error(_cache_latents(inside, tmp_path / "out"), capsys)
        assert f"pass the dataset's root folder {dataset}, not a path inside it" in err
    err = _cli_error(_cache_latents(tmp_path / "nowhere", tmp_path / "out"), capsys)
    assert f"{tmp_path / 'nowhere'} does not exist" in err
    assert not (tmp_path / "out").exists()


def test_an_output_folder_of_own_files_is_left_alone(dataset, tmp_path, capsys) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    np.save(mine / "state.npy", np.arange(3))
    (mine / "stats.json").write_text('{"mine": 1}')
    before = {p.name: p.read_bytes() for p in mine.iterdir()}
    err = _cli_error(_cache_latents(dataset, mine), capsys)
    assert (
        "is a non-empty folder that is not a latent cache (it holds state.npy, stats.json)" in err
    )
    assert {p.name: p.read_bytes() for p in mine.iterdir()} == before
    # what an interrupted creation leaves (latents/ first, no manifest) is still rewritten
    (mine / "latents").mkdir()
    (mine / "stats.json").unlink()
    build_cache(CacheRequest(dataset, "pixels", mine, progress=False))
    assert LatentCache(mine).state.shape == (9, 4)
