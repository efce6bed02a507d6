"""DatasetSink: LeRobot datasets written atomically, exactly, with no dropped video frames."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from frtc_data import lerobot_compat
from frtc_data.convert import sink as sink_module
from frtc_data.convert.sink import (
    DatasetSink,
    VideoFrameCountError,
    check_video_files,
    count_video_frames,
    video_feature,
)
from frtc_data.errors import FrtcUserError

H, W, FPS = 48, 64, 10
FEATURES = {
    "observation.images.front": video_feature(H, W),
    "observation.images.depth": video_feature(H, W, depth=True),
    "observation.state": {"dtype": "float32", "shape": (3,), "names": ["j0", "j1", "j2"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["a0", "a1"]},
}


def frame(episode: int, i: int) -> dict[str, np.ndarray]:
    """Frame ``i`` of ``episode``: a flat colour coding ``i``, a flat depth, exact vectors."""
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, :, 0] = (20 * i) % 256
    rgb[:, :, 2] = 200 - 40 * episode
    return {
        "observation.images.front": rgb,
        "observation.images.depth": np.full((H, W), 1000 + 100 * i, np.uint16),
        "observation.state": np.array([i, episode, 0.125 * i], np.float32),
        "action": np.array([i + 0.5, -i], np.float32),
    }


def write(output: Path, lengths=(6, 4), **kwargs) -> Path:
    with DatasetSink(output, fps=FPS, robot_type="test_arm", features=FEATURES, **kwargs) as sink:
        for ep, length in enumerate(lengths):
            for i in range(length):
                sink.add_frame(frame(ep, i), task=f"task {ep}")
            assert sink.save_episode() == length
    return output


def load(root: Path) -> LeRobotDataset:
    return LeRobotDataset("frtc/test", root=root, video_backend="pyav")


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_written_dataset_loads_in_lerobot_with_exact_values(tmp_path):
    out = write(tmp_path / "ds")
    ds = load(out)
    assert ds.meta.total_episodes == 2 and len(ds) == 10
    assert ds.meta.robot_type == "test_arm" and ds.fps == FPS
    assert ds.meta.depth_keys == ["observation.images.depth"]
    for index, (ep, i) in enumerate([(0, k) for k in range(6)] + [(1, k) for k in range(4)]):
        item = ds[index]
        expected = frame(ep, i)
        np.testing.assert_array_equal(
            item["observation.state"].numpy(), expected["observation.state"]
        )
        np.testing.assert_array_equal(item["action"].numpy(), expected["action"])
        assert item["timestamp"].item() == pytest.approx(i / FPS, abs=1e-6)  # forced onto 1/fps
        assert item["frame_index"].item() == i and item["episode_index"].item() == ep
        assert item["task"] == f"task {ep}"
        rgb = item["observation.images.front"].numpy()  # [3, H, W] float in [0, 1]
        assert rgb.shape == (3, H, W)
        want = expected["observation.images.front"][0, 0] / 255.0
        assert np.abs(rgb[:, H // 2, W // 2] - want).max() < 0.03
        depth = item["observation.images.depth"].numpy()  # [1, H, W] float32 mm
        assert depth.shape == (1, H, W)
        assert abs(depth[0, H // 2, W // 2] - (1000 + 100 * i)) < 5  # 12-bit log quantisation
    stats = ds.meta.stats["observation.images.front"]  # per channel, in [0, 1]
    mean_red = (6 * 50 + 4 * 30) / 10 / 255  # R = 20 i over frames 0..5 and 0..3
    assert np.asarray(stats["mean"]).reshape(3)[0] == pytest.approx(mean_red, abs=1e-4)
    assert leftovers(tmp_path) == []


def test_every_video_has_exactly_its_rows(tmp_path):
    out = write(tmp_path / "ds", lengths=(5, 7, 3))
    for key in ("observation.images.front", "observation.images.depth"):
        (path,) = (out / "videos" / key).rglob("*.mp4")
        assert count_video_frames(path) == 15
    check_video_files(out)


def test_a_full_queue_waits_instead_of_dropping(tmp_path, monkeypatch):
    monkeypatch.setattr(sink_module, "QUEUE_FRAMES", 1)
    out = write(tmp_path / "ds", lengths=(40,))
    (path,) = (out / "videos" / "observation.images.front").rglob("*.mp4")
    assert count_video_frames(path) == 40


def test_a_dropped_frame_fails_the_episode_and_leaves_nothing(tmp_path):
    out = tmp_path / "ds"
    with (
        pytest.raises(VideoFrameCountError, match="received 4 frames for 5 rows"),
        DatasetSink(out, fps=FPS, robot_type="r", features=FEATURES) as sink,
    ):
        encoder = sink._encoder()
        assert encoder is not None
        original = encoder.feed_frame
        calls = {"n": 0}

        def drop_one(key, image):  # what LeRobot's own feed_frame does with a full queue
            calls["n"] += 1
            if not (key == "observation.images.front" and calls["n"] == 5):
                original(key, image)

        encoder.feed_frame = drop_one  # type: ignore[method-assign]
        for i in range(5):
            sink.add_frame(frame(0, i), task="t")
        sink.save_episode()
    assert not out.exists() and leftovers(tmp_path) == []


def test_disk_check_catches_a_video_shorter_than_its_rows(tmp_path):
    out = write(tmp_path / "ds", lengths=(6,))
    (path,) = (out / "videos" / "observation.images.front").rglob("*.mp4")
    with av.open(str(path), "w") as container:  # replace it with a 5-frame video
        stream = container.add_stream("libsvtav1", FPS)
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        stream.time_base = Fraction(1, FPS)
        for i in range(5):
            video_frame = av.VideoFrame.from_ndarray(frame(0, i)["observation.images.front"])
            video_frame.pts = i
            for packet in stream.encode(video_frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    with pytest.raises(VideoFrameCountError, match="has 5 frames but its episodes"):
        check_video_files(out)


@pytest.mark.parametrize("error", [KeyError, KeyboardInterrupt])
def test_an_exception_or_ctrl_c_inside_the_sink_leaves_nothing(tmp_path, error):
    out = tmp_path / "ds"
    with (
        pytest.raises(error),
        DatasetSink(out, fps=FPS, robot_type="r", features=FEATURES) as sink,
    ):
        for i in range(3):
            sink.add_frame(frame(0, i), task="t")
        sink.save_episode()
        sink.add_frame(frame(1, 0), task="t")
        raise error("boom")
    assert not out.exists() and leftovers(tmp_path) == []


def test_existing_output_is_refused_without_overwrite(tmp_path):
    out = write(tmp_path / "ds", lengths=(3,))
    with pytest.raises(FrtcUserError, match=r"already exists.*--overwrite"):
        DatasetSink(out, fps=FPS, robot_type="r", features=FEATURES)
    assert load(out).meta.total_episodes == 1


def test_overwrite_replaces_and_a_failed_overwrite_keeps_the_old_dataset(tmp_path):
    out = write(tmp_path / "ds", lengths=(3,))
    with (
        pytest.raises(RuntimeError),
        DatasetSink(out, fps=FPS, robot_type="r", features=FEATURES, overwrite=True) as sink,
    ):
        sink.add_frame(frame(0, 0), task="t")
        raise RuntimeError("interrupted")
    assert len(load(out)) == 3
    write(out, lengths=(2, 2), overwrite=True)
    assert load(out).meta.total_episodes == 2 and len(load(out)) == 4
    assert leftovers(tmp_path) == []


def test_overwrite_never_deletes_a_folder_that_is_not_a_dataset(tmp_path):
    precious = tmp_path / "home"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    with pytest.raises(FrtcUserError, match="not a LeRobot dataset"):
        DatasetSink(precious, fps=FPS, robot_type="r", features=FEATURES, overwrite=True)
    assert (precious / "thesis.tex").exists()


def test_discarded_episode_is_not_written(tmp_path):
    out = tmp_path / "ds"
    with DatasetSink(out, fps=FPS, robot_type="r", features=FEATURES) as sink:
        for i in range(3):
            sink.add_frame(frame(0, i), task="dropped")
        assert sink.discard_episode() == 3
        for i in range(4):
            sink.add_frame(frame(1, i), task="kept")
        sink.save_episode()
    ds = load(out)
    assert ds.meta.total_episodes == 1 and len(ds) == 4
    assert ds[0]["task"] == "kept" and ds[3]["observation.state"][1].item() == 1
    check_video_files(out)


def test_no_episode_is_a_user_error_and_leaves_nothing(tmp_path):
    out = tmp_path / "ds"
    with (
        pytest.raises(FrtcUserError, match="no episode was written"),
        DatasetSink(out, fps=FPS, robot_type="r", features=FEATURES) as sink,
    ):
        assert sink.save_episode() == 0
    assert not out.exists() and leftovers(tmp_path) == []


def test_a_camera_changing_size_suggests_resize(tmp_path):
    with DatasetSink(tmp_path / "ds", fps=FPS, robot_type="r", features=FEATURES) as sink:
        bad = frame(0, 0)
        bad["observation.images.front"] = np.zeros((H + 2, W, 3), np.uint8)
        with pytest.raises(FrtcUserError, match=r"resize: \[48, 64\]"):
            sink.add_frame(bad, task="t")
        sink.abort()
    assert leftovers(tmp_path) == []


def test_bad_video_feature_shape_is_rejected(tmp_path):
    features = {**FEATURES, "observation.images.front": {"dtype": "video", "shape": (H, W, 4)}}
    with pytest.raises(ValueError, match="expected colour"):
        DatasetSink(tmp_path / "ds", fps=FPS, robot_type="r", features=features)
    assert leftovers(tmp_path) == []


def test_skipping_the_no_op_image_embedding_writes_the_same_parquet(tmp_path, monkeypatch):
    """With no image columns, skipping LeRobot's ``embed_images`` pass writes the data files
    LeRobot's own pass writes: same rows, row groups and features; only the ``datasets``
    fingerprint that ``Dataset.map`` stamps into the schema metadata is absent."""
    import json

    import lerobot.datasets.dataset_writer as lerobot_writer
    import pyarrow.parquet as pq
    from lerobot.datasets.dataset_writer import DatasetWriter

    original = lerobot_writer.embed_images
    fast = write(tmp_path / "fast", lengths=(6, 4, 5))
    assert lerobot_writer.embed_images is original
    monkeypatch.setattr(
        lerobot_compat.EmbeddingSkippingWriter,
        "_save_episode_data",
        DatasetWriter._save_episode_data,
    )
    slow = write(tmp_path / "slow", lengths=(6, 4, 5))
    files = sorted(p.relative_to(fast) for p in (fast / "data").rglob("*.parquet"))
    assert files == sorted(p.relative_to(slow) for p in (slow / "data").rglob("*.parquet"))
    for rel in files:
        got, want = pq.ParquetFile(fast / rel), pq.ParquetFile(slow / rel)
        assert got.read().equals(want.read())
        assert got.metadata.num_row_groups == want.metadata.num_row_groups == 3
        meta = json.loads(want.schema_arrow.metadata[b"huggingface"])
        meta.pop("fingerprint")
        assert json.loads(got.schema_arrow.metadata[b"huggingface"]) == meta
