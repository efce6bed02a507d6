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
from frtc_data.convert.report import summary
from frtc_data.convert.scan import MAX_UNSTAMPED_SHARE, TopicScan
from frtc_data.convert.write import MAX_IN_FLIGHT
from frtc_data.errors import FrtcUserError
from frtc_data.readers.base import Message, SalvageInfo, TopicInfo

MS = 1_000_000
T0 = 1_000 * MS  # a start time for tests: a zero header stamp means "no stamp"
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


def state_action_mapping(**extra: Any) -> dict[str, Any]:
    return {
        "fps": 10,
        "features": {
            "observation.state": [{"topic": "/follower", "field": "position"}],
            "action": [{"topic": "/leader", "field": "position"}],
        },
        **extra,
    }


def gappy(t0: int, n: int = 30, gap: range = range(10, 18)) -> list[tuple]:
    """Follower at 10 Hz with samples ``gap`` missing; leader at 100 Hz throughout."""
    follower = [s for k, s in enumerate(arm_stream("/follower", t0, 100 * MS, n)) if k not in gap]
    return follower + arm_stream("/leader", t0, 10 * MS, 10 * (n - 1) + 1)


def test_stale_hold_keeps_latest_and_counts(tmp_path: Path) -> None:
    report, out = run(tmp_path, {"a.bag": gappy(T0)}, state_action_mapping(max_age=0.25))
    ds = load(out)
    assert ds.meta.total_frames == 30
    # ticks at k*100 ms; samples 10..17 missing -> ticks 10..17 hold sample 9.
    assert [int(ds[f]["observation.state"][0]) for f in range(8, 20)] == [
        8,
        9,
        9,
        9,
        9,
        9,
        9,
        9,
        9,
        9,
        18,
        19,
    ]
    ep = report["episodes"][0]
    follower = next(s for s in ep["streams"] if s["topic"] == "/follower")
    assert follower["stale_ticks"] == 6  # ticks 12..17 are > 250 ms after sample 9
    assert ep["stale_ticks"] == 6


def test_stale_drop_episode_keeps_the_good_input(tmp_path: Path) -> None:
    good = arm_stream("/follower", T0, 100 * MS, 30) + arm_stream("/leader", T0, 10 * MS, 291)
    report, out = run(
        tmp_path,
        {"bad.bag": gappy(T0), "good.bag": good},
        state_action_mapping(on_stale="drop_episode"),
    )
    ds = load(out)
    assert ds.meta.total_episodes == 1 and ds.meta.total_frames == 30
    assert report["dropped_episodes"][0]["input"].endswith("bad.bag")
    assert "stale" in report["dropped_episodes"][0]["reason"]
    bad_topics = report["inputs"][0]["topics"]
    assert (
        bad_topics["/follower"]["unused"]["dropped_episodes"] == bad_topics["/follower"]["messages"]
    )


def test_stale_error_names_stream_and_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match=r"stale ticks in observation.state\[0\] <- /follower"):
        run(tmp_path, {"a.bag": gappy(T0)}, state_action_mapping(on_stale="error"))
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir()] == []


def test_every_episode_dropped_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match=r"no episode was written.*stale"):
        run(tmp_path, {"a.bag": gappy(T0)}, state_action_mapping(on_stale="drop_episode"))
    assert list(tmp_path.iterdir()) == []


def test_split_on_marker_with_task_texts(tmp_path: Path) -> None:
    t0 = 10_000 * MS
    items = arm_stream("/follower", t0, 10 * MS, 300) + arm_stream("/leader", t0, 10 * MS, 300)
    # markers without a header (std_msgs/String): placed by the streams' capture-log offset (0 here)
    items += [
        ("/marker", STRING, t0 + s * MS, {"data": f"task {i}"})
        for i, s in enumerate([500, 1500, 2200])
    ]
    report, out = run(
        tmp_path,
        {"a.bag": items},
        state_action_mapping(episodes={"split_on": "/marker", "task_field": "data"}),
    )
    ds = load(out)
    assert ds.meta.total_episodes == 3
    frames = [e["frames"] for e in report["episodes"]]
    assert frames == [10, 7, 8]  # [0.5, 1.5), [1.5, 2.2), [2.2, 2.99]
    first = [int(ds[i]["observation.state"][0]) for i in (0, 10, 17)]
    assert first == [50, 150, 220]  # each episode's first tick sits on its marker
    tasks = [ds[i]["task"] for i in (0, 10, 17)]
    assert tasks == ["task 0", "task 1", "task 2"]
    acc = report["inputs"][0]["topics"]["/follower"]
    assert acc["unused"]["before_first_tick"] == 50  # before the first marker
    assert acc["messages"] == acc["used"] + sum(acc["unused"].values())


def test_out_of_order_and_duplicate_stamps(tmp_path: Path) -> None:
    t0 = 5_000 * MS
    follower = arm_stream("/follower", t0, 100 * MS, 20)
    follower[5], follower[6] = follower[6], follower[5]  # logged swapped (stamps out of log order)
    follower = [
        (t, m, log + (MS if i in (5, 6) else 0), p) for i, (t, m, log, p) in enumerate(follower)
    ]
    # a second message with sample 10's stamp, logged just after it
    dup = ("/follower", JOINTS, t0 + 1_000 * MS + 1, joint_msg(t0 + 1_000 * MS, [99, 99]))
    items = [*follower, dup, *arm_stream("/leader", t0, 10 * MS, 191)]
    report, out = run(tmp_path, {"a.bag": items}, state_action_mapping())
    ds = load(out)
    values = [int(ds[f]["observation.state"][0]) for f in range(ds.meta.total_frames)]
    assert values[4:8] == [4, 5, 6, 7]  # sample k at tick k despite the swapped log order
    assert values[10] == 99  # duplicate stamp: the one logged last wins
    acc = report["inputs"][0]["topics"]["/follower"]
    assert acc["messages"] == 21 and acc["used"] == 20 and acc["unused"]["superseded"] == 1


def test_action_from_state_shift(tmp_path: Path) -> None:
    items = arm_stream("/follower", T0, 100 * MS, 20)
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [{"topic": "/follower", "field": "position"}],
            "action": {"from": "observation.state", "shift": 2},
        },
    }
    report, out = run(tmp_path, {"a.bag": items}, mapping)
    ds = load(out)
    assert ds.meta.total_frames == 18 == report["episodes"][0]["frames"]
    for f in (0, 9, 17):
        assert int(ds[f]["observation.state"][0]) == f
        assert int(ds[f]["action"][0]) == f + 2
    assert ds.meta.features["action"]["names"] == ds.meta.features["observation.state"]["names"]


def test_latched_topic_holds_and_does_not_bound_the_end(tmp_path: Path) -> None:
    items = arm_stream("/follower", T0, 100 * MS, 20)
    items.append(("/scene", "std_msgs/msg/Float64MultiArray", 300 * MS, {"data": [7.0, 8.0]}))
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [
                {"topic": "/follower", "field": "position"},
                {"topic": "/scene", "field": "data", "latched": True},
            ]
        },
    }
    report, out = run(tmp_path, {"a.bag": items}, mapping)
    ds = load(out)
    assert ds.meta.total_frames == 20  # from the follower's first sample, not the scene's
    assert ds[0]["observation.state"].tolist() == [0, 0, 7, 8]
    assert ds[19]["observation.state"].tolist() == [19, -19, 7, 8]
    assert report["episodes"][0]["stale_ticks"] == 0


def test_header_clock_falls_back_to_log_time_per_stream(tmp_path: Path) -> None:
    items = arm_stream("/follower", 1_000 * MS, 100 * MS, 20)
    items += [
        (
            "/cmd",
            "geometry_msgs/msg/Twist",
            1_050 * MS + k * 100 * MS,
            {"linear": {"x": k, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": 0}},
        )
        for k in range(19)
    ]
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [{"topic": "/follower", "field": "position"}],
            "action": [{"topic": "/cmd", "field": "linear.x"}],
        },
    }
    report, out = run(tmp_path, {"a.bag": items}, mapping)
    streams = {s["topic"]: s for s in report["episodes"][0]["streams"]}
    assert streams["/follower"]["clock"] == "header"
    assert streams["/cmd"]["clock"] == "log" and "no capture stamp" in streams["/cmd"]["clock_note"]
    ds = load(out)
    # t_start = the /cmd stream's first log time, 1.050 s: ticks 1.05, 1.15, ... s
    assert [int(ds[f]["observation.state"][0]) for f in range(3)] == [0, 1, 2]
    assert [int(ds[f]["action"]) for f in range(3)] == [0, 1, 2]
    assert ds.meta.total_frames == 19


SIM_LAG = 1_000_000 * MS  # sim-time header stamps run 1000 s behind the log time


def unstamp(items: list[tuple], *indices: int) -> list[tuple]:
    """Zero the header stamp of the messages at ``indices`` (before ``/clock`` arrived)."""
    for i in indices:
        items[i][3]["header"] = stamp(0)
    return items


def test_few_unstamped_messages_are_left_out_on_the_header_clock(tmp_path: Path) -> None:
    t0 = 5_000 * MS
    follower = unstamp(arm_stream("/follower", t0, 100 * MS, 20, skew=SIM_LAG), 0, 10)
    cam = [
        ("/cam", IMG, t0 + k * 100 * MS + SIM_LAG, image_msg(t0 + k * 100 * MS, k))
        for k in range(20)
    ]
    items = follower + unstamp(cam, 0) + arm_stream("/leader", t0, 10 * MS, 191, skew=SIM_LAG)
    mapping = state_action_mapping(
        features={
            "observation.images.front": {"topic": "/cam"},
            "observation.state": [{"topic": "/follower", "field": "position"}],
            "action": [{"topic": "/leader", "field": "position"}],
        }
    )
    report, out = run(tmp_path, {"a.bag": items}, mapping)
    ds = load(out)
    # the first placed follower and camera samples are k = 1: ticks t0 + (f + 1) * 100 ms
    assert ds.meta.total_frames == 19
    expect = [k if k != 10 else 9 for k in range(1, 20)]  # unstamped sample 10: 9 is held
    assert [int(ds[f]["observation.state"][0]) for f in range(19)] == expect
    for f in (0, 9):
        centre = (ds[f]["observation.images.front"].numpy() * 255)[:, 32:, 32:].mean()
        assert abs(centre - 8 * (f + 1)) < 3, f
    streams = {s["topic"]: s for s in report["episodes"][0]["streams"]}
    assert {s["clock"] for s in streams.values()} == {"header"}
    assert (streams["/follower"]["unstamped"], streams["/cam"]["unstamped"]) == (2, 1)
    assert streams["/follower"]["clock_note"] == ""
    topics = report["inputs"][0]["topics"]
    assert topics["/follower"]["unused"]["no_capture_stamp"] == 2
    assert topics["/leader"]["unused"]["no_capture_stamp"] == 0
    for name, acc in topics.items():
        assert acc["messages"] == acc["used"] + sum(acc["unused"].values()), name
    text = summary(report)
    assert "/follower: 2 of 20 messages have no capture stamp" in text
    assert "/cam: 1 of 20 messages have no capture stamp" in text


@pytest.mark.parametrize(("missing", "clock"), [(0, "header"), (4, "header"), (5, "log")])
def test_header_clock_kept_below_the_unstamped_share(missing: int, clock: str) -> None:
    assert MAX_UNSTAMPED_SHARE == 0.5
    scan = TopicScan("/t", "/t", JOINTS, image=False)
    scan.log_ns.extend(range(1_000, 11_000, 1_000))
    scan.capture_ns.extend([0] * missing + list(range(1, 11 - missing)))
    scan.finish("header")
    assert scan.clock == clock and scan.times is not None
    assert scan.unstamped == (missing if clock == "header" else 0)
    assert scan.times.count == (10 - missing if clock == "header" else 10)
    assert ("log time used" in scan.clock_note) == (clock == "log")


def test_mostly_unstamped_stream_uses_log_time_and_the_error_names_it(tmp_path: Path) -> None:
    t0 = 5_000 * MS
    follower = unstamp(arm_stream("/follower", t0, 100 * MS, 20, skew=SIM_LAG), *range(15))
    items = follower + arm_stream("/leader", t0, 10 * MS, 191, skew=SIM_LAG)
    with pytest.raises(
        FrtcUserError,
        match=r"/follower starts at 1005\.000 s \(log clock\), after /leader ends at 6\.900 s "
        r"\(header clock\); /follower: 15 of 20 messages have no capture stamp: log time used; "
        r"check clock: header vs log",
    ):
        run(tmp_path, {"a.bag": items}, state_action_mapping())


def test_nonfinite_values_are_counted_and_kept(tmp_path: Path) -> None:
    follower = arm_stream("/follower", 1_000 * MS, 100 * MS, 20)
    follower[5][3]["position"] = np.array([np.nan, -5.0])
    leader = arm_stream("/leader", 1_000 * MS, 10 * MS, 191)
    leader[3][3]["position"] = np.array([np.inf, 0.0])  # superseded: never written
    report, out = run(tmp_path, {"a.bag": follower + leader}, state_action_mapping())
    ds = load(out)
    assert np.isnan(float(ds[5]["observation.state"][0]))
    assert float(ds[5]["observation.state"][1]) == -5.0
    assert report["episodes"][0]["nonfinite_values"] == {"observation.state": 1}
    assert report["totals"]["nonfinite_values"] == {"observation.state": 1}
    assert "warning: observation.state: 1 non-finite values (NaN/inf) in 1 of 1 episodes" in (
        summary(report)
    )


def test_missing_topic_lists_closest(tmp_path: Path) -> None:
    items = arm_stream("/follower/joint_states", T0, 100 * MS, 5)
    mapping = {
        "fps": 10,
        "features": {
            "observation.state": [{"topic": "/folower/joint_states", "field": "position"}]
        },
    }
    with pytest.raises(
        FrtcUserError,
        match=r"'/folower/joint_states' not found in .*a.bag; closest: /follower/joint_states",
    ):
        run(tmp_path, {"a.bag": items}, mapping)


def test_existing_output_needs_overwrite(tmp_path: Path) -> None:
    items = arm_stream("/follower", T0, 100 * MS, 5)
    mapping = {
        "fps": 10,
        "features": {"observation.state": [{"topic": "/follower", "field": "position"}]},
    }
    run(tmp_path, {"a.bag": items}, mapping)
    with pytest.raises(FrtcUserError, match="already exists: pass --overwrite"):
        run(tmp_path, {"a.bag": items}, mapping)
    items2 = arm_stream("/follower", T0, 100 * MS, 8)
    run(tmp_path, {"a.bag": items2}, mapping, overwrite=True)
    assert load(tmp_path / "out").meta.total_frames == 8


def test_streams_that_never_overlap_fail_clearly(tmp_path: Path) -> None:
    items = arm_stream("/follower", T0, 100 * MS, 5) + arm_stream(
        "/leader", 10_000 * MS, 100 * MS, 5
    )
    with pytest.raises(
        FrtcUserError,
        match=r"do not overlap in time: /leader starts at 10\.000 s \(header clock\), after "
        r"/follower ends at 1\.400 s \(header clock\); check clock: header vs log$",
    ):
        run(tmp_path, {"a.bag": items}, state_action_mapping())


def test_pass_two_decodes_only_selected_images_with_a_bounded_buffer(tmp_path: Path) -> None:
    # a 30 Hz camera on a 5 fps grid, with its stamps out of log order in places
    highs = []
    for seconds in (2, 8):
        t0 = 1_000 * MS
        period = 33_333_333
        cam = [
            (
                "/cam",
                IMG,
                t0 + k * period + (60 * MS if k % 7 == 3 else 0),
                image_msg(t0 + k * period, k % 32),
            )
            for k in range(30 * seconds)
        ]
        items = cam + arm_stream("/follower", t0, 10 * MS, 100 * seconds)
        mapping = {
            "fps": 5,
            "features": {
                "observation.images.front": {"topic": "/cam"},
                "observation.state": [{"topic": "/follower", "field": "position"}],
            },
        }
        report, _ = run(tmp_path / str(seconds), {"a.bag": items}, mapping)
        stats = report["inputs"][0]
        frames = report["episodes"][0]["frames"]
        assert stats["decoded_images"] == frames  # one distinct sample per tick at 5 of 30 Hz
        highs.append(stats["max_buffered_images"])
    # decodes run at most MAX_IN_FLIGHT ahead, plus finished decodes waiting behind the
    # out-of-order sample (how many depends on thread timing): bounded, not the length
    assert max(highs) <= 2 * MAX_IN_FLIGHT + 2, highs
    assert highs[1] < 30 * 8 / 6 / 2, highs  # far below the 8 s run's 40 decoded frames


def test_too_narrow_camera_is_a_clear_error_not_a_crash(tmp_path: Path) -> None:
    # SVT-AV1 (LeRobot's default) dies with SIGFPE on frames narrower than ~26 px
    cam = [
        ("/cam", IMG, 1_000 * MS + k * 100 * MS, image_msg(1_000 * MS + k * 100 * MS, k, 16))
        for k in range(5)
    ]
    mapping = {"fps": 10, "features": {"observation.images.front": {"topic": "/cam"}}}
    with pytest.raises(FrtcUserError, match=r"16 px wide.*resize: \[16, 32\]"):
        run(tmp_path, {"a.bag": cam}, mapping)
    assert list(tmp_path.iterdir()) == []
