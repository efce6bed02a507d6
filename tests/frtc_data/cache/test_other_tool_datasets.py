"""`cache-latents` and the sampler on a dataset another tool wrote with LeRobot's own API.

The dataset is the kind a team brings: its own state/action names (``observation.joints``
in float64, ``target_joints``), a video camera beside one stored as images, episodes of 1-3
frames, a new data and video file for every episode and two files per chunk folder. The cache
must hold exactly what LeRobot's reader gives for every frame, and each refusal is one line
that names the fix.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from frtc_data.cache.format import LatentCache
from frtc_data.cli.main import main
from frtc_data.encoders.base import build_encoder
from frtc_data.sampler import DelaySampler
from tests.fixtures.dataset_factory import synthetic_frame

TOP, WRIST = "observation.images.top", "observation.images.wrist"
STATE, ACTION = "observation.joints", "target_joints"
LENGTHS = (3, 1, 2, 3)
TASKS = ("pick", "place", "push", "pick")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("other-tool") / "ds"
    image = {"shape": (16, 16, 3), "names": ["height", "width", "channels"]}
    features = {
        TOP: {"dtype": "video", **image, "shape": (24, 32, 3)},
        WRIST: {"dtype": "image", **image},
        STATE: {"dtype": "float64", "shape": (6,), "names": [f"j{i}" for i in range(6)]},
        ACTION: {"dtype": "float32", "shape": (6,), "names": [f"t{i}" for i in range(6)]},
    }
    tiny = 1e-5  # MB: every episode starts a new data and video file
    ds = LeRobotDataset.create(
        "other/so100", fps=30, features=features, root=root, robot_type="so100",
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="h264"),
        video_files_size_in_mb=tiny, data_files_size_in_mb=tiny,
    )  # fmt: skip
    ds.meta.update_chunk_settings(chunks_size=2)
    for episode, length in enumerate(LENGTHS):
        for step in range(length):
            ds.add_frame(
                {
                    TOP: synthetic_frame(24, 32, step, episode, 0),
                    WRIST: synthetic_frame(16, 16, step, episode, 1),
                    STATE: np.full(6, episode * 100 + step, np.float64) + np.arange(6) / 7,
                    ACTION: np.full(6, -(episode * 100 + step), np.float32),
                    "task": TASKS[episode],
                }
            )
        ds.save_episode()
    ds.finalize()
    assert len(list(root.glob("videos/*/chunk-001/*.mp4"))) == 2  # what makes it an edge case
    return root


def _argv(dataset: Path, out: Path, *extra: str) -> list[str]:
    return ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out),
            "--no-progress", *extra]  # fmt: skip


def _cli_error(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    *notes, err = capsys.readouterr().err.strip().splitlines()
    assert all(line.startswith("note: ") for line in notes), notes  # the skipped wrist camera
    assert err.startswith("frtc-data: error: "), err
    return err


def test_the_cache_holds_what_lerobot_reads_for_every_frame(dataset, tmp_path, capsys) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "cache"
    assert main(_argv(dataset, out, "--state-key", STATE, "--action-key", ACTION)) == 0
    assert "skipping observation.images.wrist (stored as images" in capsys.readouterr().err
    cache = LatentCache(out)
    assert cache.cameras == [TOP]
    reader = LeRobotDataset("other/so100", root=dataset, video_backend="pyav")
    encoder = build_encoder("pixels", None)
    assert len(reader) == cache.state.shape[0] == sum(LENGTHS)
    for row in range(len(reader)):
        item = reader[row]
        assert int(cache.episode_index[row]) == int(item["episode_index"])
        assert int(cache.frame_index[row]) == int(item["frame_index"])
        assert cache.task_of(np.array([row])) == [item["task"]]
        np.testing.assert_array_equal(cache.state[row], item[STATE].numpy().astype(np.float32))
        np.testing.assert_array_equal(cache.action[row], item[ACTION].numpy())
        frame = (item[TOP].permute(1, 2, 0) * 255).round().to(torch.uint8)[None]
        expected = encoder.encode(frame, TOP).numpy()
        got = cache.latents_as_float32(TOP, np.array([row]))
        np.testing.assert_allclose(got, expected, atol=2e-3)  # float16 storage
    # tuples never leave their episode, and the 1-frame episode gives none
    sampler = DelaySampler(cache, d_max=2, chunk_size=3)
    batch = sampler.batch(64)
    h, d = batch["frame_index"], batch["delay"]
    base = batch["episode_index"] * 100
    assert torch.equal(batch["s_future"][:, 0], (base + h).float())
    assert torch.equal(batch["s_stale"][:, 0], (base + h - d).float())
    assert 1 not in batch["episode_index"].tolist()
    assert batch["task"] == [TASKS[e] for e in batch["episode_index"].tolist()]


def test_other_feature_names_and_image_cameras_say_what_to_pass(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    # before: "has no feature 'observation.state' (did you mean 'observation.images.top'?)"
    err = _cli_error(_argv(dataset, out), capsys)
    assert f"dataset {dataset} has no feature 'observation.state'" in err
    assert f"name one of its features with --state-key ({STATE}, {ACTION})" in err
    err = _cli_error(_argv(dataset, out, "--state-key", STATE), capsys)
    assert f"with --action-key ({STATE}, {ACTION})" in err
    err = _cli_error(_argv(dataset, out, "--cameras", "wrist"), capsys)
    assert "camera 'wrist' is stored as images, not video" in err
    # before: it named LeRobot's convert_image_to_video, which refuses a dataset with videos
    assert f"takes only datasets without video features and this one has {TOP}" in err
    assert "write the dataset again with that camera as video" in err
    assert not out.exists()
    from lerobot.datasets.dataset_tools import convert_image_to_video_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with pytest.raises(ValueError, match="image datasets only"):
        reader = LeRobotDataset("other/so100", root=dataset, video_backend="pyav")
        convert_image_to_video_dataset(reader, tmp_path / "converted")


def test_a_state_row_without_values_is_one_line(dataset, tmp_path, capsys) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    data = sorted(copy.glob("data/*/*.parquet"))[2]  # episode 2 (frames 0 and 1)
    table = pq.read_table(data)
    rows = table.column(STATE).to_pylist()
    rows[1] = None  # another tool's writer left a frame empty
    field = table.schema.field(STATE)
    table = table.set_column(table.schema.get_field_index(STATE), field, pa.array(rows, field.type))
    pq.write_table(table, data)
    out = tmp_path / "cache"
    # before: ValueError "cannot reshape array of size 84 into shape (9,newaxis)", a traceback
    err = _cli_error(_argv(copy, out, "--state-key", STATE, "--action-key", ACTION), capsys)
    assert f"dataset {copy}: '{STATE}' has no value at episode 2, frame 1 (1 empty row)" in err
    assert "delete_episodes" in err
    assert not out.exists()


def test_a_float64_value_beyond_float32_is_named_as_such(dataset, tmp_path, capsys) -> None:
    """float64 columns are stored as float32: a value of 1e300 (another tool's sentinel)
    became inf on the cast, so the error said ``is inf``, a value the dataset does not hold."""
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    data = sorted(copy.glob("data/*/*.parquet"))[2]  # episode 2 (frames 0 and 1)
    table = pq.read_table(data)
    rows = table.column(STATE).to_pylist()
    rows[1][4] = 1e300
    field = table.schema.field(STATE)
    table = table.set_column(table.schema.get_field_index(STATE), field, pa.array(rows, field.type))
    pq.write_table(table, data)
    out = tmp_path / "cache"
    err = _cli_error(_argv(copy, out, "--state-key", STATE, "--action-key", ACTION), capsys)
    assert err == (
        f"frtc-data: error: dataset {copy}: state ('{STATE}') is 1e+300 at episode 2, frame 1, "
        "dimension 4 (beyond float32's range, which the cache stores: 1 value in 1 episode): "
        "fix or drop those episodes (e.g. with LeRobot's delete_episodes) and run cache-latents "
        "again"
    )
    assert not out.exists()
