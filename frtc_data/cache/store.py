"""Writing a cache folder resumably (the layout itself is in :mod:`frtc_data.cache.format`).

Life of a cache:

1. ``create``: every array is allocated at full size up front (``posix_fallocate``, so a
   full disk fails here with a clear error and never as a crash mid-run); state, action,
   episode and frame indices are copied; ``manifest.json`` is written last with no
   complete episodes.
2. Latents are written episode by episode (``pwrite``). When all cameras of an episode are
   written, ``.progress/episode-<index>.npz`` (its latent moments) is renamed into place:
   that file is the episode's completion marker. Written data sits in the page cache, so
   a killed process loses nothing it wrote (a power cut may: rebuild then). Ranks of a sharded
   run write disjoint rows and their own markers.
3. ``finalize`` (once, after every episode): combines the moments in episode order into
   ``stats.json``, records every episode as complete in the manifest and removes
   ``.progress``. A killed run leaves the markers; the next run skips those episodes.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.cache.format import (
    LATENT_DIR,
    LOCK_FILE,
    MANIFEST,
    PROGRESS_DIR,
    STATS,
    TASK_INDEX,
    CacheManifest,
    EpisodeSpan,
    bfloat16_bits_to_float32,
    latent_path,
    layout_problems,
    read_manifest,
    storage_dtype,
    write_manifest,
)
from frtc_data.cache.stats import MOMENTS_DIR, Moments, moments_path, pack_moments
from frtc_data.errors import FrtcUserError
from frtc_data.locks import FolderLock, LockHeldError

COLUMN_FILES = ("state.npy", "action.npy", "episode_index.npy", "frame_index.npy", TASK_INDEX)
_CACHE_NAMES = {
    MANIFEST, f"{MANIFEST}.tmp", STATS, LATENT_DIR, PROGRESS_DIR, MOMENTS_DIR, *COLUMN_FILES,
}  # fmt: skip
Columns = dict[str, np.ndarray]  # file name (COLUMN_FILES) -> array


# what creating a file in a folder the run may not write fails with
_NOT_WRITABLE = (errno.EROFS, errno.EACCES, errno.EPERM)
# what a write that finds no room fails with: a full disk, a used-up quota, a file size limit
FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def disk_full_error(root: Path, err: OSError) -> FrtcUserError:
    """The user-facing error for a write into ``root`` that found no room (:data:`FULL_ERRNOS`)."""
    again = "then run the same command again (it resumes)"
    if err.errno == errno.EFBIG:
        return FrtcUserError(
            f"a file of {root} would pass the size limit for one file ({err.strerror}): raise "
            "the limit ('ulimit -f unlimited') or choose an --output on a filesystem with no "
            f"small file limit (FAT32 stops at 4 GB), {again}"
        )
    what = "your disk quota" if err.errno == errno.EDQUOT else "the disk"
    return FrtcUserError(
        f"{what} holding {root} is full ({err.strerror}): free space or choose another "
        f"--output, {again}"
    )


def _normalised(value: Any) -> Any:
    return json.loads(json.dumps(value))


def manifest_differences(existing: CacheManifest, wanted: CacheManifest) -> list[str]:
    """Names of the manifest fields that make ``existing`` a different cache than ``wanted``."""
    old, new = existing.to_json(), wanted.to_json()
    checks = {
        "encoder": "encoder",
        "dataset_fingerprint": "dataset",
        "cameras": "cameras/dtype",
        "episodes": "episodes",
        "fps": "fps",
        "state_dim": "state width",
        "action_dim": "action width",
        "tasks": "tasks",
        "state_key": "state key",
        "action_key": "action key",
    }
    return [
        label for key, label in checks.items() if _normalised(old[key]) != _normalised(new[key])
    ]


def check_output_folder(root: Path) -> None:
    """Refuse an ``--output`` that is a file or a folder of something other than a cache (or
    what an interrupted creation of one leaves); the lock file does not count."""
    if (root / MANIFEST).is_file() or not root.exists():
        return
    if not root.is_dir():
        raise FrtcUserError(f"--output {root} is a file: choose a folder")
    names = {p.name for p in root.iterdir()} - {LOCK_FILE}
    # what an interrupted creation leaves (``latents/`` comes first) is rewritten; a folder
    # of someone's own files (state.npy, stats.json) without ``latents/`` is not a cache
    stray = sorted(names - _CACHE_NAMES) or sorted(names if LATENT_DIR not in names else [])
    if stray:
        raise FrtcUserError(
            f"--output {root} is a non-empty folder that is not a latent cache (it holds "
            f"{', '.join(stray[:3])}): choose a new folder"
        )


@contextlib.contextmanager
def output_lock(root: Path, *, enabled: bool = True) -> Iterator[None]:
    """Hold the lock of cache folder ``root`` (``flock`` of its ``.frtc-cache.lock``) while a
    run writes it: a second run into the same folder is refused, naming the holder.

    A folder of something else is refused first (no lock file is put into it). The lock file is
    removed when the run ends (a killed run leaves it, unlocked), and so are the folders the
    run created when they hold nothing else (a run refused before it wrote anything).
    ``enabled=False`` (ranks other than 0) holds nothing.
    """
    if not enabled:
        yield
        return
    check_output_folder(root)
    created = [p for p in (root, *root.parents) if not p.exists()]  # deepest first
    try:
        root.mkdir(parents=True, exist_ok=True)
        lock: FolderLock | None = FolderLock(root / LOCK_FILE)
    except LockHeldError as held:
        raise FrtcUserError(
            f"--output {root} is in use by another cache-latents run ({held.holder}); wait for "
            "it to end or stop it, then run the same command again (it resumes), or choose "
            "another --output"
        ) from None
    except OSError as err:
        if err.errno not in _NOT_WRITABLE:
            raise
        if not _is_complete(root):
            raise FrtcUserError(
                f"--output {root} cannot be written ({err.strerror}): choose a folder you can "
                "write to"
            ) from err
        lock = None  # a complete cache on a read-only mount: the run only reads it
    try:
        yield
    finally:
        if lock is not None:
            lock.release(remove=True)
        with contextlib.suppress(OSError):  # only empty ones: a run refused before writing
            for folder in created:
                folder.rmdir()


def _is_complete(root: Path) -> bool:
    """Whether ``root`` holds a complete cache (a damaged manifest is refused later)."""
    try:
        return (root / MANIFEST).is_file() and read_manifest(root).is_complete
    except FrtcUserError:
        return False


def prepare_output(root: Path, wanted: CacheManifest, columns: Callable[[], Columns]) -> bool:
    """Create the cache at ``root`` or check that it is ``wanted``; True when it is complete."""
    if (root / MANIFEST).is_file():
        existing = read_manifest(root)
        differences = manifest_differences(existing, wanted)
        if differences:
            raise FrtcUserError(
                f"{root} already holds a different latent cache (differs in: "
                f"{', '.join(differences)}): delete it or choose another --output"
            )
        problems = layout_problems(root, existing)  # a resume would write into or read them
        if problems:
            raise FrtcUserError(
                f"latent cache {root} is damaged ({'; '.join(problems[:3])}): delete the folder "
                "and run the same command again"
            )
        return existing.is_complete
    check_output_folder(root)
    try:
        _create(root, wanted, columns())
    except OSError as err:
        if err.errno in FULL_ERRNOS:
            raise disk_full_error(root, err) from err
        raise
    return False


def _create(root: Path, manifest: CacheManifest, columns: Columns) -> None:
    """Allocate every file and write the columns and the manifest (last)."""
    shutil.rmtree(root / PROGRESS_DIR, ignore_errors=True)
    (root / LATENT_DIR).mkdir(parents=True, exist_ok=True)
    n = manifest.num_frames
    shapes = {
        latent_path(root, c.key): ((n, c.tokens, c.dim), storage_dtype(c.dtype))
        for c in manifest.cameras
    }
    needed = sum(int(np.prod(s)) * d.itemsize for s, d in shapes.values())
    needed += sum(a.nbytes for a in columns.values())
    free = shutil.disk_usage(root).free
    if needed > free:
        raise disk_full_error(
            root, OSError(errno.ENOSPC, f"needs {needed / 1e9:.2f} GB, {free / 1e9:.2f} GB free")
        )
    for path, (shape, dtype) in shapes.items():
        array = np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape)
        del array
        _allocate(path)
    for name, values in columns.items():
        np.save(root / name, values)
    write_manifest(root, manifest)


def _allocate(path: Path) -> None:
    """Reserve the blocks of ``path`` now (ENOSPC here, never SIGBUS on a memmap write later)."""
    fd = os.open(path, os.O_RDWR)
    try:
        os.posix_fallocate(fd, 0, os.fstat(fd).st_size)
    except OSError as err:
        if err.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            raise
    finally:
        os.close(fd)


def drop_unreadable_markers(root: Path) -> list[int]:
    """Remove the completion markers of ``root`` that cannot be read back (a power cut or an
    interrupted copy can leave a marker empty: its episode's rows are not to be trusted
    either); returns those episodes, which the run then encodes again."""
    manifest = read_manifest(root)
    dropped = []
    for episode in manifest.episodes:
        marker = root / PROGRESS_DIR / f"episode-{episode.index:06d}.npz"
        if not marker.is_file():
            continue
        try:
            with np.load(marker) as arrays:
                for cam in manifest.cameras:
                    Moments.from_arrays(arrays, cam.key)
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
            marker.unlink()
            dropped.append(episode.index)
    return dropped


class CacheStore:
    """Writes latent rows of an existing (created) cache with ``pwrite`` (no page faults)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self._files: dict[str, tuple[int, int, int]] = {}  # camera -> (fd, offset, row bytes)
        for cam in self.manifest.cameras:
            path = latent_path(self.root, cam.key)
            layout = np.load(path, mmap_mode="r")
            offset, row_bytes = int(layout.offset), int(layout.strides[0])
            del layout
            self._files[cam.key] = (os.open(path, os.O_RDWR), offset, row_bytes)
        self._moments: dict[tuple[int, str], Moments] = {}  # (episode, camera) -> so far
        self._dims = {c.key: (c.dim, c.dtype) for c in self.manifest.cameras}
        (self.root / PROGRESS_DIR).mkdir(exist_ok=True)

    def write(self, episode: int, camera: str, row: int, values: np.ndarray) -> None:
        """Store ``values`` ``[B, T, D]`` (storage dtype) at rows ``[row, row + B)`` of
        ``camera`` and add them to the episode's latent moments (batches in row order)."""
        fd, offset, row_bytes = self._files[camera]
        data = np.ascontiguousarray(values)
        view = memoryview(data).cast("B")
        position = offset + row * row_bytes
        while view:
            written = os.pwrite(fd, view, position)
            view, position = view[written:], position + written
        dim, dtype = self._dims[camera]
        decoded = bfloat16_bits_to_float32(data) if dtype == "bfloat16" else data
        part = Moments.of(decoded.reshape(-1, dim))
        key = (episode, camera)
        self._moments[key] = self._moments[key].merge(part) if key in self._moments else part

    def mark_complete(self, episode: EpisodeSpan) -> None:
        """Write the episode's completion marker (its latent moments), atomically."""
        arrays: dict[str, np.ndarray] = {}
        for cam in self.manifest.cameras:
            arrays.update(self._moments.pop((episode.index, cam.key)).to_arrays(cam.key))
        marker = self.root / PROGRESS_DIR / f"episode-{episode.index:06d}.npz"
        tmp = marker.with_suffix(".tmp")
        with tmp.open("wb") as handle:
            np.savez(handle, allow_pickle=False, **arrays)
        tmp.replace(marker)

    def finalize(self) -> None:
        """Write ``stats.json``, mark every episode complete and drop the progress folder."""
        manifest = self.manifest
        progress = self.root / PROGRESS_DIR
        latent_stats: dict[str, Moments | None] = {c.key: None for c in manifest.cameras}
        per_episode: dict[str, list[Moments]] = {c.key: [] for c in manifest.cameras}
        for episode in manifest.episodes:  # manifest order (the rows of latent_moments/)
            with np.load(progress / f"episode-{episode.index:06d}.npz") as arrays:
                for key in latent_stats:
                    per_episode[key].append(Moments.from_arrays(arrays, key))
        for episode_number in np.argsort([e.start for e in manifest.episodes], kind="stable"):
            for key, acc in latent_stats.items():
                part = per_episode[key][episode_number]
                latent_stats[key] = part if acc is None else acc.merge(part)
        (self.root / MOMENTS_DIR).mkdir(exist_ok=True)
        for key, parts in per_episode.items():
            np.save(moments_path(self.root, key), pack_moments(parts))
        stats = {
            "state": Moments.of(np.load(self.root / "state.npy")).summary(),
            "action": Moments.of(np.load(self.root / "action.npy")).summary(),
            "latents": {k: m.summary() for k, m in latent_stats.items() if m is not None},
        }
        tmp = self.root / f"{STATS}.tmp"
        tmp.write_text(json.dumps(stats, indent=1) + "\n")
        tmp.replace(self.root / STATS)
        manifest.complete_episodes = sorted(e.index for e in manifest.episodes)
        write_manifest(self.root, manifest)
        shutil.rmtree(progress)

    def close(self) -> None:
        """Close the files."""
        for fd, _, _ in self._files.values():
            os.close(fd)
        self._files.clear()
