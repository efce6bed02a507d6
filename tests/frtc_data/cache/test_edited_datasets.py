"""`cache-latents` on LeRobot v3 datasets that recorders and editing tools left irregular.

Each dataset starts as one LeRobot wrote (three episodes sharing one h264 file) and is then
changed the way others leave it: a recorder dropped a frame of an episode (LeRobot places
the next episode after the real video duration), a tool removed an episode without
renumbering the frame indices, or the output lies under a file size limit. The cache must
hold each (episode, frame)'s own frame, checked against decoding the video here, or refuse
with one line that names the problem and the fix.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import shutil
import subprocess
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import torch

from frtc_data.cache.format import LatentCache
from frtc_data.cache.source import DatasetSource
from frtc_data.cli.main import main
from frtc_data.encoders.pixels import PixelsEncoder
from frtc_data.sampler import DelaySampler
from tests.fixtures.dataset_factory import make_lerobot_dataset

FRONT = "observation.images.front"
LENGTHS = (6, 4, 5)
FPS = 10


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = make_lerobot_dataset(
        tmp_path_factory.mktemp("edited") / "ds", episode_lengths=LENGTHS, fps=FPS
    )
    assert len(list(root.glob("videos/*/*/*.mp4"))) == 1  # the episodes share one file
    return root


def _argv(dataset: Path, out: Path) -> list[str]:
    return ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out),
            "--no-progress", "--device", "cpu"]  # fmt: skip


def _error(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("frtc-data: error: "), lines
    return lines[0]


def _decoded(video: Path) -> list[tuple[float, np.ndarray]]:
    """Every frame of ``video``: (seconds, uint8 [H, W, 3])."""
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        return [
            (float(f.pts * stream.time_base), f.to_ndarray(format="rgb24"))
            for f in container.decode(stream)
        ]


def _rewrite(video: Path, frames: list[np.ndarray], start: int = 0) -> None:
    """Replace ``video`` by ``frames`` at FPS (h264, frame ``i`` at ``(start + i) / FPS`` s)."""
    time_base = Fraction(1, FPS * 512)
    with av.open(str(video), "w") as container:
        stream = container.add_stream("h264", rate=FPS)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt, stream.time_base = "yuv420p", time_base
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts, frame.time_base = (start + i) * 512, time_base
            container.mux(stream.encode(frame))
        container.mux(stream.encode())


def _edit_episodes(root: Path, edit) -> None:
    """Apply ``edit(table) -> table`` to every meta/episodes parquet file of ``root``."""
    for path in root.glob("meta/episodes/*/*.parquet"):
        pq.write_table(edit(pq.read_table(path)), path)


def _shift(table: pa.Table, column: str, first: int, seconds: float) -> pa.Table:
    """``column`` + ``seconds`` from row ``first`` on."""
    values = table.column(column).to_numpy().copy()
    values[first:] += seconds
    return table.set_column(table.schema.get_field_index(column), column, pa.array(values))


def _expected(dataset: Path, episode: int, frame: int) -> np.ndarray:
    """The pixels latents ``[1, T, D]`` of the frame at ``from_timestamp + frame / FPS``."""
    table = pq.read_table(next(dataset.glob("meta/episodes/*/*.parquet"))).to_pylist()
    row = next(r for r in table if r["episode_index"] == episode)
    video = next(dataset.glob("videos/*/*/*.mp4"))
    frames = _decoded(video)
    t = row[f"videos/{FRONT}/from_timestamp"] + frame / FPS
    rgb = min(frames, key=lambda f: abs(f[0] - t))[1]
    return PixelsEncoder().encode(torch.from_numpy(rgb.copy())[None], FRONT).numpy()


def _assert_own_frames(cache: LatentCache, dataset: Path) -> None:
    """Every cache row holds the latents of its own (episode, frame)."""
    pairs = zip(cache.episode_index, cache.frame_index, strict=True)
    for row, (episode, frame) in enumerate(pairs):
        got = cache.latents_as_float32(FRONT, np.array([row]))
        np.testing.assert_allclose(got, _expected(dataset, int(episode), int(frame)), atol=2e-3)


def test_an_episode_video_a_frame_short_in_a_shared_file_is_refused(
    dataset, tmp_path, capsys
) -> None:
    # a recorder dropped episode 0's last frame; LeRobot starts episode 1 at the real duration
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    video = next(copy.glob("videos/*/*/*.mp4"))
    frames = [rgb for _, rgb in _decoded(video)]
    del frames[LENGTHS[0] - 1]
    _rewrite(video, frames)
    _edit_episodes(copy, lambda t: _shift(t, f"videos/{FRONT}/to_timestamp", 0, -1 / FPS))
    _edit_episodes(copy, lambda t: _shift(t, f"videos/{FRONT}/from_timestamp", 1, -1 / FPS))
    out = tmp_path / "cache"
    # before: exit 0, episode 0's frame 5 held episode 1's first frame
    err = _error(_argv(copy, out), capsys)
    assert f"episode 0 has {LENGTHS[0]} frames but its {FRONT} video holds {LENGTHS[0] - 1}" in err
    assert "where episode 1 begins" in err
    assert '--operation.type delete_episodes --operation.episode_indices "[0]"' in err
    assert not out.exists()


def test_a_video_a_frame_long_in_a_shared_file_gives_each_episode_its_frames(
    dataset, tmp_path
) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    video = next(copy.glob("videos/*/*/*.mp4"))
    frames = [rgb for _, rgb in _decoded(video)]
    frames.insert(LENGTHS[0], frames[LENGTHS[0] - 1])  # one frame more at episode 0's end
    _rewrite(video, frames)
    _edit_episodes(copy, lambda t: _shift(t, f"videos/{FRONT}/to_timestamp", 0, 1 / FPS))
    _edit_episodes(copy, lambda t: _shift(t, f"videos/{FRONT}/from_timestamp", 1, 1 / FPS))
    out = tmp_path / "cache"
    assert main(_argv(copy, out)) == 0
    cache = LatentCache(out)
    for row, (episode, frame) in enumerate(
        zip(cache.episode_index, cache.frame_index, strict=True)
    ):
        got = cache.latents_as_float32(FRONT, np.array([row]))
        np.testing.assert_allclose(got, _expected(copy, int(episode), int(frame)), atol=2e-3)


def test_a_video_that_starts_late_names_its_first_frame_time(dataset, tmp_path, capsys) -> None:
    # another tool kept the recorder's clock: the file's first frame is at 5 s, not 0 s
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    video = next(copy.glob("videos/*/*/*.mp4"))
    _rewrite(video, [rgb for _, rgb in _decoded(video)], start=5 * FPS)
    err = _error(_argv(copy, tmp_path / "cache"), capsys)
    assert f"video {video} has no frame at 0.0000 s" in err
    # before: only "the video is missing frames"
    assert "the next one is at 5.0000 s" in err and "not 0.1 s apart (the dataset's 10 fps)" in err


def test_episodes_removed_without_renumbering_are_cached(dataset, tmp_path, capsys) -> None:
    # a tool removed episode 1 from meta/episodes only, then from the data files too, leaving
    # frame indices 0-5 and 10-14 and episode indices 0 and 2
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    _edit_episodes(copy, lambda t: t.filter(pc.not_equal(t.column("episode_index"), 1)))
    info = json.loads((copy / "meta/info.json").read_text())
    info.update(total_episodes=2, total_frames=LENGTHS[0] + LENGTHS[2])
    (copy / "meta/info.json").write_text(json.dumps(info))
    out = tmp_path / "cache"
    capsys.readouterr()
    # before: "data files hold 15 frames but the episodes metadata lists 11"
    assert main(_argv(copy, out)) == 0
    assert "leaving out the 4 frames of episode(s) 1 in the data files" in capsys.readouterr().err
    assert LatentCache(out).episode_index.tolist() == [0] * LENGTHS[0] + [2] * LENGTHS[2]
    for path in copy.glob("data/*/*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table.filter(pc.not_equal(table.column("episode_index"), 1)), path)
    shutil.rmtree(out)
    # before: "data files hold 11 frames but the episodes metadata lists 11"
    assert main(_argv(copy, out)) == 0
    cache = LatentCache(out)
    assert cache.episode_index.tolist() == [0] * LENGTHS[0] + [2] * LENGTHS[2]
    assert cache.frame_index.tolist() == [*range(LENGTHS[0]), *range(LENGTHS[2])]
    for row, (episode, frame) in enumerate(
        zip(cache.episode_index, cache.frame_index, strict=True)
    ):
        got = cache.latents_as_float32(FRONT, np.array([row]))
        np.testing.assert_allclose(got, _expected(copy, int(episode), int(frame)), atol=2e-3)
    batch = DelaySampler(cache, d_max=1, chunk_size=2).batch(16)
    assert set(batch["episode_index"].tolist()) <= {0, 2}


def test_a_listed_episode_without_its_rows_is_named(dataset, tmp_path, capsys) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    for path in copy.glob("data/*/*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table.filter(pc.not_equal(table.column("index"), 7)), path)
    err = _error(_argv(copy, tmp_path / "cache"), capsys)
    assert "episode 1 lists frames 6 to 9 (meta/episodes) but the data files hold 3 of its 4" in err


def test_a_file_size_limit_is_one_line_and_a_rerun_completes(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "cache"
    DatasetSource(dataset)  # LeRobot's metadata cache files are written before the limit
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, hard))  # `ulimit -f 40` (Python: EFBIG)
    try:
        # before: a traceback ending in "OSError: [Errno 27] File too large"
        err = _error(_argv(dataset, out), capsys)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert "would pass the size limit for one file (File too large)" in err
    assert "'ulimit -f unlimited'" in err and "run the same command again" in err
    with pytest.raises(Exception, match=r"no manifest\.json yet"):
        LatentCache(out)  # nothing half-written looks like a cache
    assert main(_argv(dataset, out)) == 0
    assert LatentCache(out).episode_index.tolist() == [0] * 6 + [1] * 4 + [2] * 5


@contextlib.contextmanager
def _read_only(folder: Path) -> Iterator[Path]:
    """``folder`` seen read-only: a read-only bind mount as root (root ignores modes), else
    mode 0555; skips where neither takes effect."""
    view = folder.with_name(folder.name + "-ro")
    view.mkdir()
    if os.geteuid() == 0:
        mounted = subprocess.run(["mount", "--bind", "-o", "ro", folder, view], check=False)
        if mounted.returncode != 0:
            pytest.skip("root without mount: no read-only folder to test with")
        try:
            yield view
        finally:
            subprocess.run(["umount", view], check=True)
        return
    view.rmdir()
    folder.chmod(0o555)
    try:
        yield folder
    finally:
        folder.chmod(0o755)


def test_a_read_only_output_is_one_line_and_a_complete_one_is_only_read(
    dataset, tmp_path, capsys
) -> None:
    out = tmp_path / "cache"
    assert main(_argv(dataset, out)) == 0
    before = sorted(p.name for p in out.rglob("*"))
    capsys.readouterr()
    with _read_only(out) as view:
        # before: a traceback ending in "OSError: [Errno 30] Read-only file system"
        assert main(_argv(dataset, view)) == 0
        assert "already complete (3 episodes)" in capsys.readouterr().out
        err = _error(_argv(dataset, view / "other"), capsys)
        assert f"--output {view / 'other'} cannot be written (" in err
        assert "choose a folder you can write to" in err
    assert sorted(p.name for p in out.rglob("*")) == before
