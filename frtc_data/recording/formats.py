"""The recording formats the writers produce, with their layout on disk and compressions."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FormatInfo:
    """One output format: what it is, whether it is a folder, which compressions it takes."""

    name: str
    description: str
    is_dir: bool
    compressions: tuple[str | None, ...]
    default_compression: str | None = None


_FORMATS = (
    FormatInfo("ros1", "ROS 1 bag (.bag), ros1 serialisation", False, (None, "lz4", "bz2")),
    FormatInfo("ros2", "rosbag2 folder, mcap storage, CDR", True, (None,)),
    FormatInfo("ros2-sqlite3", "rosbag2 folder, sqlite3 storage (.db3), CDR", True, (None,)),
    FormatInfo(
        "mcap", "standalone .mcap, ros2 profile, ros2msg schemas, CDR", False,
        (None, "zstd", "lz4"), "zstd",
    ),
    FormatInfo(
        "mcap-ros1", "standalone .mcap, ros1 profile, ros1msg schemas", False,
        (None, "zstd", "lz4"), "zstd",
    ),
    FormatInfo(
        "mcap-protobuf", "standalone .mcap, protobuf (images as foxglove.*Image)", False,
        (None, "zstd", "lz4"), "zstd",
    ),
    FormatInfo(
        "mcap-json", "standalone .mcap, JSON (images as Foxglove JSON image schemas)", False,
        (None, "zstd", "lz4"), "zstd",
    ),
)  # fmt: skip

FORMAT_INFO: dict[str, FormatInfo] = {info.name: info for info in _FORMATS}
RECORDING_FORMATS: tuple[str, ...] = tuple(FORMAT_INFO)
