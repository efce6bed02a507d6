"""A video that FFmpeg cannot read is one line naming the file and FFmpeg's reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.video import VideoFileDecoder


def test_a_video_ffmpeg_cannot_open_names_the_file_and_the_reason(tmp_path: Path) -> None:
    broken = tmp_path / "file-000.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypisom" + b"\x00" * 64)  # a header and nothing else
    with pytest.raises(FrtcUserError) as refused:
        VideoFileDecoder(broken)
    message = str(refused.value)
    assert message.startswith(f"cannot open video {broken} (")
    assert "is the dataset complete?" in message
    assert "Errno" not in message and message.count(str(broken)) == 1  # no PyAV dressing
