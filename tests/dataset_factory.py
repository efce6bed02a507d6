"""Factory for tiny LeRobot v3 datasets with video cameras, written by LeRobot's own writer.

Use from any test (``tests/`` is on ``sys.path`` under pytest)::

    from dataset_factory import make_lerobot_dataset

    root = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(12, 9))

Frames show a coloured square moving across a gradient (so encoders see structure and the
video codec has real motion to compress); state and action are smooth curves. Everything is
a deterministic function of ``seed``. Camera ``name`` becomes feature
``observation.images.<name>``; state is ``observation.state`` and action ``action``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

CAMERA_PREFIX = "observation.images."


def synthetic_frame(height: int, width: int, step: int, episode: int, camera: int) -> np.ndarray:
    """Deterministic uint8 ``[H, W, 3]`` frame: gradient background + a moving square."""
    ys, xs = np.mgrid[0:height, 0:width]
    frame = np.empty((height, width, 3), np.uint8)
    frame[..., 0] = (xs * 255 // max(width - 1, 1)).astype(np.uint8)
    frame[..., 1] = (ys * 255 // max(height - 1, 1)).astype(np.uint8)
    frame[..., 2] = (40 * episode + 70 * camera) % 256
    side = max(height // 4, 2)
    top = (step * 3 + 5 * episode) % max(height - side, 1)
    left = (step * 5 + 7 * episode + 11 * camera) % max(width - side, 1)
    frame[top : top + side, left : left + side] = (250, 30 + 20 * camera, 60)
    return frame


def make_lerobot_dataset(
    root: Path,
    *,
    episode_lengths: Sequence[int] = (12, 9, 15),
    cameras: dict[str, tuple[int, int]] | None = None,
    state_dim: int = 4,
    action_dim: int = 3,
    fps: int = 10,
    seed: int = 0,
    vcodec: str = "h264",
    repo_id: str = "frtc/tiny",
    tasks: Sequence[str] | None = None,
) -> Path:
    """Write a LeRobot v3 dataset under ``root`` (which must not exist) and return ``root``.

    Args:
        episode_lengths: frames per episode.
        cameras: camera name -> (height, width); default one 48x64 camera ``front``.
        state_dim, action_dim: widths of ``observation.state`` and ``action`` (float32).
        vcodec: LeRobot video codec (``h264`` is fast; LeRobot's default is ``libsvtav1``).
        tasks: the instruction of each episode (default: "push the block" for all).
    """
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cameras = {"front": (48, 64)} if cameras is None else cameras
    features: dict[str, dict] = {
        CAMERA_PREFIX + name: {
            "dtype": "video",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
        for name, (h, w) in cameras.items()
    }
    features["observation.state"] = {
        "dtype": "float32",
        "shape": (state_dim,),
        "names": [f"s{i}" for i in range(state_dim)],
    }
    features["action"] = {
        "dtype": "float32",
        "shape": (action_dim,),
        "names": [f"a{i}" for i in range(action_dim)],
    }
    dataset = LeRobotDataset.create(
        repo_id,
        fps=fps,
        features=features,
        root=root,
        use_videos=True,
        video_backend="pyav",
        rgb_encoder=RGBEncoderConfig(vcodec=vcodec),
    )
    rng = np.random.default_rng(seed)
    for episode, length in enumerate(episode_lengths):
        phase = rng.uniform(0, 2 * np.pi, size=max(state_dim, action_dim))
        for step in range(length):
            t = step / fps
            frame: dict = {
                CAMERA_PREFIX + name: synthetic_frame(h, w, step, episode, cam)
                for cam, (name, (h, w)) in enumerate(cameras.items())
            }
            frame["observation.state"] = np.sin(t + phase[:state_dim]).astype(np.float32)
            frame["action"] = np.cos(t + phase[:action_dim]).astype(np.float32)
            frame["task"] = "push the block" if tasks is None else tasks[episode]
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return Path(root)


@pytest.fixture(scope="session")
def tiny_lerobot_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A shared read-only dataset: 3 episodes (12, 9, 15 frames), one 48x64 camera."""
    return make_lerobot_dataset(tmp_path_factory.mktemp("tiny-lerobot") / "ds")
