"""What ``cache-latents`` reads from a local LeRobot v3 dataset: episodes, videos, columns.

Episode and video locations come from LeRobot's own metadata reader
(:class:`~lerobot.datasets.dataset_metadata.LeRobotDatasetMetadata`); state and action
columns are read straight from the data parquet files with pyarrow.
"""

from __future__ import annotations

import itertools
import json
import logging
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from frtc_data.errors import FrtcUserError, did_you_mean, one_line

CAMERA_PREFIX = "observation.images."
INFO = "meta/info.json"
EPISODES = "meta/episodes/*/*.parquet"  # LeRobot v3: meta/episodes/chunk-XXX/file-XXX
TASKS = "meta/tasks.parquet"
# feature dtypes that are not numbers in the data parquet files (never a state or action)
NOT_NUMERIC = {"video": "a video camera", "image": "an image camera", "string": "text"}
# the numeric columns every LeRobot dataset has (never what a user means by state or action)
BOOKKEEPING = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


@dataclass(frozen=True)
class VideoSpan:
    """Where one episode of one camera lives: ``[from_ts, to_ts)`` seconds of ``path``."""

    path: Path
    from_ts: float
    to_ts: float


@dataclass(frozen=True)
class SourceEpisode:
    """One dataset episode: rows ``[start, start + length)`` of the dataset's frames in order
    (of :meth:`DatasetSource.read_columns`), which are frames ``[first_index, first_index +
    length)`` by their ``index`` column (the same unless a tool left gaps in it)."""

    index: int
    start: int
    length: int
    videos: dict[str, VideoSpan]  # camera key -> span
    first_index: int | None = None  # None: ``start``

    @property
    def frame_indices(self) -> np.ndarray:
        """The ``index`` values of the episode's frames ``[length]``."""
        first = self.start if self.first_index is None else self.first_index
        return np.arange(first, first + self.length)


class DatasetSource:
    """A local LeRobot v3 dataset opened for caching (read-only)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        check_layout(self.root)
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        logging.getLogger("lerobot").setLevel(logging.WARNING)
        try:
            self.meta = LeRobotDatasetMetadata(f"local/{self.root.name}", root=self.root)
        except (pa.ArrowException, OSError, ValueError, TypeError) as err:
            raise FrtcUserError(
                f"dataset {self.root}: LeRobot cannot read its metadata ({one_line(err)}): "
                "the dataset is corrupt or was not finalised (LeRobotDataset.finalize()); "
                "re-create or re-download it"
            ) from err
        self.fps = float(self.meta.fps)
        self.features: dict[str, dict] = dict(self.meta.features)
        self.camera_keys = [k for k in self.meta.video_keys if k not in self.meta.depth_keys]
        image_keys = [k for k, f in self.features.items() if f.get("dtype") == "image"]
        # RGB cameras stored as images: never cached
        self.image_camera_keys = [k for k in image_keys if k not in self.meta.depth_keys]
        self.episodes = self._load_episodes()
        self.unlisted_frames = 0  # data rows of episodes meta/episodes does not list
        self.unlisted_episodes: list[int] = []  # (both known after read_columns)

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
            first = int(columns["dataset_from_index"][row])
            stop = int(columns["dataset_to_index"][row])
            index = int(columns["episode_index"][row])
            episodes.append(SourceEpisode(index, first, stop - first, videos, first))
        episodes.sort(key=lambda e: e.start)
        starts = np.cumsum([0] + [e.length for e in episodes])  # the rows without gaps
        return [replace(e, start=int(s)) for e, s in zip(episodes, starts, strict=False)]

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
                    + (
                        f"; {to_video_hint(self.root, self.meta.video_keys)}"
                        if self.image_camera_keys
                        else ""
                    )
                )
            return list(self.camera_keys)
        keys: list[str] = []
        for name in names:
            key = name if name in self.features else CAMERA_PREFIX + name
            if key not in self.camera_keys:
                if key in self.features and self.features[key].get("dtype") == "image":
                    reason = (
                        "is stored as images, not video (only video cameras can be cached; "
                        f"{to_video_hint(self.root, self.meta.video_keys)})"
                    )
                elif key in self.meta.depth_keys:
                    reason = "is a depth camera (encoders take RGB frames)"
                else:
                    short = [k.removeprefix(CAMERA_PREFIX) for k in self.camera_keys]
                    hint = did_you_mean(name, dict.fromkeys([*short, *self.camera_keys]))
                    reason = "is not a camera of the dataset" + hint
                raise FrtcUserError(
                    f"camera '{name}' {reason}; cameras: {', '.join(self.camera_keys) or 'none'}"
                )
            if key in keys:  # its latents would be written twice into one file
                first = names[keys.index(key)]
                twice = f"'{name}' twice" if first == name else f"'{first}' and '{name}'"
                raise FrtcUserError(f"camera {key} is named twice ({twice}): name each camera once")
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

    def feature_dim(self, key: str, flag: str = "") -> int:
        """Width of a 1-D float feature (``observation.state``, ``action``); ``flag``: the
        option that names it (``--state-key``), for the error when the dataset lacks it."""
        numeric = [k for k, f in self.features.items() if f.get("dtype") not in NOT_NUMERIC]
        if key not in self.features:
            own = [k for k in numeric if k not in BOOKKEEPING]
            fix = f": name one of its features with {flag} ({', '.join(own[:6]) or 'none'})"
            raise FrtcUserError(
                f"dataset {self.root} has no feature '{key}'{did_you_mean(key, own)}"
                + (fix if flag else "")
            )
        kind = NOT_NUMERIC.get(str(self.features[key].get("dtype")))
        if kind is not None:
            raise FrtcUserError(
                f"feature '{key}' of dataset {self.root} is {kind}, not a vector of numbers: "
                f"name a numeric feature ({', '.join(numeric[:6]) or 'none'})"
            )
        shape = self.features[key]["shape"]
        return int(np.prod(shape))

    def read_columns(self, keys: list[str]) -> dict[str, np.ndarray]:
        """Columns of every frame of the listed episodes in dataset order (row ``e.start + k``
        is frame ``k`` of episode ``e``): vectors ``[N, dim]`` float32, else ``[N]``.

        Rows are matched to episodes by their ``index`` (global frame number), which need not
        be contiguous: a tool that removes episodes may leave gaps. Rows of episodes that
        ``meta/episodes`` does not list are left out (counted in :attr:`unlisted_frames`).
        """
        files = sorted((self.root / "data").glob("*/*.parquet"))
        if not files:
            raise FrtcUserError(f"dataset {self.root} has no data parquet files under data/")
        wanted = list(dict.fromkeys([*keys, "index", "episode_index"]))  # once each for pyarrow
        tables = [_read_table(f, wanted) for f in files]
        table = pa.concat_tables(tables).sort_by("index")
        positions = self._episode_rows(table.column("index").to_numpy())
        self.unlisted_frames = table.num_rows - len(positions)
        self.unlisted_episodes = sorted(
            set(table.column("episode_index").to_pylist()) - {e.index for e in self.episodes}
        )
        table = table.take(positions)
        n = table.num_rows
        for key in keys:
            if table.column(key).null_count:  # a list column would not reshape to [N, dim]
                raise FrtcUserError(self._missing_values(table, key))
        return {key: _column_array(table.column(key), n) for key in keys}

    def _episode_rows(self, index: np.ndarray) -> np.ndarray:
        """Positions in the sorted ``index`` column ``[rows]`` of every episode's frames, in
        episode order ``[N]``; a frame the data files lack, or hold twice, is refused."""
        repeated = index[1:][np.diff(index) == 0]
        if len(repeated):
            raise FrtcUserError(
                f"dataset {self.root}: the data files hold frame index {int(repeated[0])} more "
                f"than once ({len(repeated)} repeated rows): the dataset is corrupt; re-convert "
                "or re-download it"
            )
        positions = []
        for e in self.episodes:
            frames = e.frame_indices
            at = np.minimum(np.searchsorted(index, frames), max(len(index) - 1, 0))
            held = int(np.count_nonzero(index[at] == frames)) if len(index) else 0
            if held < e.length:
                raise FrtcUserError(
                    f"dataset {self.root}: episode {e.index} lists frames {frames[0]} to "
                    f"{frames[-1]} (meta/episodes) but the data files hold {held} of "
                    f"its {e.length}: the dataset is incomplete or corrupt; re-convert it, or "
                    f"{delete_hint(self.root, e.index)}"
                )
            positions.append(at)
        return np.concatenate(positions)

    def check_video_spans(self, cameras: list[str]) -> None:
        """Refuse an episode whose video, in a file it shares with the next episode, holds fewer
        frames than its rows: its last frames would be the next episode's.

        A recorder that drops a frame leaves this: LeRobot places each episode's video after
        the previous one's real duration (``from_timestamp``), not after its row count.
        """
        for key in cameras:
            by_file: dict[Path, list[SourceEpisode]] = {}
            for e in self.episodes:
                by_file.setdefault(e.videos[key].path, []).append(e)
            for path, episodes in by_file.items():
                episodes.sort(key=lambda e: e.videos[key].from_ts)
                for e, after in itertools.pairwise(episodes):
                    start, end = e.videos[key].from_ts, after.videos[key].from_ts
                    held = round((end - start) * self.fps)  # frames before ``after`` begins
                    if held < e.length:
                        raise FrtcUserError(
                            f"dataset {self.root}: episode {e.index} has {e.length} frames but "
                            f"its {key} video holds {held} ({start:.3f} s to {end:.3f} s of "
                            f"{path.relative_to(self.root)}, where episode {after.index} begins): "
                            f"its last frames would be episode {after.index}'s; re-record it, "
                            f"or {delete_hint(self.root, e.index)}"
                        )

    def _missing_values(self, table: pa.Table, key: str) -> str:
        """The error for a column with empty (null) rows, naming the first one."""
        column = table.column(key)
        row = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
        where = f"frame {row} of the dataset"
        if "episode_index" in table.column_names and "frame_index" in table.column_names:
            episode = table.column("episode_index")[row].as_py()
            where = f"episode {episode}, frame {table.column('frame_index')[row].as_py()}"
        empty = column.null_count
        return (
            f"dataset {self.root}: '{key}' has no value at {where} ({empty} empty "
            f"row{'' if empty == 1 else 's'}): fix or drop those episodes (e.g. with "
            "LeRobot's delete_episodes) and run cache-latents again"
        )


def to_video_hint(root: Path, video_keys: list[str]) -> str:
    """How to turn a dataset's image-backed cameras into video: LeRobot's own command, which
    refuses a dataset that has video features (``video_keys``) too."""
    if video_keys:
        return (
            "LeRobot's converter (lerobot-edit-dataset --operation.type convert_image_to_video) "
            f"takes only datasets without video features and this one has {', '.join(video_keys)}"
            ", so write the dataset again with that camera as video (feature dtype 'video')"
        )
    return (
        f"LeRobot converts them: 'lerobot-edit-dataset --repo_id local/{root.name} --root "
        f"{root} --new_root {root}_video --operation.type convert_image_to_video', then cache "
        f"{root}_video"
    )


def delete_hint(root: Path, episode: int) -> str:
    """How to drop ``episode`` from the dataset at ``root``: LeRobot's own command."""
    return (
        f"drop it with 'lerobot-edit-dataset --repo_id local/{root.name} --root {root} "
        f"--new_root {root}_fixed --operation.type delete_episodes --operation.episode_indices "
        f'"[{episode}]"\', then cache {root}_fixed'
    )


def check_layout(root: Path) -> None:
    """Refuse (one line) what is not a readable LeRobot v3 dataset root, before LeRobot sees it.

    LeRobot's metadata reader would download a dataset whose ``meta/`` files are missing from
    the hub (a traceback offline) and has a multi-line message for older formats.
    """
    info_path = root / INFO
    if not info_path.is_file():
        raise FrtcUserError(f"{root} is not a LeRobot v3 dataset (no {INFO}): " + _root_hint(root))
    try:
        info = json.loads(info_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FrtcUserError(
            f"{info_path} is corrupt ({one_line(err)}): restore it from the dataset's "
            "source, or re-create the dataset"
        ) from err
    fields = ("codebase_version", "fps", "features")
    missing = [k for k in fields if k not in info] if isinstance(info, dict) else list(fields)
    if missing:
        raise FrtcUserError(
            f"{info_path} is not LeRobot dataset info (no {', '.join(missing)}): "
            "restore it from the dataset's source, or re-create the dataset"
        )
    _check_version(root, str(info["codebase_version"]))
    needed = {"meta/episodes/": EPISODES, TASKS: TASKS}
    counts = {"meta/episodes/": "total_episodes", TASKS: "total_tasks"}
    absent = [
        name
        for name, pattern in needed.items()
        if int(info.get(counts[name]) or 0) > 0 and not any(root.glob(pattern))
    ]
    if absent:
        raise FrtcUserError(
            f"dataset {root} has no {' or '.join(absent)}: it was not finalised "
            "(call LeRobotDataset.finalize() after the last save_episode) or is incomplete; "
            "re-create or re-download it"
        )


def _check_version(root: Path, version: str) -> None:
    """Refuse a dataset in a LeRobot format before v3.0, naming LeRobot's converter."""
    match = re.match(r"v?(\d+)", version)
    if match and int(match.group(1)) >= 3:
        return
    older = "" if version == "v2.1" else "; it takes v2.1, so bring older formats to v2.1 first"
    raise FrtcUserError(
        f"dataset {root} is in LeRobot format {version} (meta/info.json codebase_version); "
        "frtc reads v3.0: convert it with LeRobot's own converter, 'python -m "
        f"lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=local/{root.name} --root={root} "
        f"--push-to-hub=false' (it converts in place){older}"
    )


def _root_hint(root: Path) -> str:
    """What to pass instead of ``root``: the enclosing dataset root when there is one."""
    if not root.exists():
        return f"{root} does not exist; pass the dataset's root folder"
    for parent in root.parents:
        if (parent / INFO).is_file():
            return f"pass the dataset's root folder {parent}, not a path inside it"
    return "pass the dataset's root folder (e.g. the output of 'frtc-data convert')"


def _read_table(path: Path, columns: list[str]) -> pa.Table:
    """``columns`` of one data parquet file; a damaged file is a one-line error naming it."""
    try:
        return pq.read_table(path, columns=columns)
    except pa.ArrowException as err:
        raise FrtcUserError(
            f"data file {path} cannot be read ({one_line(err)}): the dataset is corrupt or "
            "was not finalised (LeRobotDataset.finalize()); re-create or re-download it"
        ) from err


def _column_array(column: pa.ChunkedArray, n: int) -> np.ndarray:
    """A parquet column as numpy: list columns become ``[n, dim]`` (float64 stays float64, so
    values beyond float32's range can be named; the rest float32)."""
    array = column.combine_chunks()
    if pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type):
        flat = array.flatten().to_numpy(zero_copy_only=False)
        dtype = np.float64 if flat.dtype == np.float64 else np.float32
        return flat.astype(dtype).reshape(n, -1)
    return array.to_numpy(zero_copy_only=False)
