"""On-disk layout of a latent cache (DESIGN.md, "Latent cache"), in one place.

::

    manifest.json            CacheManifest (format version, encoder, dataset fingerprint, ...)
    latents/<camera>.npy     [N_frames, T, D] float16 | bfloat16 (stored as uint16 bits)
    state.npy, action.npy    [N_frames, S] / [N_frames, A] float32
    episode_index.npy        [N_frames] int64
    frame_index.npy          [N_frames] int64 (frame within its episode)
    task_index.npy           [N_frames] int64 (index into the manifest's ``tasks``)
    stats.json               per-dimension statistics of state, action and latents
    .progress/episode-<index>.npz   an episode's completion marker while a build runs

Frames are stored in dataset order; episode ``e`` occupies rows
``[start, start + length)``. ``T = gh * gw`` tokens on a row-major grid.
Each frame's language instruction is ``manifest.tasks[task_index[row]]`` (the dataset's
``task_index`` column and ``meta/tasks``). A cache written before tasks were recorded has
neither; it reads as one empty task ``""`` for every frame.
bfloat16 latents are stored as their raw uint16 bit patterns (numpy has no bfloat16);
:meth:`LatentCache.latents_as_float32` decodes either dtype.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.cache.stats import moments_path, summary_of_rows
from frtc_data.encoders.identity import EncoderIdentity, mismatch_message
from frtc_data.errors import FrtcUserError, did_you_mean, one_line

__all__ = ["CacheManifest", "CameraSpec", "EncoderIdentity", "EpisodeSpan", "LatentCache"]

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
STATS = "stats.json"
LATENT_DIR = "latents"
LATENT_DTYPES = ("float16", "bfloat16")
TASK_INDEX = "task_index.npy"
PROGRESS_DIR = ".progress"
LOCK_FILE = ".frtc-cache.lock"  # held by cache-latents (rank 0) while it writes; not cache data
DEFAULT_STATE_KEY = "observation.state"
DEFAULT_ACTION_KEY = "action"


@dataclass
class CameraSpec:
    """One camera's latent layout."""

    key: str  # dataset feature key, e.g. "observation.images.front"
    grid: list[int]  # [gh, gw]; tokens T = gh * gw, row-major
    dim: int  # latent width D
    dtype: str  # "float16" | "bfloat16"

    @property
    def tokens(self) -> int:
        """Number of tokens T = gh * gw."""
        return int(self.grid[0] * self.grid[1])


@dataclass
class EpisodeSpan:
    """Rows ``[start, start + length)`` of every array belong to dataset episode ``index``."""

    index: int
    start: int
    length: int


@dataclass
class CacheManifest:
    """Everything needed to trust and read a cache."""

    encoder: EncoderIdentity
    dataset_fingerprint: str
    fps: float
    cameras: list[CameraSpec]
    episodes: list[EpisodeSpan]
    complete_episodes: list[int] = field(default_factory=list)
    state_dim: int = 0
    action_dim: int = 0
    tasks: list[str] = field(default_factory=list)  # task_index -> instruction
    robot_type: str = ""  # the dataset's robot_type (info.json; says its action space)
    state_key: str = DEFAULT_STATE_KEY  # dataset feature copied to state.npy
    action_key: str = DEFAULT_ACTION_KEY  # dataset feature copied to action.npy
    format_version: int = FORMAT_VERSION

    @property
    def num_frames(self) -> int:
        """Total rows over all episodes."""
        return sum(e.length for e in self.episodes)

    @property
    def is_complete(self) -> bool:
        """True when every episode has been written."""
        return set(self.complete_episodes) >= {e.index for e in self.episodes}

    def to_json(self) -> dict[str, Any]:
        """JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> CacheManifest:
        """Inverse of :meth:`to_json`; ``KeyError``/``TypeError``/``ValueError`` when ``data``
        is not a manifest (see :func:`read_manifest` for the user-facing error)."""
        if not isinstance(data, dict):
            raise TypeError(f"a JSON {type(data).__name__}, not an object")
        version = int(data["format_version"])  # none: not a manifest (an old one has it)
        if version != FORMAT_VERSION:
            raise FrtcUserError(
                f"latent cache format version {version} is not supported (expected "
                f"{FORMAT_VERSION}): rebuild it with 'frtc-data cache-latents'"
            )
        return cls(
            encoder=EncoderIdentity.from_json(data["encoder"]),
            dataset_fingerprint=data["dataset_fingerprint"],
            fps=float(data["fps"]),
            cameras=[
                CameraSpec(
                    str(c["key"]), [int(g) for g in c["grid"]], int(c["dim"]), str(c["dtype"])
                )
                for c in data["cameras"]
            ],  # typed here: a hand-edited field fails as "not a manifest", not later
            episodes=[
                EpisodeSpan(int(e["index"]), int(e["start"]), int(e["length"]))
                for e in data["episodes"]
            ],
            complete_episodes=[int(i) for i in data.get("complete_episodes", [])],
            state_dim=int(data.get("state_dim", 0)),
            action_dim=int(data.get("action_dim", 0)),
            tasks=[str(t) for t in data.get("tasks", [])],
            robot_type=str(data.get("robot_type") or ""),
            state_key=str(data.get("state_key") or DEFAULT_STATE_KEY),  # older: the defaults
            action_key=str(data.get("action_key") or DEFAULT_ACTION_KEY),
            format_version=version,
        )


def storage_dtype(latent_dtype: str) -> np.dtype:
    """numpy dtype used on disk for a latent dtype name."""
    if latent_dtype == "float16":
        return np.dtype(np.float16)
    if latent_dtype == "bfloat16":
        return np.dtype(np.uint16)
    raise FrtcUserError(f"latent dtype '{latent_dtype}' is not one of {', '.join(LATENT_DTYPES)}")


def bfloat16_bits_to_float32(bits: np.ndarray) -> np.ndarray:
    """Decode uint16 bfloat16 bit patterns to float32 (same shape)."""
    return (bits.astype(np.uint32) << 16).view(np.float32)


def float32_to_bfloat16_bits(values: np.ndarray) -> np.ndarray:
    """Round float32 to bfloat16 (round-to-nearest-even) and return the uint16 bits."""
    as_int = np.ascontiguousarray(values, dtype=np.float32).view(np.uint32)
    rounding = ((as_int >> 16) & 1) + 0x7FFF
    return ((as_int + rounding) >> 16).astype(np.uint16)


def latent_path(root: Path, camera_key: str) -> Path:
    """Memmap file of one camera."""
    return root / LATENT_DIR / f"{camera_key}.npy"


def read_manifest(root: Path) -> CacheManifest:
    """Load ``manifest.json`` with a clear error when the folder is not a cache."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        if Path(root).name == MANIFEST and Path(root).is_file():
            raise FrtcUserError(
                f"{root} is the cache's manifest file: pass the cache folder {Path(root).parent}"
            )
        if (Path(root) / LATENT_DIR).is_dir():
            raise FrtcUserError(
                f"{root} holds no {MANIFEST} yet: a cache-latents run is creating it or was "
                "interrupted while creating it; wait for it, or run the same cache-latents "
                "command again"
            )
        if not Path(root).exists():
            here = "" if Path(root).is_absolute() else f" (relative to {Path.cwd()})"
            raise FrtcUserError(
                f"{root} is not a latent cache: it does not exist{here}; build it with "
                f"'frtc-data cache-latents DATASET --encoder NAME --output {root}' or fix the path"
            )
        if (Path(root) / "meta" / "info.json").is_file():
            raise FrtcUserError(
                f"{root} is a LeRobot dataset, not a latent cache: build the cache from it with "
                f"'frtc-data cache-latents {root} --encoder ENCODER --checkpoint POLICY "
                "--output CACHE' and pass CACHE"
            )
        raise FrtcUserError(
            f"{root} is not a latent cache (no {MANIFEST}): build one with "
            "'frtc-data cache-latents'"
        )
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FrtcUserError(f"{path} is corrupt ({one_line(err)}): rebuild the cache") from err
    try:
        return CacheManifest.from_json(data)
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        what = f"no field {err}" if isinstance(err, KeyError) else one_line(err)
        raise FrtcUserError(
            f"{path} is not a latent cache manifest ({what}): rebuild the cache with "
            "'frtc-data cache-latents'"
        ) from err


def _marked_episodes(root: Path) -> set[int]:
    """Episodes with a progress marker (``.progress/episode-<index>.npz``); a folder removed
    while it is read (a run finalising) gives what was seen."""
    found = set()
    try:
        for p in (Path(root) / PROGRESS_DIR).glob("episode-*.npz"):
            number = p.stem.split("-", 1)[1]
            if number.isdigit():
                found.add(int(number))
    except OSError:
        pass
    return found


def completed_episodes(root: Path) -> set[int]:
    """Episodes finished so far: the manifest's list plus the progress markers.

    The markers are read before the manifest: a run that finalises in between (writes the
    complete manifest, then removes the markers) is then seen either way, never as neither.
    """
    marked = _marked_episodes(root)
    return marked | set(read_manifest(root).complete_episodes)


def incomplete_message(root: Path, manifest: CacheManifest) -> str:
    """Why the cache at ``root`` cannot be read yet and what to do (its progress markers count)."""
    every = {e.index for e in manifest.episodes}
    missing = sorted(every - completed_episodes(root))
    state = (
        f"{len(missing)} of {len(every)} episodes missing, e.g. {missing[:5]}"
        if missing
        else "every episode is written, not finalised"
    )
    return (
        f"latent cache {root} is incomplete ({state}): run 'frtc-data cache-latents' again "
        "to finish it"
    )


def write_manifest(root: Path, manifest: CacheManifest) -> None:
    """Write ``manifest.json`` atomically (temp file + rename)."""
    path = Path(root) / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest.to_json(), indent=2))
    tmp.replace(path)


def _array_problem(root: Path, path: Path, rows: int, width: tuple[int, ...] | None) -> str | None:
    """Why the ``.npy`` file at ``path`` is not ``[rows, *width]`` (None when it is; ``width``
    None: any trailing shape). Reads only the header."""
    name = path.relative_to(root).as_posix()
    try:
        array = np.load(path, mmap_mode="r")
    except FileNotFoundError:
        return f"{name} is missing"
    except (OSError, ValueError, EOFError) as err:  # a truncated or overwritten file
        return f"{name} is unreadable ({one_line(err, 80)})"
    shape = tuple(array.shape)
    del array
    if not shape or shape[0] != rows or (width is not None and shape[1:] != width):
        wanted = [rows, *width] if width is not None else [rows, "..."]
        return f"{name} has shape {list(shape)}, expected {wanted}"
    return None


def layout_problems(root: Path, manifest: CacheManifest) -> list[str]:
    """What is missing or the wrong size among the arrays ``manifest`` says ``root`` holds
    (empty when the layout is whole); only the ``.npy`` headers are read."""
    root, n = Path(root), manifest.num_frames
    expected: list[tuple[Path, tuple[int, ...] | None]] = [
        (latent_path(root, c.key), (c.tokens, c.dim)) for c in manifest.cameras
    ]
    for name, dim in (("state.npy", manifest.state_dim), ("action.npy", manifest.action_dim)):
        expected.append((root / name, None if dim <= 1 else (dim,)))  # [N] or [N, 1] when 1
    expected += [(root / "episode_index.npy", ()), (root / "frame_index.npy", ())]
    if manifest.tasks:
        expected.append((root / TASK_INDEX, ()))
    problems = [_array_problem(root, path, n, width) for path, width in expected]
    return [p for p in problems if p is not None]


def _as_rows(values: np.ndarray) -> np.ndarray:
    """``[N, S]`` as stored; ``[N]`` (a 1-wide feature in a cache written before such columns
    were stored ``[N, 1]``) as a view ``[N, 1]``."""
    return values[:, None] if values.ndim == 1 else values


class LatentCache:
    """Read-only, zero-copy view of a cache directory.

    Attributes (all memmaps, rows in dataset order):
        latents: dict camera key -> [N, T, D] (float16, or uint16 bfloat16 bits)
        state: [N, S] float32;  action: [N, A] float32
        episode_index, frame_index, task_index: [N] int64
    tasks: instructions by task index (``[""]`` for a cache without tasks)
    """

    def __init__(self, root: str | Path, *, require_complete: bool = True) -> None:
        self.root = Path(root)
        self.require_complete = require_complete
        self.manifest = read_manifest(self.root)
        if require_complete and not self.manifest.is_complete:
            raise FrtcUserError(incomplete_message(self.root, self.manifest))
        problems = layout_problems(self.root, self.manifest)
        if problems:
            raise FrtcUserError(
                f"latent cache {self.root} is damaged ({'; '.join(problems[:3])}): delete the "
                "folder and build it again with 'frtc-data cache-latents'"
            )
        self.latents = {
            cam.key: np.load(latent_path(self.root, cam.key), mmap_mode="r")
            for cam in self.manifest.cameras
        }
        self.state = _as_rows(np.load(self.root / "state.npy", mmap_mode="r"))
        self.action = _as_rows(np.load(self.root / "action.npy", mmap_mode="r"))
        self.episode_index = np.load(self.root / "episode_index.npy", mmap_mode="r")
        self.frame_index = np.load(self.root / "frame_index.npy", mmap_mode="r")
        task_file = self.root / TASK_INDEX
        if self.manifest.tasks and task_file.is_file():
            self.tasks = list(self.manifest.tasks)
            self.task_index = np.load(task_file, mmap_mode="r")
        else:  # written before tasks were recorded
            self.tasks = [""]
            self.task_index = np.zeros(self.episode_index.shape[0], np.int64)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle the folder, not the memmaps (pickling those copies every row of the cache)."""
        return {"root": self.root, "require_complete": self.require_complete}

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Open the folder again (in a DataLoader worker, another process...)."""
        LatentCache.__init__(self, state["root"], require_complete=state["require_complete"])

    def task_of(self, rows: np.ndarray) -> list[str]:
        """The instruction of each row: ``[n]`` int rows -> ``n`` strings."""
        return [self.tasks[int(i)] for i in np.asarray(self.task_index[np.asarray(rows)])]

    @property
    def cameras(self) -> list[str]:
        """Camera keys in manifest order."""
        return [c.key for c in self.manifest.cameras]

    def camera(self, key: str) -> CameraSpec:
        """The spec of one camera."""
        for cam in self.manifest.cameras:
            if cam.key == key:
                return cam
        short = [k.rsplit(".", 1)[-1] for k in self.cameras]  # ``front`` of ...images.front
        raise FrtcUserError(
            f"camera '{key}' is not in the cache{did_you_mean(str(key), [*self.cameras, *short])} "
            f"(it has: {', '.join(self.cameras)})"
        )

    def require_match(
        self, *, dataset_fingerprint: str | None = None, encoder: EncoderIdentity | None = None
    ) -> None:
        """Refuse (FrtcUserError) a cache built from another dataset or another encoder.

        ``dataset_fingerprint``: see :func:`frtc_data.cache.fingerprint.dataset_fingerprint`;
        ``encoder``: the identity of the encoder the latents will be used with.
        """
        rebuild = "rebuild it with 'frtc-data cache-latents' or point at the matching cache"
        built = self.manifest.dataset_fingerprint
        if dataset_fingerprint is not None and dataset_fingerprint != built:
            raise FrtcUserError(
                f"latent cache {self.root} was built from a different dataset (fingerprint "
                f"{built[:15]}…, dataset has {dataset_fingerprint[:15]}…): {rebuild}"
            )
        if encoder is not None:
            message = mismatch_message(
                f"latent cache {self.root}", self.manifest.encoder, "this run", encoder, rebuild
            )
            if message is not None:
                raise FrtcUserError(message)

    def stats(self) -> dict[str, Any]:
        """Contents of ``stats.json`` (empty dict when absent)."""
        path = self.root / STATS
        return json.loads(path.read_text()) if path.is_file() else {}

    def rows_of(self, episodes: Sequence[int]) -> np.ndarray:
        """The rows ``[n]`` int64 of the given dataset episodes (in manifest order)."""
        wanted = {int(e) for e in episodes}
        spans = [e for e in self.manifest.episodes if e.index in wanted]
        if not spans:
            return np.zeros(0, np.int64)
        return np.concatenate([np.arange(e.start, e.start + e.length) for e in spans])

    def latent_summary(self, key: str, episodes: Sequence[int]) -> dict[str, Any] | None:
        """Exact ``{"mean", "std", "count"}`` of camera ``key`` over ``episodes`` from the
        per-episode moments (None for a cache written before they were kept)."""
        path = moments_path(self.root, key)
        if not path.is_file():
            return None
        wanted = {int(e) for e in episodes}
        rows = [i for i, e in enumerate(self.manifest.episodes) if e.index in wanted]
        return summary_of_rows(np.load(path), rows)

    def latents_as_float32(self, key: str, rows: np.ndarray) -> np.ndarray:
        """Gather ``rows`` of camera ``key`` as float32 ``[len(rows), T, D]``."""
        raw = self.latents[key][rows]
        if self.camera(key).dtype == "bfloat16":
            return bfloat16_bits_to_float32(raw)
        return raw.astype(np.float32)
