"""ROS1 split bags (``rosbag record --split``): the parts given as inputs are one recording.

The parts are cut from one teleop recording (plus a latched scene state that only the first
part holds, as rosbag records it); converting them, in any order, must give the episode
that the unsplit recording gives, frame for frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rosbags.rosbag1 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

from frtc_data.cli.main import main
from frtc_data.convert.mapping import parse_mapping
from frtc_data.convert.pipeline import ConvertOptions, convert
from frtc_data.errors import MappingError
from frtc_data.inspect import inspect_recording
from frtc_data.readers.splits import split_groups
from frtc_data.testing.teleop import (
    CameraSpec,
    TeleopSpec,
    standard_spec,
    teleop_mapping,
    write_teleop_recording,
)
from tests.fixtures.ros_messages import joint_state

NOETIC = get_typestore(Stores.ROS1_NOETIC)
SCENE = "/scene_state"
SCENE_VALUE = [0.25, -0.5, 0.75]
SHIFT_NS = 60 * 1_000_000_000  # separate episodes: the second recorded a minute later


def _spec() -> TeleopSpec:
    return standard_spec(duration_s=1.5, cameras=(CameraSpec("front", 48, 64, "jpeg"),))


def _mapping() -> dict:
    mapping = teleop_mapping(_spec())
    mapping["features"]["observation.scene"] = {
        "topic": SCENE,
        "field": "position",
        "latched": True,
    }
    return mapping


def _messages(source: Path) -> list[tuple[str, str, str, str, int, bytes]]:
    """(topic, msgtype, msgdef, md5, log time, raw) of ``source`` plus the latched scene state
    logged first."""
    with Reader(source) as reader:
        rows = [
            (c.topic, c.msgtype, c.msgdef.data, c.digest, t, bytes(raw))
            for c, t, raw in reader.messages()
        ]
    first = rows[0][4]
    msgtype = "sensor_msgs/msg/JointState"
    scene = NOETIC.serialize_ros1(joint_state(NOETIC, first, SCENE_VALUE), msgtype)
    sensor = next(r for r in rows if r[1] == "sensor_msgs/msg/JointState")
    return [(SCENE, msgtype, sensor[2], sensor[3], first, bytes(scene)), *rows]


def _write(path: Path, rows: list[tuple[str, str, str, str, int, bytes]], shift: int = 0) -> None:
    """A ROS1 bag of ``rows``; a connection per topic that has messages in it (as rosbag's)."""
    with Writer(path) as writer:
        conns = {}
        for topic, msgtype, msgdef, md5, t, raw in rows:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, msgdef=msgdef, md5sum=md5)
            writer.write(conns[topic], t + shift, raw)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    """``whole``: the recording unsplit; ``parts``: it split in 3 (``rec_0..2.bag``);
    ``episodes``: it twice, a minute apart, named ``ep_0.bag``, ``ep_1.bag``."""
    root = tmp_path_factory.mktemp("split")
    write_teleop_recording(root / "src.bag", "ros1", _spec())
    rows = _messages(root / "src.bag")
    _write(root / "whole.bag", rows)
    cuts = [0, len(rows) // 3, 2 * len(rows) // 3, len(rows)]
    parts = [root / "parts" / f"rec_{i}.bag" for i in range(3)]
    parts[0].parent.mkdir()
    for i, part in enumerate(parts):
        _write(part, rows[cuts[i] : cuts[i + 1]])
    episodes = [root / "eps" / f"ep_{i}.bag" for i in range(2)]
    episodes[0].parent.mkdir()
    for i, episode in enumerate(episodes):
        _write(episode, rows, shift=i * SHIFT_NS)
    return {"whole": [root / "whole.bag"], "parts": parts, "episodes": episodes}


def _convert(inputs: list[Path], out: Path, **opts: object) -> dict:
    options = ConvertOptions(progress=False, **opts)  # type: ignore[arg-type]
    return convert(inputs, parse_mapping(_mapping()), out, options)


def _frames(out: Path) -> list[dict[str, np.ndarray]]:
    ds = LeRobotDataset("frtc/test", root=out, video_backend="pyav")
    keys = (
        "observation.images.front",
        "observation.state",
        "action",
        "observation.scene",
        "timestamp",
        "episode_index",
    )
    return [{k: np.asarray(ds[i][k]) for k in keys} for i in range(len(ds))]


@pytest.mark.integration
def test_split_parts_in_glob_order_convert_as_the_unsplit_recording(
    recordings: dict[str, list[Path]], tmp_path: Path
) -> None:
    whole = _convert(recordings["whole"], tmp_path / "whole")
    p0, p1, p2 = recordings["parts"]
    joined = _convert([p2, p0, p1], tmp_path / "joined")  # any order joins in part order
    assert joined["totals"]["episodes"] == 1 == whole["totals"]["episodes"]
    assert joined["inputs"][0]["parts"] == [str(p0), str(p1), str(p2)]
    assert joined["episodes"][0]["input"] == str(p0)
    assert joined["totals"]["messages"] == whole["totals"]["messages"]
    expected, got = _frames(tmp_path / "whole"), _frames(tmp_path / "joined")
    assert len(got) == len(expected) > 30
    for a, b in zip(expected, got, strict=True):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert np.allclose(got[-1]["observation.scene"], SCENE_VALUE)  # latched from part 0


def test_split_parts_join_with_workers(recordings: dict[str, list[Path]], tmp_path: Path) -> None:
    other = recordings["episodes"][0]
    report = _convert([*recordings["parts"], other], tmp_path / "out", workers=2)
    assert report["totals"]["episodes"] == 2
    assert [len(i.get("parts", [])) for i in report["inputs"]] == [3, 0]


def test_separate_episodes_named_like_parts_stay_separate(
    recordings: dict[str, list[Path]], tmp_path: Path
) -> None:
    report = _convert(recordings["episodes"], tmp_path / "out")
    assert report["totals"]["episodes"] == 2
    assert all("parts" not in i for i in report["inputs"])


def test_inspect_reads_split_parts_as_one(
    recordings: dict[str, list[Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    whole = inspect_recording(recordings["whole"][0])
    p0, p1, p2 = recordings["parts"]
    assert main(["inspect", str(p1), str(p2), str(p0), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert isinstance(payload, dict)  # one recording, not a list of three
    assert payload["parts"] == [str(p0), str(p1), str(p2)]
    assert payload["message_count"] == whole.message_count
    assert payload["start_ns"] == whole.start_ns and payload["end_ns"] == whole.end_ns
    assert main(["inspect", str(p0), str(p1), str(p2)]) == 0
    text = capsys.readouterr().out
    assert "parts:      " in text and "split bag of 3 parts" in text


def test_split_groups_rule(recordings: dict[str, list[Path]], tmp_path: Path) -> None:
    """Joined: consecutive numbers whose times follow on (also the last parts only, as
    ``--max-splits`` keeps them). Kept apart: a missing part, overlapping recordings,
    zero-padded numbers, another prefix."""
    rows = _messages(recordings["whole"][0])
    cut = [0, len(rows) // 3, 2 * len(rows) // 3, len(rows)]

    def parts(names: list[str], pieces: list[int], shifts: list[int] | None = None) -> list[Path]:
        folder = tmp_path / names[0].replace(".", "-")
        folder.mkdir()
        out = []
        for name, piece, shift in zip(names, pieces, shifts or [0] * len(names), strict=True):
            _write(folder / name, rows[cut[piece] : cut[piece + 1]], shift)
            out.append(folder / name)
        return out

    late = parts(["r_7.bag", "r_8.bag", "r_9.bag"], [0, 1, 2])
    assert split_groups(late[::-1]) == [tuple(late)]
    gap = parts(["g_0.bag", "g_2.bag"], [0, 2])
    assert split_groups(gap) == [(gap[0],), (gap[1],)]
    padded = parts(["episode_000000.bag", "episode_000001.bag"], [0, 1])
    assert split_groups(padded) == [(padded[0],), (padded[1],)]
    apart = parts(["a_0.bag", "a_1.bag"], [0, 1], [0, 5 * 1_000_000_000])
    assert split_groups(apart) == [(apart[0],), (apart[1],)]
    same_time = parts(["o_0.bag", "o_1.bag"], [0, 0])  # two robots recorded at once
    assert split_groups(same_time) == [(same_time[0],), (same_time[1],)]
    eps = recordings["episodes"]
    assert split_groups(eps) == [(eps[0],), (eps[1],)]
    mixed = parts(["x_0.bag", "y_1.bag"], [0, 1])
    assert split_groups(mixed) == [(mixed[0],), (mixed[1],)]
    assert split_groups([recordings["whole"][0]]) == [(recordings["whole"][0],)]


def test_a_later_part_alone_says_to_pass_all_parts(
    recordings: dict[str, list[Path]], tmp_path: Path
) -> None:
    with pytest.raises(MappingError) as err:
        _convert([recordings["parts"][1]], tmp_path / "out")
    assert "topic '/scene_state' not found" in str(err.value)
    assert "part 1 of a split recording" in str(err.value) and "rec_*.bag" in str(err.value)
