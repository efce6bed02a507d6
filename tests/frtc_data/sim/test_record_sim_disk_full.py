"""record-sim when the disk fills up: one line, exit 2, the output folder left as it was.

A file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored) makes every write past it fail as a full disk
does (EFBIG instead of ENOSPC; sqlite3 reports it as a disk I/O error), without a mount.
"""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

LIMIT = 150_000  # bytes: less than one 96x96 episode


def _limited() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def _frtc_data(*argv: str, limited: bool) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "frtc_data.cli.main", *argv],
        capture_output=True,
        text=True,
        preexec_fn=_limited if limited else None,
        timeout=300,
    )


@pytest.mark.integration
@pytest.mark.parametrize(("fmt", "workers"), [("mcap", "1"), ("ros2-sqlite3", "2")])
def test_a_full_disk_is_one_line_and_keeps_the_earlier_recordings(
    tmp_path: Path, fmt: str, workers: str
) -> None:
    out = tmp_path / "rec"
    common = ["record-sim", "--output", str(out), "--quiet"]
    first = _frtc_data(*common, "--episodes", "1", "--size", "16", "16", limited=False)
    assert first.returncode == 0, first.stderr
    before = sorted(p.name for p in out.iterdir())
    summary = (out / "record_sim.json").read_text()

    argv = ["--episodes", "2", "--format", fmt, "--workers", workers, "--overwrite"]
    run = _frtc_data(*common, *argv, limited=True)
    assert run.returncode == 2, run.stderr[-2000:]
    err = run.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err[-2000:]
    assert f"cannot write the recordings into --output {out}" in err
    assert "free space or choose another --output" in err
    assert sorted(p.name for p in out.iterdir()) == before  # no staging folder, nothing replaced
    assert (out / "record_sim.json").read_text() == summary
    assert json.loads(summary)["format"] == "mcap"


def test_a_writer_whose_close_fails_leaves_no_partial_recording(tmp_path: Path) -> None:
    """sqlite3 commits at close: a full disk there is an OSError and the folder is removed."""
    script = f"""
import errno, numpy as np
from pathlib import Path
from frtc_data.recording import RecordingWriter
path = Path({str(tmp_path / "bag")!r})
try:
    with RecordingWriter(path, "ros2-sqlite3") as writer:
        for i in range(40):
            writer.write("/image", "sensor_msgs/msg/CompressedImage", i,
                         {{"format": "jpeg", "data": np.full(8000, i % 256, dtype=np.uint8)}})
except OSError as err:
    print("OSError", errno.errorcode[err.errno], path.exists())
"""
    run = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, preexec_fn=_limited,
        timeout=120,
    )  # fmt: skip
    assert run.stdout.split() == ["OSError", "EIO", "False"], run.stderr[-2000:]
