"""`frtc-data cache-latents` / `cache-info` on tiny LeRobot datasets (in process)."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from frtc_data.cache.build import CacheRequest, build_cache
from frtc_data.cache.fingerprint import dataset_fingerprint
from frtc_data.cache.format import LatentCache, read_manifest
from frtc_data.cache.verify import open_cache
from frtc_data.cli.main import main
from frtc_data.encoders.base import build_encoder
from frtc_data.encoders.demo import DemoEncoderConfig, DemoEncoderNet, save_demo_encoder
from frtc_data.errors import FrtcUserError
from tests.fixtures.dataset_factory import make_lerobot_dataset

FRONT, WRIST = "observation.images.front", "observation.images.wrist"
LENGTHS = (12, 9, 15)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache-ds") / "ds"
    return make_lerobot_dataset(
        root, episode_lengths=LENGTHS, cameras={"front": (48, 64), "wrist": (32, 32)}
    )


@pytest.fixture(scope="module")
def demo_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    net = DemoEncoderNet(DemoEncoderConfig(cameras=[FRONT, WRIST], widths=[8, 16, 16], dim=16))
    return save_demo_encoder(net, tmp_path_factory.mktemp("demo-enc") / "enc")


def _dataset_frames(root: Path, key: str) -> torch.Tensor:
    """Every frame of ``key`` through LeRobot's own reader, uint8 [N, H, W, 3]."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("frtc/tiny", root=root, video_backend="pyav", return_uint8=True)
    return torch.stack([ds[i][key].permute(1, 2, 0) for i in range(len(ds))])


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_pixels_cache_holds_what_the_encoder_gives_on_lerobot_frames(dataset, tmp_path) -> None:
    out = tmp_path / "cache"
    report = build_cache(CacheRequest(dataset, "pixels", out, batch_size=5, progress=False))
    assert report.episodes_encoded == 3 and report.frames_encoded == 2 * sum(LENGTHS)
    cache = LatentCache(out)
    manifest = cache.manifest
    assert cache.cameras == [FRONT, WRIST]
    assert [(e.index, e.start, e.length) for e in manifest.episodes] == [
        (0, 0, 12),
        (1, 12, 9),
        (2, 21, 15),
    ]
    assert manifest.is_complete and manifest.fps == 10
    assert manifest.dataset_fingerprint == dataset_fingerprint(dataset)
    assert manifest.encoder.name == "pixels" and manifest.encoder.config["patch"] == 4
    encoder = build_encoder("pixels")
    for key in (FRONT, WRIST):
        spec = cache.camera(key)
        assert spec.grid == [8, 8] and spec.dim == 48 and spec.dtype == "float16"
        expected = encoder.encode(_dataset_frames(dataset, key), key).half().numpy()
        np.testing.assert_array_equal(np.asarray(cache.latents[key]), expected)
    assert cache.state.shape == (36, 4) and cache.action.shape == (36, 3)
    assert list(cache.episode_index) == [0] * 12 + [1] * 9 + [2] * 15
    assert list(cache.frame_index[10:14]) == [10, 11, 0, 1]
    # the first frames of each episode differ (episodes are not mixed up)
    assert not np.array_equal(cache.latents[FRONT][0], cache.latents[FRONT][12])


def test_state_action_copies_and_stats(dataset, tmp_path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "cache"
    build_cache(CacheRequest(dataset, "pixels", out, cameras=["front"], progress=False))
    cache = LatentCache(out)
    ds = LeRobotDataset("frtc/tiny", root=dataset, video_backend="pyav")
    state = np.stack([ds.hf_dataset[i]["observation.state"].numpy() for i in range(len(ds))])
    np.testing.assert_array_equal(np.asarray(cache.state), state)
    stats = cache.stats()
    np.testing.assert_allclose(stats["state"]["mean"], state.mean(0), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(stats["action"]["std"], np.asarray(cache.action).std(0), rtol=1e-5)
    latents = np.asarray(cache.latents[FRONT], dtype=np.float64).reshape(-1, 48)
    lat = stats["latents"][FRONT]
    assert lat["count"] == 36 * 64 and len(lat["mean"]) == 48
    np.testing.assert_allclose(lat["mean"], latents.mean(0), rtol=1e-9)
    np.testing.assert_allclose(lat["std"], latents.std(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(lat["max"], latents.max(0))
    assert list(stats["latents"]) == [FRONT]


def test_demo_cache_in_bfloat16(dataset, demo_checkpoint, tmp_path) -> None:
    out = tmp_path / "cache"
    build_cache(
        CacheRequest(
            dataset,
            "demo",
            out,
            checkpoint=demo_checkpoint,
            dtype="bfloat16",
            batch_size=7,
            progress=False,
        )
    )
    cache = LatentCache(out)
    encoder = build_encoder("demo", demo_checkpoint)
    assert cache.manifest.encoder.weights_sha256 == encoder.identity().weights_sha256
    spec = cache.camera(WRIST)
    assert spec.dtype == "bfloat16" and spec.dim == 16 and spec.grid == [8, 8]
    frames = _dataset_frames(dataset, WRIST)
    expected = encoder.encode(frames, WRIST).numpy()
    stored = cache.latents_as_float32(WRIST, np.arange(36))
    np.testing.assert_allclose(stored, expected, rtol=2**-7, atol=1e-3)
    assert cache.latents[WRIST].dtype == np.uint16


def test_rerun_of_a_complete_cache_changes_nothing(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    argv = ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    before = _tree(out)
    assert main([*argv, "--no-progress"]) == 0
    assert "already complete (3 episodes)" in capsys.readouterr().out
    assert _tree(out) == before


def test_cache_refuses_other_dataset_and_encoder(dataset, tmp_path) -> None:
    out = tmp_path / "cache"
    build_cache(CacheRequest(dataset, "pixels", out, progress=False))
    other = make_lerobot_dataset(tmp_path / "other", episode_lengths=(5,), seed=1)
    assert dataset_fingerprint(other) != dataset_fingerprint(dataset)
    with pytest.raises(FrtcUserError, match="built from a different dataset"):
        open_cache(out, dataset=other)
    small = build_encoder("pixels", patch=2).identity()
    with pytest.raises(FrtcUserError, match=r"uses encoder pixels .* \(they differ in config \("):
        open_cache(out, encoder=small)
    assert open_cache(out, dataset=dataset, encoder=build_encoder("pixels").identity()).cameras
    # writing another encoder's latents into the same folder is refused too
    with pytest.raises(FrtcUserError, match=r"different latent cache \(differs in: encoder"):
        build_cache(CacheRequest(dataset, "pixels", out, options={"patch": 2}, progress=False))


def test_fingerprint_is_stable_and_tracks_data(dataset, tmp_path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    assert dataset_fingerprint(copy) == dataset_fingerprint(dataset)
    video = next(copy.glob("videos/**/*.mp4"))
    data = bytearray(video.read_bytes())
    data[-10] ^= 0xFF
    video.write_bytes(bytes(data))
    assert dataset_fingerprint(copy) != dataset_fingerprint(dataset)


def _cli_error(argv: list[str], capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_cli_errors_are_one_line(dataset, tmp_path, capsys) -> None:
    base = ["cache-latents", str(dataset), "--output", str(tmp_path / "c"), "--no-progress"]
    err = _cli_error([*base, "--encoder", "pixels", "--cameras", "frnt"], capsys)
    assert "camera 'frnt' is not a camera" in err and "did you mean" in err
    err = _cli_error([*base, "--encoder", "demo", "--checkpoint", str(tmp_path)], capsys)
    assert "is not a demo encoder or demo policy checkpoint" in err
    err = _cli_error([*base, "--encoder", "pixels", "--state-key", "observation.stat"], capsys)
    assert "no feature 'observation.stat'" in err
    if not torch.cuda.is_available():
        err = _cli_error([*base, "--encoder", "pixels", "--device", "cuda"], capsys)
        assert "CUDA is not available here" in err
    err = _cli_error([*base, "--encoder", "pixels", "--device", "gpu0"], capsys)
    assert "is not a torch device" in err
    err = _cli_error(
        ["cache-latents", str(tmp_path), "--encoder", "pixels", "--output", "x"], capsys
    )
    assert "is not a LeRobot v3 dataset" in err
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    err = _cli_error(
        ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(tmp_path / "busy")],
        capsys,
    )
    assert "not a latent cache" in err


def test_a_dataset_given_for_a_cache_says_how_to_build_one(dataset) -> None:
    with pytest.raises(FrtcUserError, match="is a LeRobot dataset, not a latent cache") as err:
        read_manifest(dataset)
    assert f"frtc-data cache-latents {dataset} --encoder" in str(err.value)


def test_full_disk_is_a_user_error(dataset, tmp_path, monkeypatch, capsys) -> None:
    def no_space(fd: int, offset: int, length: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", no_space)
    argv = ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(tmp_path / "c")]
    err = _cli_error(argv, capsys)
    assert "is full" in err and "run the same command again" in err


def test_cache_info(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    build_cache(CacheRequest(dataset, "pixels", out, cameras=["wrist"], progress=False))
    assert main(["cache-info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "episodes   3/3 complete" in text and "frames     36/36" in text
    assert f"camera     {WRIST}: grid 8x8 (64 tokens) x 48, float16" in text
    assert "tasks      1: 'push the block'" in text
    assert main(["cache-info", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] and summary["bytes_on_disk"] > 36 * 64 * 48 * 2
    assert read_manifest(out).cameras[0].key == WRIST


def test_shards_are_contiguous_balanced_and_cover_every_episode() -> None:
    from frtc_data.cache.distributed import Ranks, shard
    from frtc_data.cache.source import SourceEpisode

    lengths = [10, 30, 5, 5, 20, 10, 20]
    episodes = [SourceEpisode(i, sum(lengths[:i]), n, {}) for i, n in enumerate(lengths)]
    parts = [[e.index for e in shard(episodes, Ranks(r, 3, r))] for r in range(3)]
    assert parts == [[0, 1], [2, 3, 4], [5, 6]]
    assert [e.index for e in shard(episodes, Ranks(0, 1, 0))] == list(range(7))


def test_crash_before_finalising_is_finished_by_a_rerun(dataset, tmp_path, monkeypatch) -> None:
    from frtc_data.cache.store import PROGRESS_DIR, CacheStore

    reference = tmp_path / "reference"
    build_cache(CacheRequest(dataset, "pixels", reference, progress=False))

    def crash(self: CacheStore) -> None:
        raise RuntimeError("killed")

    out = tmp_path / "cache"
    with monkeypatch.context() as patch:
        patch.setattr(CacheStore, "finalize", crash)
        with pytest.raises(RuntimeError, match="killed"):
            build_cache(CacheRequest(dataset, "pixels", out, progress=False))
    assert len(list((out / PROGRESS_DIR).glob("episode-*.npz"))) == 3
    with pytest.raises(FrtcUserError, match="is incomplete"):
        LatentCache(out)
    report = build_cache(CacheRequest(dataset, "pixels", out, progress=False))
    assert report.episodes_encoded == 0 and report.episodes_skipped == 3
    assert _tree(out) == _tree(reference)


def test_truncated_video_is_a_clear_error(dataset, tmp_path, capsys) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    video = next(copy.glob("videos/observation.images.front/**/*.mp4"))
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    argv = ["cache-latents", str(copy), "--encoder", "pixels", "--output", str(tmp_path / "c")]
    err = _cli_error([*argv, "--no-progress"], capsys)
    assert str(video) in err and "re-convert the dataset" in err


def _batches(count: int | None, fail_after: int | None = None):
    from frtc_data.cache.pipeline import FrameBatch
    from frtc_data.cache.source import SourceEpisode

    episode = SourceEpisode(0, 0, 1, {})
    n = 0
    while count is None or n < count:
        if fail_after is not None and n == fail_after:
            raise FrtcUserError("video x.mp4 is corrupt")
        yield FrameBatch(episode, FRONT, n, 1, torch.zeros(1, 2, 2, 3, dtype=torch.uint8), False)
        n += 1


def test_prefetcher_hands_over_errors_and_stops_when_abandoned() -> None:
    from frtc_data.cache.pipeline import Prefetcher

    assert [b.row for b in Prefetcher(_batches(5))] == [0, 1, 2, 3, 4]
    got = []
    with pytest.raises(FrtcUserError, match="corrupt"):
        for batch in Prefetcher(_batches(None, fail_after=3)):
            got.append(batch.row)
    assert got == [0, 1, 2]
    endless = Prefetcher(_batches(None), depth=2)
    next(iter(endless))
    endless.close()
    assert not endless._thread.is_alive()


class _RecordingStore:
    """Stands in for CacheStore: records calls, fails on a chosen row."""

    def __init__(self, fail_row: int | None = None) -> None:
        self.calls: list[tuple] = []
        self.fail_row = fail_row

    def write(self, episode: int, camera: str, row: int, values: np.ndarray) -> None:
        if row == self.fail_row:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.calls.append(("write", episode, row))

    def mark_complete(self, episode) -> None:
        self.calls.append(("marker", episode))


def test_background_writer_keeps_order_and_hands_over_errors() -> None:
    from frtc_data.cache.pipeline import BackgroundWriter

    rows = np.zeros((1, 2, 3), np.float16)
    store = _RecordingStore()
    writer = BackgroundWriter(store, depth=2)  # type: ignore[arg-type]
    for row in range(5):
        writer.write(0, FRONT, row, rows)
    writer.mark_complete("ep0")
    writer.flush()
    writer.close()
    assert store.calls == [("write", 0, r) for r in range(5)] + [("marker", "ep0")]

    failing = _RecordingStore(fail_row=1)
    writer = BackgroundWriter(failing, depth=2)  # type: ignore[arg-type]
    with pytest.raises(OSError) as caught:
        for row in range(50):
            writer.write(0, FRONT, row, rows)
        writer.mark_complete("ep0")
        writer.flush()
    assert caught.value.errno == errno.ENOSPC
    writer.close()
    # nothing after the failure is stored: above all, no marker for the unwritten episode
    assert failing.calls == [("write", 0, 0)]


def test_core_budget_leaves_a_core_to_decoding_and_restores_threads(dataset, tmp_path) -> None:
    from frtc_data.cache.pipeline import core_budget

    before = torch.get_num_threads()
    cores = len(os.sched_getaffinity(0))
    torch.set_num_threads(cores)
    try:
        with core_budget(torch.device("cpu")) as decode_threads:
            assert decode_threads == 1 and torch.get_num_threads() == max(1, cores - 1)
        assert torch.get_num_threads() == cores
        with core_budget(torch.device("cpu"), encoder_threads=3):
            assert torch.get_num_threads() == 3
        with core_budget(torch.device("cuda")) as decode_threads:
            assert decode_threads == 0 and torch.get_num_threads() == cores
    finally:
        torch.set_num_threads(before)
    with pytest.raises(FrtcUserError, match="--encoder-threads must be at least 1"):
        build_cache(CacheRequest(dataset, "pixels", tmp_path / "c", encoder_threads=0))


def test_per_episode_moments_give_exact_statistics_of_any_split(dataset, tmp_path) -> None:
    """latent_moments/ merges to stats.json over every episode and to the rows' own moments
    over a split; the adapter normalises with the training episodes' statistics only."""
    from frtc_train.adapter import FutureRTCAdapter
    from frtc_train.adapter.task import state_tuples

    out = tmp_path / "cache"
    build_cache(CacheRequest(dataset, "pixels", out, progress=False))
    cache = LatentCache(out)
    assert cache.manifest.tasks == ["push the block"]
    assert cache.task_of(np.arange(3)) == ["push the block"] * 3
    whole = cache.latent_summary(FRONT, [0, 1, 2])
    assert whole is not None
    np.testing.assert_allclose(whole["mean"], cache.stats()["latents"][FRONT]["mean"], rtol=1e-9)
    rows = cache.rows_of([0, 2])
    latents = cache.latents_as_float32(FRONT, rows).reshape(-1, 48).astype(np.float64)
    split = cache.latent_summary(FRONT, [0, 2])
    assert split is not None and split["count"] == latents.shape[0]
    np.testing.assert_allclose(split["mean"], latents.mean(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(split["std"], latents.std(0), rtol=1e-6, atol=1e-9)
    adapter = FutureRTCAdapter.for_cache(
        cache, d_max=3, rollforward={"mode": "delta", "action_dims": [0, 1, 2]},
        cameras=[FRONT], episodes=[0, 2], tuples=state_tuples(cache, 3, [0, 2]),
    )  # fmt: skip
    norm = adapter.norm
    state = np.asarray(cache.state[rows], np.float64)
    np.testing.assert_allclose(norm.state_mean.numpy(), state.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm.latent_mean[0].numpy(), latents.mean(0), rtol=1e-5, atol=1e-6)
    everything = np.asarray(cache.stats()["state"]["mean"])
    assert not np.allclose(norm.state_mean.numpy(), everything, atol=1e-4)  # episode 1 left out


def _killed(self: object) -> None:
    """Stands in for CacheStore.finalize: the run dies after the last episode's marker."""
    raise RuntimeError("killed")


def _set_value(dataset: Path, copy: Path, key: str, row: int, dim: int, value: float) -> Path:
    """A copy of ``dataset`` whose column ``key`` holds ``value`` at ``[row, dim]``."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    if not copy.exists():
        shutil.copytree(dataset, copy)
    (path,) = sorted(copy.glob("data/*/*.parquet"))
    table = pq.read_table(path)
    column = table.column(key)
    values = np.asarray(column.to_pylist(), np.float32)
    values[row, dim] = value
    field = table.schema.field(key)
    changed = pa.array(values.tolist(), type=column.type)
    pq.write_table(table.set_column(table.schema.get_field_index(key), field, changed), path)
    return copy


def test_non_finite_state_or_action_is_refused_before_writing(dataset, tmp_path, capsys) -> None:
    bad = _set_value(dataset, tmp_path / "nan", "observation.state", 12 + 5, 2, float("nan"))
    _set_value(dataset, bad, "observation.state", 21 + 3, 0, float("inf"))
    out = tmp_path / "out" / "cache"
    argv = ["cache-latents", str(bad), "--encoder", "pixels", "--output", str(out)]
    err = _cli_error([*argv, "--no-progress"], capsys)
    assert "state ('observation.state') is nan at episode 1, frame 5, dimension 2" in err
    assert "2 values in 2 episodes" in err and "LeRobot's delete_episodes" in err
    assert not (tmp_path / "out").exists()
    bad_action = _set_value(dataset, tmp_path / "inf", "action", 3, 1, float("-inf"))
    argv = ["cache-latents", str(bad_action), "--encoder", "pixels", "--output", str(out)]
    err = _cli_error([*argv, "--no-progress"], capsys)
    assert "action ('action') is -inf at episode 0, frame 3, dimension 1" in err
    assert "1 value in 1 episode)" in err and not (tmp_path / "out").exists()


def test_state_and_action_keys_are_part_of_the_cache(tmp_path, monkeypatch, capsys) -> None:
    from frtc_data.cache.store import CacheStore

    square = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(5, 4), action_dim=4)
    out = tmp_path / "cache"
    argv = ["cache-latents", str(square), "--encoder", "pixels", "--output", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    manifest = read_manifest(out)
    assert (manifest.state_key, manifest.action_key) == ("observation.state", "action")
    swapped = ["--state-key", "action", "--action-key", "observation.state", "--no-progress"]
    capsys.readouterr()
    err = _cli_error([*argv, *swapped], capsys)
    assert "differs in: state key, action key" in err
    # an interrupted cache is refused too
    partial = tmp_path / "partial"
    with monkeypatch.context() as patch:
        patch.setattr(CacheStore, "finalize", _killed)
        with pytest.raises(RuntimeError, match="killed"):
            build_cache(CacheRequest(square, "pixels", partial, progress=False))
    request = CacheRequest(square, "pixels", partial, progress=False)
    request.state_key, request.action_key = "action", "observation.state"
    with pytest.raises(FrtcUserError, match=r"differs in: state key, action key"):
        build_cache(request)
    # a cache written before the keys were recorded reads as the default keys
    path = out / "manifest.json"
    data = json.loads(path.read_text())
    del data["state_key"], data["action_key"]
    path.write_text(json.dumps(data))
    assert LatentCache(out).manifest.state_key == "observation.state"
    assert main([*argv, "--no-progress"]) == 0
    assert "already complete (2 episodes)" in capsys.readouterr().out
    err = _cli_error([*argv, *swapped], capsys)
    assert "differs in: state key, action key" in err


def _camera_dataset(root: Path, cameras: dict[str, str], lengths: tuple[int, ...]) -> Path:
    """A LeRobot dataset whose cameras (feature key -> ``video`` | ``image``) are 32x32."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tests.fixtures.dataset_factory import synthetic_frame

    features: dict[str, dict] = {
        key: {"dtype": dtype, "shape": (32, 32, 3), "names": ["height", "width", "channels"]}
        for key, dtype in cameras.items()
    }
    features["observation.state"] = {"dtype": "float32", "shape": (2,), "names": ["s0", "s1"]}
    features["action"] = {"dtype": "float32", "shape": (2,), "names": ["a0", "a1"]}
    ds = LeRobotDataset.create(
        "frtc/cams", fps=10, features=features, root=root, use_videos=True,
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="h264"),
    )  # fmt: skip
    for episode, length in enumerate(lengths):
        for step in range(length):
            frame: dict = {
                k: synthetic_frame(32, 32, step, episode, i) for i, k in enumerate(cameras)
            }
            frame["observation.state"] = np.full(2, step, np.float32)
            frame["action"] = np.full(2, -step, np.float32)
            frame["task"] = "push the block"
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def test_image_backed_cameras_are_announced_or_refused(tmp_path, capsys) -> None:
    mixed = _camera_dataset(tmp_path / "ds", {FRONT: "video", WRIST: "image"}, (4, 3))
    capsys.readouterr()  # LeRobot's writer logs
    out = tmp_path / "pixels"
    argv = ["cache-latents", str(mixed), "--output", str(out), "--no-progress"]
    assert main([*argv, "--encoder", "pixels"]) == 0
    notice = capsys.readouterr().err.strip()
    assert len(notice.splitlines()) == 1 and f"skipping {WRIST} (stored as images" in notice
    assert f"caching {FRONT}" in notice and "--cameras" in notice
    assert LatentCache(out).cameras == [FRONT]
    torch.manual_seed(0)
    net = DemoEncoderNet(DemoEncoderConfig(cameras=[FRONT, WRIST], widths=[8, 8, 8], dim=8))
    checkpoint = save_demo_encoder(net, tmp_path / "enc")
    demo_out = tmp_path / "demo"
    argv = ["cache-latents", str(mixed), "--output", str(demo_out), "--no-progress"]
    err = _cli_error([*argv, "--encoder", "demo", "--checkpoint", str(checkpoint)], capsys)
    assert f"camera {WRIST} is stored as images in the dataset; the encoder needs it" in err
    assert not demo_out.exists()


def test_default_cameras_are_the_encoders_and_a_missing_one_is_refused(tmp_path, capsys) -> None:
    side = "observation.images.side"
    three = _camera_dataset(tmp_path / "ds3", {FRONT: "video", side: "video", WRIST: "video"}, (3,))
    front_only = _camera_dataset(tmp_path / "ds1", {FRONT: "video"}, (3,))
    capsys.readouterr()  # LeRobot's writer logs
    torch.manual_seed(0)
    net = DemoEncoderNet(DemoEncoderConfig(cameras=[FRONT, WRIST], widths=[8, 8, 8], dim=8))
    checkpoint = save_demo_encoder(net, tmp_path / "enc")
    demo = ["--encoder", "demo", "--checkpoint", str(checkpoint), "--no-progress"]
    out = tmp_path / "cache"
    assert main(["cache-latents", str(three), "--output", str(out), *demo]) == 0
    assert LatentCache(out).cameras == [FRONT, WRIST]
    assert f"skipping {side} (the encoder reads only" in capsys.readouterr().err
    refused = tmp_path / "refused"
    err = _cli_error(["cache-latents", str(front_only), "--output", str(refused), *demo], capsys)
    assert f"the encoder reads camera(s) {WRIST}, which dataset" in err and FRONT in err
    assert not refused.exists()


def test_small_mistakes_are_clear_and_write_nothing(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    base = ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out)]
    err = _cli_error([*base, "--state-key", "action", "--no-progress"], capsys)
    assert "--state-key and --action-key are both 'action'" in err and not out.exists()
    single = _camera_dataset(tmp_path / "ds", {"observation.image": "video"}, (3,))
    capsys.readouterr()
    argv = ["cache-latents", str(single), "--encoder", "pixels", "--output", str(out)]
    err = _cli_error([*argv, "--cameras", "image", "--no-progress"], capsys)
    assert err.count("'observation.image'") == 1 and "did you mean" in err


def test_an_interrupted_cache_counts_its_missing_episodes(dataset, tmp_path, monkeypatch) -> None:
    from frtc_data.cache.store import PROGRESS_DIR, CacheStore

    out = tmp_path / "cache"
    with monkeypatch.context() as patch:
        patch.setattr(CacheStore, "finalize", _killed)
        with pytest.raises(RuntimeError, match="killed"):
            build_cache(CacheRequest(dataset, "pixels", out, cameras=["wrist"], progress=False))
    with pytest.raises(FrtcUserError, match=r"incomplete \(every episode is written, not final"):
        LatentCache(out)
    (out / PROGRESS_DIR / "episode-000001.npz").unlink()
    with pytest.raises(
        FrtcUserError, match=r"incomplete \(1 of 3 episodes missing, e\.g\. \[1\]\)"
    ):
        LatentCache(out)
