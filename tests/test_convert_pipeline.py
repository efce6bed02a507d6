"""The converter pipeline on hand-made recordings with exact, known timestamps.

The recordings here are in-memory implementations of frtc's own reader contract
(``frtc_data.readers.base.Recording``) holding dict payloads, as JSON channels decode to; the
output goes through the real LeRobot writer and is read back with ``LeRobotDataset``.
Images are raw ``rgb8`` frames whose pixels encode the sample index (``value = 8 * index``),
so a test can tell which sample landed in which frame after lossy video encoding.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from frtc_data.convert.mapping import parse_mapping
from frtc_data.convert.pipeline import ConvertOptions, convert
from frtc_data.errors import FrtcUserError
from frtc_data.readers.base import Message, SalvageInfo, TopicInfo

MS = 1_000_000
IMG = "sensor_msgs/msg/Image"
JOINTS = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"


class MemoryRecording:
    """A recording held in memory: ``(topic, msgtype, log_ns, payload)`` tuples."""

    def __init__(self, path: Path, items: list[tuple[str, str, int, Any]]) -> None:
        self.path = path
        self.salvage = SalvageInfo()
        self._items = sorted(items, key=lambda m: m[2])  # stable: ties keep insertion order

    def topics(self) -> dict[str, TopicInfo]:
        out: dict[str, TopicInfo] = {}
        for topic, msgtype, _, _ in self._items:
            count = out[topic].count + 1 if topic in out else 1
            out[topic] = TopicInfo(topic, msgtype, "json", count)
        return out

    def start_ns(self) -> int | None:
        return self._items[0][2] if self._items else None

    def end_ns(self) -> int | None:
        return self._items[-1][2] if self._items else None

    def messages(self, topics: Collection[str] | None = None) -> Iterator[Message]:
        for topic, msgtype, log_ns, payload in self._items:
            if topics is None or topic in topics:
                yield Message(topic, msgtype, log_ns, b"", lambda _raw, p=payload: p)

    def close(self) -> None:
        pass

    def __enter__(self) -> MemoryRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def stamp(ns: int) -> dict[str, Any]:
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": ""}


def joint_msg(ns: int, values: list[float]) -> dict[str, Any]:
    names = [f"j{i}" for i in range(len(values))]
    return {
        "header": stamp(ns),
        "name": names,
        "position": np.array(values),
        "velocity": [],
        "effort": [],
    }


def image_msg(ns: int, index: int, size: int = 64) -> dict[str, Any]:
    pixels = np.full((size, size, 3), 8 * index, dtype=np.uint8)
    pixels[:8, :8] = (255, 0, 0)  # a red corner: colour order check
    return {
        "header": stamp(ns),
        "height": size,
        "width": size,
        "encoding": "rgb8",
        "is_bigendian": 0,
        "step": 3 * size,
        "data": pixels.tobytes(),
    }


def run(
    tmp_path: Path,
    recordings: dict[str, list[tuple[str, str, int, Any]]],
    mapping: dict[str, Any],
    **opts: Any,
) -> tuple[dict[str, Any], Path]:
    paths = [tmp_path / name for name in recordings]
    by_path = {tmp_path / name: items for name, items in recordings.items()}
    out = tmp_path / "out"
    options = ConvertOptions(
        progress=False, opener=lambda p: MemoryRecording(p, by_path[Path(p)]), **opts
    )
    report = convert(paths, parse_mapping(mapping), out, options)
    return report, out


def load(out: Path) -> LeRobotDataset:
    return LeRobotDataset("frtc/test", root=out, video_backend="pyav")


def arm_stream(topic: str, t0: int, period_ns: int, n: int, skew: int = 0) -> list[tuple]:
    """Joint samples ``k`` at header ``t0 + k * period`` with value ``k``, logged ``skew`` later."""
    return [
        (topic, JOINTS, t0 + k * period_ns + skew, joint_msg(t0 + k * period_ns, [k, -k]))
        for k in range(n)
    ]


def test_exact_as_of_alignment_numeric(tmp_path: Path) -> None:
    # state at 100 Hz from t=1.000 s, action at 50 Hz from 1.003 s; grid 10 fps.
    t0 = 1_000 * MS
    items = arm_stream("/follower", t0, 10 * MS, 101) + arm_stream(
        "/leader", t0 + 3 * MS, 20 * MS, 50
    )
    mapping = {
        "fps": 10,
        "clock": "header",
        "max_age": 0.05,
        "features": {
            "observation.state": [{"topic": "/follower", "field": "position"}],
            "action": [{"topic": "/leader", "field": "position", "select": [0]}],
        },
    }
    report, out = run(tmp_path, {"a.bag": items}, mapping)
    ds = load(out)
    t_start = t0 + 3 * MS  # latest first sample
    t_end = t0 + 3 * MS + 49 * 20 * MS  # earliest last sample (leader)
    ticks = [t_start + f * 100 * MS for f in range(10) if t_start + f * 100 * MS <= t_end]
    assert ds.meta.total_frames == len(ticks) == 10
    for f, tick in enumerate(ticks):
        row = ds[f]
        expect_state = (tick - t0) // (10 * MS)  # latest sample at or before the tick
        expect_action = (tick - (t0 + 3 * MS)) // (20 * MS)
        assert row["observation.state"].tolist() == [expect_state, -expect_state]
        assert row["action"].reshape(-1).tolist() == [expect_action]
    assert ds.meta.features["observation.state"]["names"] == ["j0", "j1"]
    ep = report["episodes"][0]
    assert ep["frames"] == 10 and ep["stale_ticks"] == 0
    topics = report["inputs"][0]["topics"]
    for name, acc in topics.items():
        assert acc["messages"] == acc["used"] + sum(acc["unused"].values()), name
    assert topics["/leader"]["used"] == 10


def test_images_pick_latest_at_or_before_and_keep_rgb(tmp_path: Path) -> None:
    # camera at 30 Hz whose stamps lag the log time by 40 ms; joints at 100 Hz.
    t0 = 2_000 * MS
    period = 33_333_333
    cam = [
        ("/cam", IMG, t0 + k * period + 40 * MS, image_msg(t0 + k * period, k)) for k in range(20)
    ]
    items = cam + arm_stream("/follower", t0, 10 * MS, 66)
    mapping = {
        "fps": 15,
        "features": {
            "observation.images.front": {"topic": "/cam"},
            "observation.state": [{"topic": "/follower", "field": "position"}],
        },
    }
    report, out = run(tmp_path, {"a.bag": items}, mapping)
    ds = load(out)
    n = ds.meta.total_frames
    assert n == report["episodes"][0]["frames"] > 5
    for f in range(n):
        tick = t0 + (2 * f * 1_000_000_000 + 15) // 30
        expect = max(k for k in range(20) if t0 + k * period <= tick)
        img = (ds[f]["observation.images.front"].numpy() * 255).round()  # [3, H, W]
        centre = img[:, 32:, 32:].mean(axis=(1, 2))
        assert abs(centre.mean() - 8 * expect) < 3, (f, expect, centre)
        corner = img[:, 2:6, 2:6].mean(axis=(1, 2))
        assert corner[0] > 200 and corner[1] < 60 and corner[2] < 60  # red stays red (RGB)
    stream = next(s for s in report["episodes"][0]["streams"] if s["topic"] == "/cam")
    assert stream["clock"] == "header"
    assert stream["skew_ms"]["median"] == pytest.approx(-40, abs=0.01)
