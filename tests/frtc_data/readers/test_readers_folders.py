"""Folders given as one INPUT: a rosbag2 bag's split files without ``metadata.yaml`` are one
recording, separate recordings kept in one folder are not."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from frtc_data.errors import RecordingError
from frtc_data.readers.open import open_recording

SPLITS = "rosbag2/mcap_reindex_test_bags_multiple_files"


def test_separate_mcap_recordings_in_one_folder_are_refused(
    conformance_dir: Path, tmp_path: Path
) -> None:
    """Two recordings ``run1.mcap`` and ``run2.mcap`` (no metadata.yaml) used to be merged into
    one recording, their messages interleaved by time (two sim-time runs both start at 0)."""
    folder = tmp_path / "runs"
    folder.mkdir()
    talker = conformance_dir / "rosbag2/mcap_talker/talker.mcap"
    shutil.copy(talker, folder / "run1.mcap")
    shutil.copy(talker, folder / "run2.mcap")
    with pytest.raises(RecordingError) as err:
        open_recording(folder)
    line = str(err.value)
    assert "holds 2 storage files (run1.mcap, run2.mcap) but no metadata.yaml" in line
    assert f"pass them as INPUTs ({folder}/*.mcap)" in line


def test_split_files_of_one_bag_still_merge(conformance_dir: Path, tmp_path: Path) -> None:
    """``NAME_0 .. NAME_2`` (what rosbag2 writes) in a renamed folder are one recording."""
    folder = tmp_path / "renamed"
    shutil.copytree(conformance_dir / SPLITS, folder)
    with open_recording(folder) as rec:
        assert rec.topics()["/chatter"].count == 3177


def test_a_folder_of_rosbag2_folders_points_at_them(conformance_dir: Path, tmp_path: Path) -> None:
    folder = tmp_path / "session"
    folder.mkdir()
    shutil.copytree(conformance_dir / "rosbag2/mcap_talker", folder / "ep1")
    shutil.copytree(conformance_dir / SPLITS, folder / "ep2")
    with pytest.raises(RecordingError, match=r"it holds rosbag2 folders: pass them as INPUTs"):
        open_recording(folder)
