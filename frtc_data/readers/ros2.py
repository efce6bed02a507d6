"""rosbag2 bag folders: sqlite3 or mcap storage, split files, with or without metadata.

``metadata.yaml`` (when present) names the storage files and their compression; a
folder without it (a bag that was never closed or reindexed) is read from every
``.db3``/``.mcap`` file inside, in natural file-name order. Storage files are the
sources; their messages merge in log-time order across splits.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import yaml
import zstandard

from frtc_data.errors import RecordingError
from frtc_data.readers.mcap_file import McapFile
from frtc_data.readers.merge import MergedRecording, Source
from frtc_data.readers.sqlite import Sqlite3File

STORAGE_SUFFIXES = (".db3", ".mcap")
COMPRESSED_SUFFIXES = (".db3.zstd", ".mcap.zstd")
"""Storage files of rosbag2's ``compression_mode: FILE`` (one zstd frame each)."""
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def natural_key(path: Path) -> list[Any]:
    """Sort key putting ``bag_2`` before ``bag_10``."""
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", path.name)]


def read_metadata(folder: Path) -> dict[str, Any] | None:
    """The ``rosbag2_bagfile_information`` mapping of ``folder/metadata.yaml`` (or None)."""
    meta = folder / "metadata.yaml"
    if not meta.is_file():
        return None
    try:
        loaded = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise RecordingError(f"{meta} is not valid YAML ({err})") from err
    info = loaded.get("rosbag2_bagfile_information") if isinstance(loaded, dict) else None
    if not isinstance(info, dict):
        raise RecordingError(f"{meta} has no rosbag2_bagfile_information section")
    return info


def storage_files(folder: Path, info: dict[str, Any] | None) -> list[Path]:
    """The storage files of a bag folder, from its metadata or its contents."""
    if info is not None and info.get("relative_file_paths"):
        files = [_storage_path(folder, str(name)) for name in info["relative_file_paths"]]
        missing = [f.name for f in files if not f.is_file()]
        if missing:
            raise RecordingError(
                f"{folder}: metadata.yaml lists {', '.join(missing)}, which is missing"
            )
        return files
    found = [p for p in folder.iterdir() if p.is_file() and _is_storage_name(p.name)]
    if not found:
        bags = any(p.is_file() and p.suffix == ".bag" for p in folder.iterdir())
        bag2 = any(p.is_dir() and _holds_bag(p) for p in folder.iterdir())
        hint = (
            f"; it holds ROS1 bags: pass them as INPUTs ({folder}/*.bag)"
            if bags
            else f"; it holds rosbag2 folders: pass them as INPUTs ({folder}/*)"
            if bag2
            else _not_a_recording(folder)
        )
        raise RecordingError(
            f"{folder} is not a rosbag2 folder: no metadata.yaml and no .db3 or .mcap files{hint}"
        )
    found.sort(key=natural_key)
    _check_split_names(folder, found)
    return found


def _is_storage_name(name: str) -> bool:
    """A rosbag2 storage file's name: ``.db3``/``.mcap``, or either zstd-compressed."""
    return name.endswith(STORAGE_SUFFIXES + COMPRESSED_SUFFIXES)


def _holds_bag(folder: Path) -> bool:
    """Whether ``folder`` looks like a rosbag2 folder (metadata or storage files)."""
    return any(p.name == "metadata.yaml" or _is_storage_name(p.name) for p in folder.iterdir())


_SPLIT_NAME = re.compile(r"(.*)_(\d+)(\.db3|\.mcap)(?:\.zstd)?")


def frtc_output_kind(folder: Path) -> str | None:
    """``"cache"`` or ``"dataset"`` for a folder frtc writes rather than reads (a latent cache,
    finished or being written; a LeRobot dataset), else None."""
    marked = (folder / "manifest.json").is_file() or (folder / ".progress").is_dir()
    if marked and (folder / "latents").is_dir():
        return "cache"
    if (folder / "meta" / "info.json").is_file():
        return "dataset"
    return None


def _not_a_recording(folder: Path) -> str:
    """The hint for a folder frtc writes rather than reads: a dataset or a latent cache."""
    kind = frtc_output_kind(folder)
    if kind == "cache":
        return f"; it is a latent cache (describe it with 'frtc-data cache-info {folder}')"
    if kind == "dataset":
        return (
            "; it is a LeRobot dataset (meta/info.json), the output of a conversion: cache it "
            f"with 'frtc-data cache-latents {folder} --encoder NAME --output CACHE'"
        )
    return ""


def _check_split_names(folder: Path, files: list[Path]) -> None:
    """Refuse storage files without ``metadata.yaml`` that are not one bag's splits.

    rosbag2 names the files of one bag ``NAME_0.mcap``, ``NAME_1.mcap``, ...; files named
    otherwise (``run1.mcap``, ``run2.mcap``: separate recordings kept in one folder) would
    be merged into one recording, their messages interleaved by time.
    """
    if len(files) < 2:
        return
    parts = [_SPLIT_NAME.fullmatch(f.name) for f in files]
    kinds = {(m.group(1), m.group(3)) for m in parts if m is not None}
    if None not in parts and len(kinds) == 1:
        return
    suffix = files[0].name.removesuffix(".zstd").rsplit(".", 1)[-1]
    shown = ", ".join(f.name for f in files[:3]) + (", ..." if len(files) > 3 else "")
    raise RecordingError(
        f"{folder} holds {len(files)} storage files ({shown}) but no metadata.yaml, and "
        "they are not named as the split files of one rosbag2 bag (NAME_0, NAME_1, ...): "
        f"if they are separate recordings pass them as INPUTs ({folder}/*.{suffix}), one "
        "episode each; if they are one bag's splits, restore its metadata.yaml (ros2 bag reindex)"
    )


def _storage_path(folder: Path, name: str) -> Path:
    """Where ``metadata.yaml``'s ``relative_file_paths`` entry ``name`` lies.

    Since metadata version 4 the entries are relative to the bag folder; Dashing and
    Eloquent (versions 1-3) prefixed them with the folder's name as it was recorded
    (``my_bag/my_bag_0.db3``), which a renamed folder no longer matches, so an entry not
    found as written is looked up by its file name in the folder.
    """
    path = folder / name
    by_name = folder / Path(name).name
    return by_name if not path.is_file() and by_name.is_file() else path


def storage_kind(files: Iterable[Path]) -> str:
    """``rosbag2-sqlite3`` or ``rosbag2-mcap`` (by the first file's suffix)."""
    for file in files:
        name = file.name.removesuffix(".zstd")
        if name.endswith(".mcap"):
            return "rosbag2-mcap"
        if name.endswith(".db3"):
            return "rosbag2-sqlite3"
    return "rosbag2-sqlite3"


def open_bag_folder(
    folder: Path, *, msg_dirs: Iterable[str | Path] = (), salvage: bool = False
) -> MergedRecording:
    """Open a rosbag2 folder as one recording."""
    info = read_metadata(folder)
    files = storage_files(folder, info)
    mode = str((info or {}).get("compression_mode") or "").upper()
    fmt = str((info or {}).get("compression_format") or "").lower()
    if mode and fmt and fmt != "zstd":
        raise RecordingError(f"{folder}: compression format {fmt!r} is not supported (zstd is)")
    scratch: Path | None = None
    if any(f.name.endswith(".zstd") for f in files):
        scratch = Path(tempfile.mkdtemp(prefix="frtc-rosbag2-"))
        files = [_unzstd(f, scratch) if f.name.endswith(".zstd") else f for f in files]
    unpack = _zstd_message if mode == "MESSAGE" else _zstd_framed if info is None else None
    sources: list[Source] = []
    try:
        for index, file in enumerate(files):
            sources.append(_open_file(file, index, salvage, unpack))
        cleanup = (lambda: shutil.rmtree(scratch, ignore_errors=True)) if scratch else None
        return MergedRecording(
            folder, storage_kind(files), sources, msg_dirs, detail=_detail(info), cleanup=cleanup
        )
    except BaseException:
        for source in sources:
            source.close()
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
        raise


Unpack = Callable[[bytes | memoryview], bytes | memoryview]


def _open_file(file: Path, index: int, salvage: bool, unpack: Unpack | None) -> Source:
    if file.name.endswith(".mcap"):
        return McapFile(file, salvage=salvage, file_index=index, decompress=unpack)
    return Sqlite3File(file, salvage=salvage, file_index=index, decompress=unpack)


def _detail(info: dict[str, Any] | None) -> str:
    if info is None:
        return "no metadata.yaml (read from the storage files)"
    distro = info.get("ros_distro")
    return f"rosbag2 metadata version {info.get('version', '?')}" + (
        f", {distro}" if distro else ""
    )


def _unzstd(file: Path, scratch: Path) -> Path:
    target = scratch / file.name.removesuffix(".zstd")
    try:
        with file.open("rb") as src, target.open("wb") as dst:
            zstandard.ZstdDecompressor().copy_stream(src, dst)
    except zstandard.ZstdError as err:
        raise RecordingError(f"{file} does not decompress as zstd ({err})") from err
    return target


def _zstd_framed(data: bytes | memoryview) -> bytes | memoryview:
    """A payload of a bag without ``metadata.yaml``: zstd frames (``compression_mode:
    MESSAGE``) are decompressed, anything else passes unchanged (CDR payloads begin with
    ``00 00`` or ``00 01``, never with the zstd magic)."""
    return _zstd_message(data) if bytes(data[:4]) == ZSTD_MAGIC else data


def _zstd_message(data: bytes | memoryview) -> bytes:
    try:
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    except zstandard.ZstdError as err:
        raise RecordingError(f"a compressed rosbag2 message does not decompress ({err})") from err
