"""What the user docs promise of ``frtc-data``, checked where the code once said otherwise.

- docs/readers.md, ``frtc-data inspect``: the header's start/end log times are the recording's
  integer nanoseconds, to the digit (they were printed through a float, which rounds 19-digit
  stamps);
- docs/convert.md, "Episodes": a marker without capture stamps is placed on the header clock by
  the streams' median offset and "the report's ``clock_note`` gives it";
- docs/sim.md, ``frtc-data record-sim``: ``--scene`` takes every built-in scene, and its help
  names them all.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_data.cli.main import main
from frtc_data.recording import RecordingWriter
from frtc_data.sim.scenes import SCENES
from frtc_data.testing import standard_spec, write_teleop_recording

FIRST_NS = 1_700_000_000_123_456_789
LAST_NS = 1_700_000_002_987_654_321


def test_inspect_prints_exact_nanosecond_log_times(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, "mcap") as w:
        for t in (FIRST_NS, LAST_NS):
            w.write("/n", "std_msgs/msg/Float64", t, {"data": 1.0})
    assert main(["inspect", str(path)]) == 0
    header = {
        line.split(":", 1)[0]: line.split(":", 1)[1].strip()
        for line in capsys.readouterr().out.splitlines()
        if ":" in line
    }
    assert header["start/end"] == "1700000000.123456789 / 1700000002.987654321"


def test_report_gives_the_marker_clock_note(tmp_path: Path) -> None:
    # no cameras; log = capture + 4 ms, so a marker (no header) moves back by 4 ms
    spec = standard_spec(
        cameras=(), episode_starts_s=(0.2, 1.0), header_log_skew_s=0.004, log_jitter_s=0.0
    )
    recording = tmp_path / "run.mcap"
    write_teleop_recording(recording, "mcap", spec, workers=1)
    mapping = tmp_path / "rig.yaml"
    mapping.write_text(
        "fps: 30\n"
        "episodes: {split_on: /episode_marker, task_field: data}\n"
        "features:\n"
        "  observation.state: [{topic: /follower/joint_states, field: position}]\n"
        "  action: [{topic: /leader/joint_states, field: position}]\n"
    )
    report = tmp_path / "report.json"
    argv = ["convert", str(recording), "--mapping", str(mapping), "--quiet"]
    assert main([*argv, "--output", str(tmp_path / "data"), "--report", str(report)]) == 0
    marker = json.loads(report.read_text())["inputs"][0]["topics"]["/episode_marker"]
    assert marker["clock"] == "log+offset"
    assert "median capture-log offset (-4.000 ms)" in marker["clock_note"]
    assert marker["messages"] == marker["used"] + sum(marker["unused"].values()) == 2


def test_record_sim_help_names_every_scene(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["record-sim", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--scene SCENE built-in scene (" + ", ".join(SCENES) + ";" in help_text
