"""`cache-latents` on inputs a user brings: a camera named twice, a camera given as the state
or action, and a cache folder damaged between two runs (a latent file lost, a marker emptied).

Each failure is one line with exit status 2 and leaves the folder as it was; a marker that
cannot be read is encoded again, to the bytes of a fresh build.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from frtc_data.cache.build import CacheRequest, build_cache
from frtc_data.cache.format import LatentCache
from frtc_data.cache.store import PROGRESS_DIR, CacheStore
from frtc_data.cli.main import main
from frtc_data.encoders.base import build_encoder
from tests.fixtures.dataset_factory import make_lerobot_dataset

FRONT = "observation.images.front"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("s27-ds") / "ds"
    return make_lerobot_dataset(
        root, episode_lengths=(3, 2, 4), cameras={"front": (16, 16), "wrist": (16, 24)}
    )


def _cli_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _cache_latents(dataset: Path, out: Path, *extra: str) -> list[str]:
    return ["cache-latents", str(dataset), "--encoder", "pixels", "--output", str(out), *extra]


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _interrupted(dataset: Path, out: Path, monkeypatch: pytest.MonkeyPatch, keep: int) -> None:
    """A run stopped (Ctrl-C) after ``keep`` episodes were marked complete."""
    mark = CacheStore.mark_complete
    marked: list[int] = []

    def stop_after(self: CacheStore, episode) -> None:  # type: ignore[no-untyped-def]
        if len(marked) == keep:
            raise KeyboardInterrupt
        marked.append(episode.index)
        mark(self, episode)

    with monkeypatch.context() as patch:
        patch.setattr(CacheStore, "mark_complete", stop_after)
        with pytest.raises(KeyboardInterrupt):
            build_cache(CacheRequest(dataset, "pixels", out, progress=False))
    assert len(list((out / PROGRESS_DIR).glob("episode-*.npz"))) == keep


def test_a_camera_named_twice_is_refused_before_writing(dataset, tmp_path, capsys) -> None:
    # before: its latents were written twice into one file and the episode's marker crashed
    # with a KeyError traceback, leaving a half-written folder
    out = tmp_path / "cache"
    err = _cli_error(_cache_latents(dataset, out, "--cameras", "front", "wrist", FRONT), capsys)
    assert f"camera {FRONT} is named twice ('front' and '{FRONT}')" in err
    err = _cli_error(_cache_latents(dataset, out, "--cameras", "wrist", "wrist"), capsys)
    assert "named twice ('wrist' twice)" in err
    assert not out.exists()


@pytest.mark.parametrize("flag", ["--state-key", "--action-key"])
def test_a_camera_given_as_state_or_action_is_named(dataset, tmp_path, capsys, flag) -> None:
    # before: "data file ... cannot be read (No match for FieldRef...): the dataset is corrupt"
    out = tmp_path / "cache"
    err = _cli_error(_cache_latents(dataset, out, flag, FRONT), capsys)
    assert f"feature '{FRONT}' of dataset {dataset} is a video camera, not a vector" in err
    assert "observation.state, action" in err and "corrupt" not in err
    assert not out.exists()


def test_a_resume_into_a_cache_with_a_lost_latent_file_is_refused(
    dataset, tmp_path, monkeypatch, capsys
) -> None:
    # before: a FileNotFoundError traceback (unfinished cache), "already complete" (finished)
    out = tmp_path / "cache"
    _interrupted(dataset, out, monkeypatch, keep=1)
    (out / "latents" / "observation.images.wrist.npy").unlink()
    before = _tree(out)
    err = _cli_error(_cache_latents(dataset, out), capsys)
    assert "latents/observation.images.wrist.npy is missing" in err and "delete the folder" in err
    assert _tree(out) == before

    done = tmp_path / "done"
    build_cache(CacheRequest(dataset, "pixels", done, progress=False))
    latents = done / "latents" / f"{FRONT}.npy"
    latents.write_bytes(latents.read_bytes()[:200])  # an interrupted copy
    err = _cli_error(_cache_latents(dataset, done), capsys)
    assert f"latents/{FRONT}.npy is unreadable" in err and "damaged" in err


def test_an_unreadable_completion_marker_is_encoded_again(
    dataset, tmp_path, monkeypatch, capsys
) -> None:
    # before: every rerun ended in an EOFError traceback while cache-info said "rerun
    # cache-latents to finish"
    reference = tmp_path / "reference"
    build_cache(CacheRequest(dataset, "pixels", reference, progress=False))
    out = tmp_path / "cache"
    _interrupted(dataset, out, monkeypatch, keep=2)
    (out / PROGRESS_DIR / "episode-000001.npz").write_bytes(b"")  # a power cut, say
    capsys.readouterr()
    report = build_cache(CacheRequest(dataset, "pixels", out, progress=False))
    assert "encoding episode(s) 1 again" in capsys.readouterr().err
    assert report.episodes_skipped == 1 and report.episodes_encoded == 2
    assert _tree(out) == _tree(reference)
    np.testing.assert_array_equal(
        LatentCache(out).latents[FRONT], np.load(reference / "latents" / f"{FRONT}.npy")
    )


def _rewrite_at_double_rate(video: Path, frames: np.ndarray, fps: int) -> None:
    """Re-encode ``video`` at ``2 * fps`` (lossless): frame ``i`` at ``i / fps`` as before, a
    black frame half a frame later."""
    import av

    with av.open(str(video), "w") as out:
        stream = out.add_stream("libx264", rate=2 * fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = "yuv444p"
        stream.options = {"qp": "0", "g": "4", "bframes": "0"}
        for frame in frames:
            for image in (frame, np.zeros_like(frame)):
                packet = stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24"))
                out.mux(packet)
        out.mux(stream.encode())


def test_a_video_at_twice_the_dataset_fps_gives_the_frames_lerobot_reads(tmp_path) -> None:
    # before: frame k was the first frame within half a frame of k / fps: the black frames in
    # between were cached for some k (silently wrong latents)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = make_lerobot_dataset(
        tmp_path / "ds", episode_lengths=(3, 4), cameras={"front": (16, 16)}, fps=10
    )
    reader = LeRobotDataset("frtc/tiny", root=root, video_backend="pyav", return_uint8=True)
    before = np.stack([reader[i][FRONT].permute(1, 2, 0).numpy() for i in range(len(reader))])
    (video,) = root.glob("videos/*/*/*.mp4")
    _rewrite_at_double_rate(video, before, fps=10)
    reader = LeRobotDataset("frtc/tiny", root=root, video_backend="pyav", return_uint8=True)
    frames = torch.stack([reader[i][FRONT].permute(1, 2, 0) for i in range(len(reader))])
    assert (frames.float().mean((1, 2, 3)) > 50).all()  # LeRobot reads none of the black ones
    out = tmp_path / "cache"
    build_cache(CacheRequest(root, "pixels", out, progress=False))
    expected = build_encoder("pixels").encode(frames, FRONT).to(torch.float16).numpy()
    np.testing.assert_array_equal(LatentCache(out).latents[FRONT], expected)
