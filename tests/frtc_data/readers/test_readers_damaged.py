"""Bad input: empty, not a recording, corrupt, cut off; and ``salvage=True`` on cut copies."""

from __future__ import annotations

import shutil
import sqlite3
from collections import Counter
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError, RecordingError, TruncatedRecordingError
from frtc_data.readers.open import open_recording


def _cut_copy(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def _cut_folder(src: Path, dst: Path, fraction: float) -> Path:
    shutil.copytree(src, dst)
    for file in dst.iterdir():
        file.chmod(0o644)
    last = sorted(p for p in dst.iterdir() if p.suffix in (".db3", ".mcap"))[-1]
    _cut_copy(last, last, fraction)
    return dst


def _read_all(path: Path, **kwargs: object) -> tuple[list[tuple[str, int]], object]:
    with open_recording(path, **kwargs) as rec:  # type: ignore[arg-type]
        out = []
        for message in rec.messages():
            if rec.topics()[message.topic].definition_found:
                message.decode()
            out.append((message.topic, message.log_time_ns))
        return out, rec.salvage


CUT_FILES = [
    ("rosbagjs/example.bag", 0.5),
    ("jsk/pr1012_sensors.bag", 0.6),
    ("evo/nav2_turtlebot.mcap", 0.6),
]
CUT_FOLDERS = [("evo/tf_example", 0.9), ("rosbag2/mcap_wbag", 0.97)]


@pytest.mark.parametrize(("name", "fraction"), CUT_FILES)
def test_cut_file_is_truncated_and_salvage_reads_a_prefix(
    conformance_dir: Path, tmp_path: Path, name: str, fraction: float
) -> None:
    src = conformance_dir / name
    cut = _cut_copy(src, tmp_path / src.name, fraction)
    with pytest.raises(TruncatedRecordingError, match="--salvage"):
        open_recording(cut)
    full, intact = _read_all(src)
    got, info = _read_all(cut, salvage=True)
    assert not intact.damaged  # type: ignore[attr-defined]
    assert info.damaged  # type: ignore[attr-defined]
    assert 0 < len(got) < len(full)
    assert info.messages_recovered == len(got)  # type: ignore[attr-defined]
    # the recovered messages are exactly the intact ones before the cut, in order
    assert not Counter(got) - Counter(full)
    assert [t for _, t in got] == sorted(t for _, t in got)
    assert info.last_good_log_time_ns == got[-1][1]  # type: ignore[attr-defined]


@pytest.mark.parametrize(("name", "fraction"), CUT_FOLDERS)
def test_cut_rosbag2_folder_is_truncated_and_salvage_reads_a_prefix(
    conformance_dir: Path, tmp_path: Path, name: str, fraction: float
) -> None:
    src = conformance_dir / name
    cut = _cut_folder(src, tmp_path / src.name, fraction)
    with pytest.raises(TruncatedRecordingError, match="--salvage"):
        open_recording(cut)
    full, _ = _read_all(src)
    got, info = _read_all(cut, salvage=True)
    assert info.damaged  # type: ignore[attr-defined]
    assert 0 < len(got) <= len(full)
    assert not Counter(got) - Counter(full)
    assert [t for _, t in got] == sorted(t for _, t in got)


def test_salvage_of_an_intact_file_reads_everything(conformance_dir: Path) -> None:
    path = conformance_dir / "rosbagjs/example-lz4.bag"
    full, _ = _read_all(path)
    got, info = _read_all(path, salvage=True)
    assert got == full
    assert not info.damaged  # type: ignore[attr-defined]


def test_not_a_recording(tmp_path: Path) -> None:
    path = tmp_path / "notes.bag"
    path.write_text("these are not the bytes you are looking for\n")
    with pytest.raises(RecordingError, match="not a recording"):
        open_recording(path)


def test_missing_path_and_empty_folder(tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="does not exist"):
        open_recording(tmp_path / "nope.mcap")
    (tmp_path / "bag").mkdir()
    with pytest.raises(RecordingError, match=r"no metadata\.yaml and no \.db3 or \.mcap"):
        open_recording(tmp_path / "bag")


def test_old_bag_version_is_named(tmp_path: Path) -> None:
    path = tmp_path / "old.bag"
    path.write_bytes(b"#ROSBAG V1.2\n" + b"\0" * 64)
    with pytest.raises(RecordingError, match=r"V1\.2"):
        open_recording(path)


def test_corrupt_chunk_is_a_recording_error(conformance_dir: Path, tmp_path: Path) -> None:
    """Garbage inside an LZ4 chunk (index intact) fails while reading, with the byte offset."""
    data = bytearray((conformance_dir / "rosbagjs/example-lz4.bag").read_bytes())
    data[6000:6400] = b"\xa5" * 400
    path = tmp_path / "corrupt.bag"
    path.write_bytes(bytes(data))
    with (
        open_recording(path) as rec,
        pytest.raises(RecordingError, match="corrupt: the chunk at byte"),
    ):
        list(rec.messages())


def test_corrupt_mcap_summary(conformance_dir: Path, tmp_path: Path) -> None:
    data = bytearray((conformance_dir / "evo/nav2_turtlebot.mcap").read_bytes())
    footer = len(data) - 8 - 29
    data[footer + 9 : footer + 17] = (len(data) * 3).to_bytes(8, "little")  # summary_start
    path = tmp_path / "bad-summary.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt MCAP summary"):
        open_recording(path)
    got, info = _read_all(path, salvage=True)
    assert len(got) == 8197 and info.damaged  # type: ignore[attr-defined]


def test_metadata_listing_a_missing_file(conformance_dir: Path, tmp_path: Path) -> None:
    folder = tmp_path / "wbag"
    shutil.copytree(conformance_dir / "rosbag2/mcap_wbag", folder)
    (folder / "wbag_2.mcap").chmod(0o644)
    (folder / "wbag_2.mcap").unlink()
    with pytest.raises(RecordingError, match=r"wbag_2\.mcap, which is missing"):
        open_recording(folder)


def test_sqlite_file_that_is_not_a_bag(tmp_path: Path) -> None:
    path = tmp_path / "other.db3"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE things (id INTEGER PRIMARY KEY)")
    with pytest.raises(RecordingError, match="not a rosbag2 bag"):
        open_recording(path)
