"""What ``cache-latents`` reads from a local LeRobot v3 dataset: episodes, videos, columns.

Episode and video locations come from LeRobot's own metadata reader
(:class:`~lerobot.datasets.dataset_metadata.LeRobotDatasetMetadata`); state and action
columns are read straight from the data parquet files with pyarrow.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from frtc_data.errors import FrtcUserError, did_you_mean

CAMERA_PREFIX = "observation.images."


@dataclass(frozen=True)
class VideoSpan:
    """Where one episode of one camera lives: ``[from_ts, to_ts)`` seconds of ``path``."""

    path: Path
    from_ts: float
    to_ts: float


@dataclass(frozen=True)
class SourceEpisode:
    """One dataset episode: global frame rows ``[start, start + length)``."""

    index: int
    start: int
    length: int
    videos: dict[str, VideoSpan]  # camera key -> span


class DatasetSource:
    """A local LeRobot v3 dataset opened for caching (read-only)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not (self.root / "meta" / "info.json").is_file():
            raise FrtcUserError(
                f"{self.root} is not a LeRobot v3 dataset (no meta/info.json): pass the dataset's "
                "root folder (e.g. the output of 'frtc-data convert')"
            )
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        logging.getLogger("lerobot").setLevel(logging.WARNING)
        self.meta = LeRobotDatasetMetadata(f"local/{self.root.name}", root=self.root)
        self.fps = float(self.meta.fps)
        self.features: dict[str, dict] = dict(self.meta.features)
        self.camera_keys = [k for k in self.meta.video_keys if k not in self.meta.depth_keys]
        image_keys = [k for k, f in self.features.items() if f.get("dtype") == "image"]
        # RGB cameras stored as images: never cached
        self.image_camera_keys = [k for k in image_keys if k not in self.meta.depth_keys]
        self.episodes = self._load_episodes()

    def _load_episodes(self) -> list[SourceEpisode]:
        table = self.meta.episodes
        if table is None or len(table) == 0:
            raise FrtcUserError(f"dataset {self.root} has no episodes")
        columns = table.to_dict()
        episodes = []
        for row in range(len(table)):
            videos = {}
            for key in self.camera_keys:
                chunk = columns[f"videos/{key}/chunk_index"][row]
                file = columns[f"videos/{key}/file_index"][row]
                rel = self.meta.video_path.format(video_key=key, chunk_index=chunk, file_index=file)
                videos[key] = VideoSpan(
                    path=self.root / rel,
                    from_ts=float(columns[f"videos/{key}/from_timestamp"][row]),
                    to_ts=float(columns[f"videos/{key}/to_timestamp"][row]),
                )
            start = int(columns["dataset_from_index"][row])
            stop = int(columns["dataset_to_index"][row])
            episodes.append(
                SourceEpisode(int(columns["episode_index"][row]), start, stop - start, videos)
            )
        episodes.sort(key=lambda e: e.start)
        return episodes

    @property
    def num_frames(self) -> int:
        """Frames over all episodes."""
        return sum(e.length for e in self.episodes)

    def resolve_cameras(self, names: list[str] | None) -> list[str]:
        """Feature keys of the requested cameras (``front`` or ``observation.images.front``);
        default: every RGB video camera (:attr:`image_camera_keys` are left out)."""
        if not names:
            if not self.camera_keys:
                images = f" ({', '.join(self.image_camera_keys)} stored as images)"
                raise FrtcUserError(
                    f"dataset {self.root} has no RGB video cameras to encode"
                    + (images if self.image_camera_keys else "")
                    + ": only video cameras can be cached"
                )
            return list(self.camera_keys)
        keys = []
        for name in names:
            key = name if name in self.features else CAMERA_PREFIX + name
            if key not in self.camera_keys:
                if key in self.features and self.features[key].get("dtype") == "image":
                    reason = "is stored as images, not video (only video cameras can be cached)"
                elif key in self.meta.depth_keys:
                    reason = "is a depth camera (encoders take RGB frames)"
                else:
                    short = [k.removeprefix(CAMERA_PREFIX) for k in self.camera_keys]
                    hint = did_you_mean(name, dict.fromkeys([*short, *self.camera_keys]))
                    reason = "is not a camera of the dataset" + hint
                raise FrtcUserError(
                    f"camera '{name}' {reason}; cameras: {', '.join(self.camera_keys) or 'none'}"
                )
            keys.append(key)
        return keys

    def tasks(self) -> list[str]:
        """The dataset's instructions by ``task_index`` (``meta/tasks``; gaps are "")."""
        table = self.meta.tasks
        if table is None or len(table) == 0:
            return [""]
        pairs = zip(table.index, table["task_index"], strict=True)
        by_index = {int(i): str(task) for task, i in pairs}
        return [by_index.get(i, "") for i in range(max(by_index) + 1)]

    def feature_dim(self, key: str) -> int:
        """Width of a 1-D float feature (``observation.state``, ``action``)."""
        if key not in self.features:
            raise FrtcUserError(
                f"dataset {self.root} has no feature '{key}'{did_you_mean(key, self.features)}"
            )
        shape = self.features[key]["shape"]
        return int(np.prod(shape))

    def read_columns(self, keys: list[str]) -> dict[str, np.ndarray]:
        """Columns of every frame in dataset order: vectors ``[N, dim]`` float32, else ``[N]``."""
        files = sorted((self.root / "data").glob("*/*.parquet"))
        if not files:
            raise FrtcUserError(f"dataset {self.root} has no data parquet files under data/")
        wanted = list(dict.fromkeys([*keys, "index"]))  # a field read twice is a pyarrow error
        tables = [pq.read_table(f, columns=wanted) for f in files]
        table = pa.concat_tables(tables).sort_by("index")
        n = table.num_rows
        if n != self.num_frames or not np.array_equal(
            table.column("index").to_numpy(), np.arange(n)
        ):
            raise FrtcUserError(
                f"dataset {self.root}: data files hold {n} frames but the episodes metadata "
                f"lists {self.num_frames}; the dataset is incomplete or corrupt"
            )
        return {key: _column_array(table.column(key), n) for key in keys}


def _column_array(column: pa.ChunkedArray, n: int) -> np.ndarray:
    """A parquet column as numpy: list columns become ``[n, dim]`` float32."""
    array = column.combine_chunks()
    if pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type):
        flat = array.flatten().to_numpy(zero_copy_only=False)
        return flat.astype(np.float32).reshape(n, -1)
    return array.to_numpy(zero_copy_only=False)
