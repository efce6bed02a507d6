"""DelaySampler on episodes too short for the delays asked: the refusal says what to change
(the episodes, d_max, or the number of processes), and a real dataset of other widths, float64
columns and several cameras gives tuples equal to its own rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from frtc_data.cli.main import main
from frtc_data.errors import FrtcUserError
from frtc_data.sampler import DelaySampler
from tests.fixtures.latent_cache_factory import write_latent_cache


def _refusal(root: Path, **options: int) -> str:
    with pytest.raises(FrtcUserError) as err:
        DelaySampler(root, chunk_size=2, **options)
    return str(err.value)


def test_one_frame_episodes_are_refused_without_blaming_d_max(tmp_path: Path) -> None:
    root = write_latent_cache(tmp_path / "c", [1, 1, 1])
    message = _refusal(root, d_max=1)
    assert message.startswith("no episode is long enough for a delay: the longest of the 3 ")
    assert "has 1 frame, and a delay d needs an episode of more than d frames" in message
    assert "(d_max 1: at least 2); choose other episodes or add longer episodes" in message
    assert "too large" not in message and "d_max <=" not in message
    only = _refusal(write_latent_cache(tmp_path / "one", [1, 9], episode_ids=[4, 5]), d_max=3,
                    episodes=[4])  # fmt: skip
    assert "the only chosen episode of latent cache" in only and "(d_max 3: at least 4)" in only


def test_too_large_a_delay_names_the_largest_that_fits(tmp_path: Path) -> None:
    message = _refusal(write_latent_cache(tmp_path / "c", [2, 5, 3]), d_max=9)
    assert message.startswith("d_max 9 is too large for these episodes: the longest of the 3 ")
    assert message.endswith("has 5 frames, and a delay d needs more than d frames; use d_max <= 4 "
                            "(data.d_max in a recipe) or add longer episodes")  # fmt: skip


def test_a_rank_left_without_handoffs_says_to_use_fewer_processes(tmp_path: Path) -> None:
    root = write_latent_cache(tmp_path / "c", [2, 2])  # only h = 1: rank 0 of 2 gets nothing
    message = _refusal(root, d_max=1, rank=0, world_size=2)
    assert message.startswith("rank 0 of 2 processes has no handoff at all (each rank draws ")
    assert message.endswith("; run on fewer processes, or add longer episodes")
    assert "d_max" not in message
    DelaySampler(root, d_max=1, chunk_size=2, rank=1, world_size=2).batch(4)
    six = write_latent_cache(tmp_path / "six", [3, 6])  # rank 3 of 4 has h = 3, not 4 or 5
    message = _refusal(six, d_max=5, rank=3, world_size=4)
    assert message.startswith("d_max 5 is too large for these episodes on 4 processes: rank 3 ")
    assert (
        "has no handoff with delay 4 (each rank draws only handoffs h with h % 4 == its" in message
    )
    assert "; run on fewer processes, use d_max <= 3 (data.d_max in a recipe), or add " in message
    DelaySampler(six, d_max=5, chunk_size=2).batch(4)  # one process: every delay fits


@pytest.mark.integration
def test_a_real_14_wide_float64_two_camera_dataset_samples_its_own_rows(tmp_path: Path) -> None:
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tests.fixtures.dataset_factory import synthetic_frame

    features: dict[str, dict] = {
        f"observation.images.{cam}": {
            "dtype": "video", "shape": (24, 32, 3), "names": ["height", "width", "channels"]
        }
        for cam in ("left", "right")
    }  # fmt: skip
    for key in ("observation.state", "action"):
        features[key] = {"dtype": "float64", "shape": (14,), "names": [f"j{i}" for i in range(14)]}
    dataset = LeRobotDataset.create(
        "frtc/bimanual", fps=15, features=features, root=tmp_path / "ds", use_videos=True,
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="h264"),
    )  # fmt: skip
    for episode, length in enumerate([6, 2, 9]):
        for step in range(length):
            frame: dict = {
                f"observation.images.{cam}": synthetic_frame(24, 32, step, episode, i)
                for i, cam in enumerate(("left", "right"))
            }
            frame["observation.state"] = np.arange(14) + 100.0 * episode + step
            frame["action"] = np.arange(14) + 100.0 * episode + step + 0.25
            frame["task"] = ["fold", "pour", "fold"][episode]
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    cache = tmp_path / "cache"
    assert main(["cache-latents", str(tmp_path / "ds"), "--encoder", "pixels", "--output",
                 str(cache), "--no-progress", "--option", "grid=[2,2]", "--option",
                 "patch=2"]) == 0  # fmt: skip
    table = pq.read_table(next((tmp_path / "ds" / "data").rglob("*.parquet"))).to_pydict()
    sampler = DelaySampler(cache, d_max=3, chunk_size=4, cameras="right", seed=2)
    b = sampler.batch(256)
    ep, h, d = (b[k].numpy() for k in ("episode_index", "frame_index", "delay"))
    assert set(ep.tolist()) == {0, 1, 2} and (d[ep == 1] == 1).all()  # 2 frames: only d = 1
    expected = np.arange(14)[None] + 100.0 * ep[:, None] + h[:, None]
    np.testing.assert_array_equal(b["s_future"].numpy(), expected)
    np.testing.assert_array_equal(b["s_stale"].numpy(), expected - d[:, None])
    np.testing.assert_array_equal(
        b["actions_committed"][:, 0].numpy(), expected - d[:, None] + 0.25
    )
    assert b["chunk_future"].shape == (256, 4, 14) and list(b["z_stale"]) == [
        "observation.images.right"
    ]
    assert b["task"] == [["fold", "pour", "fold"][e] for e in ep]
    assert len(table["index"]) == 17
