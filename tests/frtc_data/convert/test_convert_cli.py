"""``frtc-data convert`` as users run it: one-line errors with exit 2, salvage, workers, merging."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from frtc_data.cli.main import main
from frtc_data.convert.parallel import merge_datasets
from frtc_data.testing.teleop import (
    ArmSpec,
    CameraSpec,
    TeleopSpec,
    recording_path,
    teleop_mapping,
    write_teleop_recording,
)

SMALL = TeleopSpec(
    duration_s=1.0,
    cameras=(CameraSpec("front", 48, 64, "jpeg"),),
    arms=(ArmSpec("follower", 3, "state"), ArmSpec("leader", 3, "action")),
)


def recording(
    tmp_path: Path, fmt: str = "ros1", stem: str = "rec", **spec: object
) -> tuple[Path, Path]:
    """A small teleop recording and its mapping file."""
    s = TeleopSpec(**{**SMALL.__dict__, **spec})
    path = recording_path(tmp_path, fmt, stem)
    write_teleop_recording(path, fmt, s)
    mapping = tmp_path / "mapping.yaml"
    mapping.write_text(yaml.safe_dump(teleop_mapping(s, fps=10)))
    return path, mapping


def cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    code = main(["convert", *map(str, args), "--quiet"])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, *needles: str) -> None:
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith("frtc-data: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_bad_mapping_key_names_path_and_nearest(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, mapping = recording(tmp_path)
    data = yaml.safe_load(mapping.read_text())
    data["features"]["action"][0]["feild"] = data["features"]["action"][0].pop("field")
    mapping.write_text(yaml.safe_dump(data))
    code, _, err = cli(capsys, rec, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(code, err, "features.action[0].feild", "did you mean 'field'")


def test_missing_topic_existing_output_and_debug(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, mapping = recording(tmp_path)
    data = yaml.safe_load(mapping.read_text())
    data["features"]["observation.state"][0]["topic"] = "/folower/joint_states"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    code, _, err = cli(capsys, rec, "--mapping", bad, "--output", tmp_path / "out")
    one_line_error(
        code, err, "'/folower/joint_states' not found", "closest: /follower/joint_states"
    )
    assert not (tmp_path / "out").exists()
    code = main(
        ["convert", str(rec), "--mapping", str(bad), "--output", str(tmp_path / "o"), "--debug"]
    )
    assert code == 2 and "Traceback" in capsys.readouterr().err

    report = tmp_path / "r.json"
    code = main(["convert", str(rec), "--mapping", str(mapping), "--output", str(tmp_path / "out"),
                 "--report", str(report)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "1 episodes" in out
    assert json.loads(report.read_text())["totals"]["episodes"] == 1
    code, _, err = cli(capsys, rec, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(code, err, "already exists", "--overwrite")
    code, _, _ = cli(capsys, rec, "--mapping", mapping, "--output", tmp_path / "out", "--overwrite")
    assert code == 0


def test_empty_corrupt_and_truncated_inputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, mapping = recording(tmp_path, duration_s=2.0)
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    code, _, err = cli(capsys, empty, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(code, err, "empty.bag")

    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(bytes(range(256)) * 40)
    code, _, err = cli(capsys, garbage, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(code, err, "garbage.mcap")

    cut = tmp_path / "cut.bag"
    data = rec.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    code, _, err = cli(capsys, cut, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(code, err, "--salvage")
    assert not (tmp_path / "out").exists()

    report = tmp_path / "r.json"
    code, _, _ = cli(
        capsys,
        cut,
        "--mapping",
        mapping,
        "--output",
        tmp_path / "out",
        "--salvage",
        "--report",
        report,
    )
    assert code == 0
    r = json.loads(report.read_text())
    salvage = r["inputs"][0]["salvage"]
    assert salvage["damaged"] and salvage["messages_recovered"] > 0
    assert 0 < r["totals"]["frames"] < 20  # a prefix of the 2 s recording at 10 fps


def test_corrupt_frames_are_dropped_and_on_stale_error_names_topic_index_and_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A corrupt frame is a dropped frame (tests/frtc_data/convert/test_bad_frames.py); when
    every later frame is corrupt the held first frame goes stale, which ``on_stale: error``
    refuses, naming the camera and its first corrupt message."""
    rec, mapping = recording(tmp_path)
    original = rec.read_bytes()
    starts = [i for i in range(len(original) - 2) if original[i : i + 3] == b"\xff\xd8\xff"]
    strict = tmp_path / "strict.yaml"
    strict.write_text(yaml.safe_dump({**yaml.safe_load(mapping.read_text()), "on_stale": "error"}))
    report = tmp_path / "r.json"
    for broken, first in ((starts[1:], 1), (starts[:1], 0)):
        data = bytearray(original)
        for start in broken:  # no marker after SOI: those frames are undecodable
            data[start + 2 : start + 18] = bytes(16)
        rec.write_bytes(bytes(data))
        out = tmp_path / f"out{first}"
        code, _, err = cli(capsys, rec, "--mapping", mapping, "--output", out, "--report", report)
        assert code == 0, err
        topic = json.loads(report.read_text())["inputs"][0]["topics"]["/front/image_raw/compressed"]
        assert 0 < topic["unused"]["undecodable"] <= len(broken)  # those a tick took
        assert topic["first_undecodable"]["message"] == first
        assert "JPEG data is corrupt" in topic["first_undecodable"]["reason"]
    data = bytearray(original)
    for start in starts[1:]:
        data[start + 2 : start + 18] = bytes(16)
    rec.write_bytes(bytes(data))
    code, _, err = cli(capsys, rec, "--mapping", strict, "--output", tmp_path / "o2")  # held
    one_line_error(code, err, "<- /front/image_raw/compressed", "undecodable frame(s)")
    assert re.search(r"the first: message 1, log time \d+\.\d{9} s: ", err)
    assert not (tmp_path / "o2").exists()


def test_mapping_file_not_text_or_not_a_mapping(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, mapping = recording(tmp_path)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(rec.read_bytes()[:4096])  # a bag passed as the mapping by mistake
    latin1 = tmp_path / "latin1.yaml"
    latin1.write_bytes(mapping.read_bytes().replace(b"synthetic teleop", "télé".encode("latin-1")))
    listed = tmp_path / "list.yaml"
    listed.write_text(yaml.safe_dump([yaml.safe_load(mapping.read_text())]))
    for bad, needle in ((binary, "binary file"), (latin1, "not UTF-8"), (listed, "top level")):
        for preset in ((), ("--preset", "frtc-sim")):  # --mapping alone, and over a preset
            code, _, err = cli(capsys, rec, "--mapping", bad, *preset, "--output", tmp_path / "o")
            one_line_error(code, err, str(bad), needle)
    assert not (tmp_path / "o").exists()


def test_fps_far_above_every_stream_is_refused_before_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, mapping = recording(tmp_path, camera_hz=15.0)
    data = yaml.safe_load(mapping.read_text())
    data["fps"] = 100_000
    mapping.write_text(yaml.safe_dump(data))
    code, _, err = cli(capsys, rec, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(
        code,
        err,
        "fps 100000 is far above every mapped stream's rate",
        "/follower/joint_states 100.0 Hz",
        "/leader/joint_states 100.0 Hz",
        "/front/image_raw/compressed 15.0 Hz",
        "set fps to at most 400 (4x the fastest stream)",
    )
    assert not (tmp_path / "out").exists()

    # a latched topic does not count: the follower's 100 Hz joints latched leave the 15 Hz camera
    data["fps"] = 61
    data["features"]["observation.state"][0]["latched"] = True
    data["features"]["action"] = {"from": "observation.state", "shift": 1}
    mapping.write_text(yaml.safe_dump(data))
    code, _, err = cli(capsys, rec, "--mapping", mapping, "--output", tmp_path / "out")
    one_line_error(code, err, "fps 61", "(/front/image_raw/compressed 15.0 Hz)", "at most 60")


def test_upsampling_slow_cameras_to_the_joints_rate_still_converts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, mapping = recording(tmp_path, camera_hz=15.0)
    data = yaml.safe_load(mapping.read_text())
    data["fps"] = 30  # 2x the 15 Hz camera, below the 100 Hz joints
    mapping.write_text(yaml.safe_dump(data))
    report = tmp_path / "r.json"
    argv = ("--mapping", mapping, "--output", tmp_path / "out", "--report", report)
    assert cli(capsys, rec, *argv)[0] == 0
    assert 25 <= json.loads(report.read_text())["totals"]["frames"] <= 30  # 1 s at 30 fps


@pytest.mark.integration
def test_installed_entry_point_exits_2_with_one_line(tmp_path: Path) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    bin_dir = Path(sys.executable).parent
    proc = subprocess.run(
        [bin_dir / "frtc-data", "convert", tmp_path / "nope.bag", "--preset", "aloha",
         "--output", tmp_path / "o"],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("frtc-data: error:")
    assert "nope.bag" in proc.stderr and "Traceback" not in proc.stderr


def _rows(ds: LeRobotDataset) -> np.ndarray:
    return np.stack([ds[i]["observation.state"].numpy() for i in range(ds.meta.total_frames)])


@pytest.mark.integration
def test_workers_equal_sequential_and_merge_of_two_datasets(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, mapping = recording(tmp_path, "mcap", "a", seed=1)
    b, _ = recording(tmp_path, "ros1", "b", seed=2)
    assert cli(capsys, a, b, "--mapping", mapping, "--output", tmp_path / "seq")[0] == 0
    assert (
        cli(capsys, a, b, "--mapping", mapping, "--output", tmp_path / "par", "--workers", "2")[0]
        == 0
    )
    seq = LeRobotDataset("frtc/seq", root=tmp_path / "seq", video_backend="pyav")
    par = LeRobotDataset("frtc/par", root=tmp_path / "par", video_backend="pyav")
    assert par.meta.total_episodes == seq.meta.total_episodes == 2
    np.testing.assert_array_equal(_rows(par), _rows(seq))
    assert par[par.meta.total_frames - 1]["episode_index"] == 1

    # fleets: convert disjoint sets separately, then merge with LeRobot's aggregate tool
    assert cli(capsys, a, "--mapping", mapping, "--output", tmp_path / "one")[0] == 0
    assert cli(capsys, b, "--mapping", mapping, "--output", tmp_path / "two")[0] == 0
    merged = merge_datasets([tmp_path / "one", tmp_path / "two"], tmp_path / "merged")
    ds = LeRobotDataset("frtc/merged", root=merged, video_backend="pyav")
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == seq.meta.total_frames
    np.testing.assert_array_equal(_rows(ds), _rows(seq))
    frame = ds[ds.meta.total_frames - 1]["observation.images.front"]
    assert tuple(frame.shape) == (3, 48, 64)


@pytest.mark.integration
def test_workers_shard_inputs_in_order_and_report_like_a_sequential_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = [recording(tmp_path, "mcap", f"r{i}", seed=i)[0] for i in range(3)]
    mapping = tmp_path / "mapping.yaml"
    reports = {}
    for name, extra in (("seq", []), ("par", ["--workers", "2"])):
        report = tmp_path / f"{name}.json"
        argv = [*paths, "--mapping", mapping, "--output", tmp_path / name, "--report", report]
        assert cli(capsys, *argv, *extra)[0] == 0
        reports[name] = json.loads(report.read_text())
    seq = LeRobotDataset("frtc/seq", root=tmp_path / "seq", video_backend="pyav")
    par = LeRobotDataset("frtc/par", root=tmp_path / "par", video_backend="pyav")
    assert par.meta.total_episodes == 3
    np.testing.assert_array_equal(_rows(par), _rows(seq))
    for key in ("episodes", "dropped_episodes", "totals"):
        assert reports["par"][key] == reports["seq"][key]
    assert [i["path"] for i in reports["par"]["inputs"]] == [str(p) for p in paths]


def test_contiguous_shards_keep_order_and_balance_bytes(tmp_path: Path) -> None:
    from frtc_data.convert.parallel import contiguous_shards

    paths = []
    for i, size in enumerate([10, 10, 10, 10, 100, 10, 10]):
        paths.append(tmp_path / f"{i}.bag")
        paths[-1].write_bytes(b"x" * size)
    names = lambda shards: [[p.stem for p in s] for s in shards]  # noqa: E731
    assert names(contiguous_shards(paths, 2)) == [["0", "1", "2", "3"], ["4", "5", "6"]]
    assert names(contiguous_shards(paths, 1)) == [[p.stem for p in paths]]
    assert names(contiguous_shards(paths, 9)) == [[p.stem] for p in paths]  # never empty
    folder = tmp_path / "bag2"  # a rosbag2 folder counts its files
    folder.mkdir()
    (folder / "a.db3").write_bytes(b"x" * 200)
    shards = contiguous_shards([paths[0], folder, paths[1], paths[2]], 2)
    assert names(shards) == [["0", "bag2"], ["1", "2"]]


@pytest.mark.parametrize("where", ["below_a_file", "a_folder"])
def test_a_report_path_that_cannot_be_written_is_refused_before_converting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    """``--report`` below a file (or a folder) used to fail with a traceback after the whole
    conversion; it is now one line before anything is written."""
    path, mapping = recording(tmp_path)
    blocker = tmp_path / "notes"
    blocker.write_text("a file, not a folder\n")
    report = blocker / "r.json" if where == "below_a_file" else tmp_path
    out = tmp_path / "data"
    code, _, err = cli(capsys, path, "--mapping", mapping, "--output", out, "--report", report)
    needle = "is a file, not a folder" if where == "below_a_file" else "is a folder"
    one_line_error(code, err, "--report", needle)
    assert not out.exists()
