"""Open any supported recording: ``open_recording(path)`` picks the reader by content.

Containers (``detect_container``):

``ros1``             a ROS1 ``.bag`` (format 2.0; plain, LZ4 or BZ2 chunks)
``rosbag2-sqlite3``  a rosbag2 folder with ``.db3`` storage, or a bare ``.db3`` file
``rosbag2-mcap``     a rosbag2 folder with ``.mcap`` storage
``mcap``             a standalone ``.mcap`` file (any profile)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from frtc_data.errors import FrtcUserError, RecordingError
from frtc_data.readers import mcap_file, ros1, sqlite
from frtc_data.readers.merge import MergedRecording
from frtc_data.readers.ros2 import (
    ZSTD_MAGIC,
    open_bag_folder,
    read_metadata,
    storage_files,
    storage_kind,
)

CONTAINERS = ("ros1", "rosbag2-sqlite3", "rosbag2-mcap", "mcap")
_EXPECTED = "expected a ROS1 .bag, a rosbag2 folder or .db3 file, or an .mcap file"


def detect_container(path: str | Path) -> str:
    """The container of ``path`` (one of :data:`CONTAINERS`), judged by content."""
    path = _bag_path(Path(path))
    if path.is_dir():
        return storage_kind(storage_files(path, read_metadata(path)))
    size = path.stat().st_size
    if size == 0:
        raise RecordingError(f"{path} is empty (0 bytes): it holds no recording ({_EXPECTED})")
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(ros1.MAGIC):
        return "ros1"
    if head.startswith(b"#ROSBAG V"):
        version = head.split(b"\n")[0].decode(errors="replace")
        raise RecordingError(f"{path} is a {version} bag; only format 2.0 bags are supported")
    if head.startswith(mcap_file.MAGIC):
        return "mcap"
    if head.startswith(sqlite.MAGIC):
        return "rosbag2-sqlite3"
    if head.startswith(ZSTD_MAGIC):
        raise RecordingError(
            f"{path} is zstd-compressed (a storage file of a rosbag2 bag recorded with "
            f"compression_mode: file): pass its bag folder ({path.parent}) as the INPUT"
        )
    raise RecordingError(f"{path} is not a recording ({_EXPECTED})")


def open_recording(
    path: str | Path, *, msg_dirs: Iterable[str | Path] = (), salvage: bool = False
) -> MergedRecording:
    """Open ``path`` for reading; see :class:`frtc_data.readers.base.Recording`.

    ``msg_dirs`` adds user ``.msg`` definitions (layout in :mod:`frtc_data.readers.types`).
    ``salvage=True`` reads the intact part of a cut-off recording and records what
    was recovered in ``recording.salvage``; without it such a file raises
    :class:`~frtc_data.errors.TruncatedRecordingError`.
    """
    path = _bag_path(Path(path))
    container = detect_container(path)
    opener = _open_folder if path.is_dir() else READERS[container]
    try:
        return opener(path, tuple(msg_dirs), salvage)
    except PermissionError as err:
        raise FrtcUserError(f"cannot read {path}: permission denied") from err


Opener = Callable[[Path, tuple[str | Path, ...], bool], MergedRecording]


def _open_folder(path: Path, dirs: tuple[str | Path, ...], salvage: bool) -> MergedRecording:
    return open_bag_folder(path, msg_dirs=dirs, salvage=salvage)


def _open_bag(path: Path, dirs: tuple[str | Path, ...], salvage: bool) -> MergedRecording:
    bag = ros1.Ros1Bag(path, salvage=salvage)
    return MergedRecording(path, "ros1", [bag], dirs, detail=bag.describe())


def _open_mcap(path: Path, dirs: tuple[str | Path, ...], salvage: bool) -> MergedRecording:
    source = mcap_file.McapFile(path, salvage=salvage)
    detail = f"profile {source.profile}" if source.profile else "no profile"
    return MergedRecording(path, "mcap", [source], dirs, detail=detail)


def _open_db3(path: Path, dirs: tuple[str | Path, ...], salvage: bool) -> MergedRecording:
    source = sqlite.Sqlite3File(path, salvage=salvage)
    return MergedRecording(path, "rosbag2-sqlite3", [source], dirs, detail="bare .db3 file")


READERS: dict[str, Opener] = {
    "ros1": _open_bag,
    "mcap": _open_mcap,
    "rosbag2-sqlite3": _open_db3,  # a bare .db3 file (folders go through open_bag_folder)
}
"""Single-file readers by container name."""


def _bag_path(path: Path) -> Path:
    """``path`` itself, or the bag folder when given its ``metadata.yaml``."""
    if not path.exists():
        raise FrtcUserError(f"{path} does not exist")
    if path.name == "metadata.yaml" and path.is_file():
        return path.parent
    return path
