"""``convert`` on the real recordings of ``shared/conformance`` with the mappings there.

What each must give is stated in ``shared/conformance/README.md``; every output must load in
``LeRobotDataset``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from frtc_data.convert.mapping import load_mapping
from frtc_data.convert.pipeline import ConvertOptions, convert

pytestmark = pytest.mark.integration

# (mapping, recording, state dim, action dim, fps, seconds of frames or None, frames or None)
CASES = [
    ("turtlesim_teleop", "rosbagjs/example.bag", 5, 2, 10, 16.6, None),
    ("turtlesim_teleop", "rosbagjs/example-lz4.bag", 5, 2, 10, 16.6, None),
    ("turtlesim_teleop", "rosbagjs/example-bz2.bag", 5, 2, 10, 16.6, None),
    ("nav2_odom", "evo/nav2_turtlebot.mcap", 7, 6, 20, 96.7, None),
    ("evo_poses", "evo/ROS_example.bag", 7, 3, 10, 730.8, None),
    ("cdr_basic_types", "rosbag2/mcap_cdr_test", 5, 2, 20, None, 3),
    ("cdr_basic_types", "rosbag2/sqlite3_cdr_test", 5, 2, 20, None, 3),
    ("pr2_stereo_bayer", "jsk/test-button-light.bag", 9, 9, 2, None, None),
    ("pr2_joints", "jsk/pr1012_sensors.bag", 45, 45, 30, 13.4, None),
]


@pytest.fixture(scope="module")
def converted(conformance_dir: Path, tmp_path_factory: pytest.TempPathFactory):
    """Convert each (mapping, recording) once per module: ``get(mapping, rec) -> (report, ds)``."""
    done: dict[tuple[str, str], tuple[dict, LeRobotDataset]] = {}

    def get(mapping: str, rec: str) -> tuple[dict, LeRobotDataset]:
        if (mapping, rec) not in done:
            out = tmp_path_factory.mktemp(mapping) / "ds"
            spec = load_mapping(conformance_dir / "mappings" / f"{mapping}.yaml")
            report = convert([conformance_dir / rec], spec, out, ConvertOptions(progress=False))
            ds = LeRobotDataset("frtc/conformance", root=out, video_backend="pyav")
            done[(mapping, rec)] = (report, ds)
        return done[(mapping, rec)]

    return get


@pytest.mark.parametrize(("mapping", "rec", "state", "action", "fps", "seconds", "frames"), CASES)
def test_conformance_mapping_converts(
    converted,
    mapping: str,
    rec: str,
    state: int,
    action: int,
    fps: int,
    seconds: float | None,
    frames: int | None,
) -> None:
    report, ds = converted(mapping, rec)
    assert ds.fps == fps
    assert tuple(ds.meta.features["observation.state"]["shape"]) == (state,)
    assert tuple(ds.meta.features["action"]["shape"]) == (action,)
    n = ds.meta.total_frames
    if seconds is not None:
        assert abs(n / fps - seconds) <= 0.15, n / fps
    if frames is not None:
        assert n == frames
    last = ds[n - 1]
    assert (
        last["observation.state"].shape == (state,) and np.isfinite(last["observation.state"]).all()
    )
    for acc in report["inputs"][0]["topics"].values():
        assert acc["messages"] == acc["used"] + sum(acc["unused"].values())


def test_nav2_reports_the_header_log_skew(converted) -> None:
    report, _ = converted("nav2_odom", "evo/nav2_turtlebot.mcap")
    stream = report["episodes"][0]["streams"][0]
    assert stream["clock"] == "header"
    assert abs(abs(stream["skew_ms"]["median"]) / 1e3 - 1.78e9) < 0.01e9


def test_pr2_bayer_is_demosaiced_without_colour_cast(converted) -> None:
    _, ds = converted("pr2_stereo_bayer", "jsk/test-button-light.bag")
    assert tuple(ds.meta.features["observation.images.left"]["shape"]) == (480, 640, 3)
    rgb = ds[5]["observation.images.left"].numpy().reshape(3, -1).mean(axis=1)
    red, green, blue = rgb
    # grey panel + yellow lights: red ~ green >= blue. A wrong Bayer pattern swaps red and
    # blue (purple cast) or puts green far above both (green cast).
    assert abs(red - green) / green < 0.25 and blue < red and blue < green
    # action = state of the next tick (shift 1)
    assert ds[0]["action"].tolist() == ds[1]["observation.state"].tolist()
