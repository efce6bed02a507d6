"""``--workers`` and many inputs: merged stats, input checks, mismatched parts, SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from frtc_data.convert.mapping import parse_mapping
from frtc_data.convert.parallel import merge_datasets
from frtc_data.convert.pipeline import ConvertOptions, check_inputs, convert
from frtc_data.convert.sink import DatasetSink
from frtc_data.errors import FrtcUserError
from frtc_data.recording import RecordingWriter
from tests.fixtures.processes import child_pids

T0 = 1_700_000_000_000_000_000
FEATURES = {"observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]}}


def _dataset(root: Path, lengths: list[int]) -> Path:
    with DatasetSink(root, fps=10, robot_type="r", features=FEATURES) as sink:
        for n in lengths:
            for i in range(n):
                sink.add_frame({"observation.state": np.array([i, -i], np.float32)}, "t")
            sink.save_episode()
    return root


def test_merged_stats_count_index_and_episodes_across_parts(tmp_path: Path) -> None:
    parts = [_dataset(tmp_path / "a", [3, 4]), _dataset(tmp_path / "b", [5])]
    out = merge_datasets(parts, tmp_path / "merged")
    stats = json.loads((out / "meta" / "stats.json").read_text())
    # 12 frames, 3 episodes: a single run's stats (the parts' own count from 0 each)
    assert stats["index"]["min"] == [0.0] and stats["index"]["max"] == [11.0]
    assert stats["index"]["mean"] == pytest.approx([5.5])
    assert stats["episode_index"]["max"] == [2.0]
    assert stats["episode_index"]["mean"] == pytest.approx([(0 * 3 + 1 * 4 + 2 * 5) / 12])
    assert stats["observation.state"]["max"] == [4.0, 0.0]


def test_a_quiet_merge_shows_no_progress_bars(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """``convert --quiet --workers N`` printed LeRobot's merge progress bars."""
    parts = [_dataset(tmp_path / "a", [3]), _dataset(tmp_path / "b", [4])]
    capfd.readouterr()
    merge_datasets(parts, tmp_path / "quiet", progress=False)
    assert capfd.readouterr().err == ""
    merge_datasets(parts, tmp_path / "shown")
    assert capfd.readouterr().err != ""  # the bars a user sees without --quiet


def test_missing_repeated_and_nested_inputs_are_refused_up_front(tmp_path: Path) -> None:
    bag = tmp_path / "run.bag"
    bag.write_bytes(b"x")
    folder = tmp_path / "rosbag2"
    folder.mkdir()
    (folder / "rosbag2_0.mcap").write_bytes(b"x")
    cases = {
        "given twice (also as": [bag, tmp_path / "." / ".." / tmp_path.name / "run.bag"],
        "is given twice: it would become two identical episodes": [bag, bag],
        "rosbag2_0.mcap is inside input": [folder, folder / "rosbag2_0.mcap"],
        "rosbag2_0.mcap is inside input ": [folder / "rosbag2_0.mcap", folder],
        "no file matches this pattern": [bag, tmp_path / "episode_*.bag"],
        "missing.bag does not exist: check the path": [bag, tmp_path / "missing.bag"],
    }
    for text, inputs in cases.items():
        with pytest.raises(FrtcUserError, match=text.replace("(", r"\(").replace("*", r"\*")):
            check_inputs(inputs)
    mapping = parse_mapping({"fps": 10, "features": {"s": {"topic": "/j"}}})
    out = tmp_path / "out"
    with pytest.raises(FrtcUserError, match="given twice"):  # before any input is read
        convert([bag, bag], mapping, out, ConvertOptions(progress=False, workers=2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rosbag2", "run.bag"]


def _arm_recording(path: Path, joints: int, seconds: float = 1.0) -> Path:
    with RecordingWriter(path, "ros1") as w:
        for i in range(int(seconds * 50)):
            t = T0 + i * 20_000_000
            for topic in ("/puppet/joint_left", "/master/joint_left"):
                w.write(topic, "sensor_msgs/msg/JointState", t + 1000, {
                    "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}},
                    "name": [f"j{k}" for k in range(joints)],
                    "position": [0.01 * i + k for k in range(joints)],
                })  # fmt: skip
    return path


ARM_MAPPING = {
    "fps": 10,
    "features": {
        "observation.state": [{"topic": "/puppet/joint_left", "field": "position"}],
        "action": [{"topic": "/master/joint_left", "field": "position"}],
    },
}


@pytest.mark.integration
def test_parts_that_disagree_fail_like_a_sequential_run(tmp_path: Path) -> None:
    a = _arm_recording(tmp_path / "a.bag", 7)
    b = _arm_recording(tmp_path / "b.bag", 6)
    mapping = parse_mapping(ARM_MAPPING)
    for workers in (1, 2):
        out = tmp_path / f"out{workers}"
        with pytest.raises(FrtcUserError) as err:
            convert([a, b], mapping, out, ConvertOptions(progress=False, workers=workers))
        assert str(err.value).startswith(
            f"feature observation.state: {b} gives shape (6,) but {a} gave (7,)"
        ), str(err.value)[:200]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bag", "b.bag"]


@pytest.mark.integration
def test_sigterm_during_a_parallel_convert_leaves_nothing_and_stops_the_workers(
    tmp_path: Path,
) -> None:
    # ten 300 s recordings per worker (links to one: the same bytes, 20 inputs): a worker
    # starts its part once it has read its first input and writes for about 2 s per input
    # (loaded machine), so the convert runs on for tens of seconds after the signal's cue,
    # however long this test is descheduled before it sends the signal
    first = _arm_recording(tmp_path / "r00.bag", 7, seconds=300)
    inputs = [first] + [tmp_path / f"r{i:02d}.bag" for i in range(1, 20)]
    for link in inputs[1:]:
        link.hardlink_to(first)
    mapping = tmp_path / "m.yaml"
    mapping.write_text(json.dumps({**ARM_MAPPING, "fps": 50}))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "frtc_data.cli.main", "convert", *map(str, inputs)]
    cmd += ["--mapping", str(mapping), "--output", str(out), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    children: list[int] = []
    parts = False
    while time.monotonic() < deadline and proc.poll() is None and not parts:
        children = sorted(set(children) | set(child_pids(proc.pid)))
        # a part being written (a finished one is renamed to part-N: a worker done, its
        # inputs all converted, the run about to merge, a few seconds from its end)
        parts = any(tmp_path.glob(".out.parts-*/.part-*.partial-*/dataset/meta"))
        time.sleep(0.1)
    assert parts and proc.poll() is None, "the workers did not start writing their parts"
    assert children, "no worker process was started"
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr[-500:]
    assert stderr.strip().splitlines()[-1] == "frtc-data: interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.yaml", *(p.name for p in inputs)]
    assert not [pid for pid in children if Path(f"/proc/{pid}").exists()]


@pytest.mark.integration
def test_a_mapping_error_with_workers_is_one_line_without_worker_tracebacks(
    tmp_path: Path,
) -> None:
    """The workers inherit the parent's SIGTERM handler; ended by it after a user error they
    printed a KeyboardInterrupt traceback each above the parent's one line."""
    inputs = [_arm_recording(tmp_path / f"r{i}.bag", 7) for i in range(2)]
    mapping = tmp_path / "m.yaml"
    mapping.write_text(json.dumps({**ARM_MAPPING, "fps": 1000}))  # far above every stream
    cmd = [sys.executable, "-m", "frtc_data.cli.main", "convert", *map(str, inputs)]
    cmd += ["--mapping", str(mapping), "--output", str(tmp_path / "out"), "--workers", "2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr[-500:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("frtc-data: error:"), done.stderr[-2000:]
    assert "fps 1000 is far above" in lines[0]


@pytest.mark.parametrize("workers", [1, 2])
def test_an_output_inside_a_file_is_refused_before_any_work(tmp_path: Path, workers: int) -> None:
    """``--output notes.txt/ds`` (a file where a folder should be) was a FileExistsError
    traceback from the writer's mkdir."""
    bag = _arm_recording(tmp_path / "a.bag", 3)
    (tmp_path / "notes.txt").write_text("mine")
    out = tmp_path / "notes.txt" / "ds"
    with pytest.raises(FrtcUserError) as err:
        convert(
            [bag], parse_mapping(ARM_MAPPING), out, ConvertOptions(progress=False, workers=workers)
        )
    assert str(err.value) == (
        f"--output {out} cannot be created: {tmp_path / 'notes.txt'} is a file, not a folder; "
        "choose another --output"
    )
    assert (tmp_path / "notes.txt").read_text() == "mine"
