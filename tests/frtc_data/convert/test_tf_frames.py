"""``frame:`` maps one frame of a ``/tf`` fed by several publishers: the transform to that
child frame, from the messages that hold it, on its own stamps.

Before, such a ``/tf`` was refused (the values would switch frames from message to message), so
an end effector's or a base's pose recorded only as tf could not be mapped. The real
recordings are the conformance set's: a TurtleBot's nav2 MCAP (odometry, wheels and amcl on one
``/tf``) and a PR2 bag (``/tf`` with 12 frame sets, the gripper tool frames among them).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from frtc_data.cli.main import main
from tests.fixtures.ros_messages import NS, failed_cleanly, header, one_line_error, write_messages

T0 = 1_700_000_000 * NS
TF = "tf2_msgs/msg/TFMessage"


def _convert(tmp_path: Path, recording: Path, features: dict[str, Any], fps: int = 10) -> Path:
    """Convert into ``tmp_path/out`` (its report: ``tmp_path/report.json``)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    mapping = tmp_path / "tf.yaml"
    mapping.write_text(yaml.safe_dump({"fps": fps, "features": features}))
    out = tmp_path / "out"
    argv = ["convert", str(recording), "--mapping", str(mapping), "--output", str(out), "--quiet"]
    assert main([*argv, "--report", str(tmp_path / "report.json")]) == 0
    return out


def _state(out: Path) -> np.ndarray:
    rows = pd.concat(pd.read_parquet(p) for p in sorted((out / "data").rglob("*.parquet")))
    return np.stack(rows["observation.state"].to_numpy())


def _transforms(recording: Path, child: str) -> list[tuple[int, np.ndarray]]:
    """``(header stamp ns, [x y z qx qy qz qw])`` of every transform to ``child`` in ``/tf``."""
    out = []
    with AnyReader([recording]) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf"]
        for conn, _, raw in reader.messages(connections=conns):
            for t in reader.deserialize(raw, conn.msgtype).transforms:
                if t.child_frame_id.strip("/") == child:
                    p, q = t.transform.translation, t.transform.rotation
                    stamp = t.header.stamp.sec * NS + t.header.stamp.nanosec
                    out.append((stamp, np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w])))
    return out


@pytest.mark.integration
def test_one_frame_of_a_shared_tf_is_its_own_stream(conformance_dir: Path, tmp_path: Path) -> None:
    recording = conformance_dir / "evo" / "nav2_turtlebot.mcap"
    features = {
        "observation.state": [{"topic": "/tf", "frame": "base_link"}],
        "action": {"from": "observation.state", "shift": 1},
    }
    out = _convert(tmp_path, recording, features)
    info = json.loads((out / "meta" / "info.json").read_text())
    names = info["features"]["observation.state"]["names"]
    assert names[:3] == [f"transform.translation.{a}" for a in "xyz"] and len(names) == 7
    state = _state(out)
    truth = _transforms(recording, "base_link")
    poses = np.stack([p for _, p in truth])
    # every frame is one of base_link's own transforms (none of the wheels' or amcl's values)
    nearest = np.abs(state[:, None, :] - poses[None].astype(np.float32)).max(axis=2).min(axis=1)
    assert nearest.max() < 1e-6
    assert np.ptp(state[:, 0]) > 0.1  # the robot drives: the pose moves
    report = json.loads((out.parent / "report.json").read_text())
    stream = report["episodes"][0]["streams"][0]
    assert stream["topic"] == "/tf [base_link]" and stream["clock"] == "header"
    # its messages are base_link's (the odometry's), not every /tf message
    assert report["inputs"][0]["topics"]["/tf [base_link]"]["messages"] == len(truth)


@pytest.mark.integration
def test_ros1_frames_with_a_leading_slash_and_a_misspelt_frame(
    conformance_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = conformance_dir / "jsk" / "pr1012_sensors.bag"  # ROS1 tf: "/l_gripper_tool_frame"
    features = {
        "observation.state": [
            {"topic": "/tf", "frame": "l_gripper_tool_frame", "field": "transform.translation"},
            {"topic": "/joint_states", "field": "position", "select": [0, 1]},
        ],
        "action": {"from": "observation.state", "shift": 1},
    }
    state = _state(_convert(tmp_path / "ok", recording, features))
    truth = np.stack([p[:3] for _, p in _transforms(recording, "l_gripper_tool_frame")])
    nearest = np.abs(state[:, None, :3] - truth[None].astype(np.float32)).max(axis=2).min(axis=1)
    assert nearest.max() < 1e-6 and state.shape[1] == 5

    features["observation.state"][0]["frame"] = "l_griper_tool_frame"
    (tmp_path / "bad").mkdir()
    mapping = tmp_path / "bad" / "tf.yaml"
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": features}))
    out = tmp_path / "bad" / "out"
    code = main(["convert", str(recording), "--mapping", str(mapping), "--output", str(out)])
    failed_cleanly(
        code, capsys.readouterr().err, out,
        "topic /tf: no message in", "holds frame 'l_griper_tool_frame'",
        "did you mean '/l_gripper_tool_frame'", "its messages hold the frames /base_bellow_link",
    )  # fmt: skip


def _tf(store: Any, stamp: int, *frames: tuple[str, str, float]) -> Any:
    """A TFMessage of ``(parent, child, x)`` transforms stamped ``stamp``."""
    types = store.types
    out = []
    for parent, child, x in frames:
        transform = types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
            rotation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        out.append(
            types["geometry_msgs/msg/TransformStamped"](
                header=header(store, stamp, parent), child_frame_id=child, transform=transform
            )
        )
    return types[TF](transforms=out)


@pytest.mark.parametrize("ros1", [True, False])
def test_each_frame_takes_its_own_stamps_and_a_reparented_frame_is_refused(
    ros1: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # Noetic's store lacks tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    rows = []
    for i in range(40):  # the arm's publisher at 20 Hz, the base's at 10 Hz, on one /tf
        t = T0 + i * NS // 20
        rows.append((t + NS // 100, "/tf", TF, _tf(store, t, ("base", "ee", 0.01 * i))))
        if i % 2 == 0:
            rows.append((t + NS // 50, "/tf", TF, _tf(store, t, ("odom", "base", 5.0 + i))))
    path = tmp_path / ("tf.bag" if ros1 else "tf2")
    write_messages(path, ros1, store, rows)
    features = {
        "observation.state": [{"topic": "/tf", "frame": "ee"}, {"topic": "/tf", "frame": "base"}],
        "action": {"from": "observation.state", "shift": 1},
    }
    state = _state(_convert(tmp_path / "ok", path, features, fps=10))
    # at tick k (0.1 s apart, from the later first sample) the ee's newest x is 0.01 * 2k and
    # the base's 5 + 2k: each frame from its own messages, on its header stamps
    k = np.arange(len(state))
    np.testing.assert_allclose(state[:, 0], 0.02 * k, atol=1e-6)
    np.testing.assert_allclose(state[:, 7], 5.0 + 2 * k, atol=1e-6)

    rows.append((T0 + 3 * NS, "/tf", TF, _tf(store, T0 + 3 * NS - NS // 10, ("map", "ee", 9.0))))
    moved = write_messages(tmp_path / ("moved.bag" if ros1 else "moved"), ros1, store, rows)
    mapping = tmp_path / "ok" / "tf.yaml"
    out = tmp_path / "moved_out"
    code = main(["convert", str(moved), "--mapping", str(mapping), "--output", str(out)])
    failed_cleanly(
        code, capsys.readouterr().err, out,
        "topic /tf: frame 'ee' is the child of 'base' and, at log time", "of 'map'",
    )  # fmt: skip


def test_frame_on_a_topic_that_is_not_tf_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.fixtures.ros_messages import joint_state

    store = get_typestore(Stores.ROS2_HUMBLE)
    rows = [(T0 + i * NS // 10, "/joints", "sensor_msgs/msg/JointState",
             joint_state(store, T0 + i * NS // 10, [0.1 * i])) for i in range(20)]  # fmt: skip
    path = write_messages(tmp_path / "joints", False, store, rows)
    mapping = tmp_path / "m.yaml"
    features = {"observation.state": {"topic": "/joints", "frame": "ee"}}
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": features}))
    code = main(["convert", str(path), "--mapping", str(mapping), "--output", str(tmp_path / "o")])
    one_line_error(code, capsys.readouterr().err, "topic /joints: frame: picks a transform")
    mapping.write_text(yaml.safe_dump({"fps": 10, "features": {
        "observation.state": {"topic": "/tf", "frame": "/ "}}}))  # fmt: skip
    code = main(["convert", str(path), "--mapping", str(mapping), "--output", str(tmp_path / "o")])
    one_line_error(code, capsys.readouterr().err, "frame must name a child frame")


@pytest.mark.integration
def test_inspect_lists_the_transforms_a_mapping_can_pick(
    conformance_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a frame name was nowhere to be seen before a mapping named it
    recording = str(conformance_dir / "evo" / "nav2_turtlebot.mcap")
    assert main(["inspect", recording, "--json"]) == 0
    topics = {t["name"]: t for t in json.loads(capsys.readouterr().out)["topics"]}
    assert topics["/tf"]["frames"] == [
        "odom -> base_link", "map -> odom", "base_link -> left_wheel", "base_link -> right_wheel"
    ]  # every publisher's (amcl's map -> odom among them)  # fmt: skip
    assert topics["/odom"]["frames"] == []
    # a tf message has no header: its transforms' stamps (sim time here, like /odom's) show
    assert topics["/tf"]["skew"]["median_s"] == pytest.approx(
        topics["/odom"]["skew"]["median_s"], abs=1.0
    )
    assert main(["inspect", recording]) == 0
    text = capsys.readouterr().out
    assert "transforms on /tf (4; a mapping reads one with {topic: /tf, frame: CHILD}, its " in text
    assert "  odom -> base_link, map -> odom, base_link -> left_wheel" in text


def _tf_rotated(
    store: Any, stamp: int, *links: tuple[str, str, tuple[float, float, float], float]
) -> Any:
    """A TFMessage of ``(parent, child, translation, angle about z)`` transforms."""
    types = store.types
    out = []
    for parent, child, (x, y, z), angle in links:
        transform = types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=types["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=float(np.sin(angle / 2)), w=float(np.cos(angle / 2))
            ),
        )
        stamped = types["geometry_msgs/msg/TransformStamped"]
        out.append(
            stamped(header=header(store, stamp, parent), child_frame_id=child, transform=transform)
        )
    return types[TF](transforms=out)


def test_a_pose_composed_through_the_tree_and_tf_static(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A two-joint arm on a pillar: /tf_static holds base -> shoulder (1 m up) and base ->
    camera; /tf the two joints. The end effector's pose in base and in the camera's frame is
    what the kinematics give, at every tick."""
    from scipy.spatial.transform import Rotation

    store = get_typestore(Stores.ROS2_HUMBLE)
    static = _tf_rotated(store, T0, ("base", "shoulder", (0.0, 0.0, 1.0), 0.0),
                         ("base", "camera", (1.0, 0.0, 0.5), np.pi / 2))  # fmt: skip
    rows = [(T0, "/tf_static", TF, static)]
    angles = []
    for i in range(40):  # the arm's robot_state_publisher at 20 Hz: both joints in one message
        t = T0 + NS // 100 + i * NS // 20
        q1, q2 = 0.05 * i, -0.03 * i
        angles.append((q1, q2))
        joints = (("shoulder", "upper", (0.0, 0.0, 0.0), q1), ("upper", "ee", (0.5, 0.0, 0.0), q2))
        rows.append((t + NS // 200, "/tf", TF, _tf_rotated(store, t, *joints)))
    path = write_messages(tmp_path / "arm", False, store, rows)
    features = {
        "observation.state": [
            {"topic": "/tf", "frame": "ee", "parent": "base"},
            {"topic": "/tf", "frame": "ee", "parent": "camera"},
        ],
        "action": {"from": "observation.state", "shift": 1},
    }
    out = _convert(tmp_path / "ok", path, features, fps=20)
    state = _state(out)
    assert state.shape == (39, 14)
    q1, q2 = np.asarray(angles[: len(state)]).T  # tick k takes the arm's message k
    ee_in_base = np.stack([0.5 * np.cos(q1), 0.5 * np.sin(q1), np.ones_like(q1)], axis=1)
    np.testing.assert_allclose(state[:, :3], ee_in_base, atol=1e-6)
    rotation = Rotation.from_quat(state[:, 3:7].astype(np.float64))
    np.testing.assert_allclose(rotation.as_rotvec()[:, 2], q1 + q2, atol=1e-6)
    cam = Rotation.from_euler("z", np.pi / 2)
    np.testing.assert_allclose(
        state[:, 7:10], cam.inv().apply(ee_in_base - [1.0, 0.0, 0.5]), atol=1e-6
    )
    report = json.loads((tmp_path / "ok" / "report.json").read_text())
    assert report["episodes"][0]["streams"][0]["topic"] == "/tf [base -> ee]"

    features["observation.state"] = [{"topic": "/tf", "frame": "ee", "parent": "odom"}]
    mapping = tmp_path / "ok" / "tf.yaml"
    mapping.write_text(yaml.safe_dump({"fps": 20, "features": features}))
    code = main(["convert", str(path), "--mapping", str(mapping), "--output", str(tmp_path / "o")])
    one_line_error(
        code, capsys.readouterr().err,
        "frames 'odom' and 'ee' are in no common tree", "base -> shoulder -> upper -> ee",
    )  # fmt: skip


V, OMEGA, JOINT_RATE = 0.5, 0.4, 0.3  # the base's speed (m/s), its yaw and the joint's (rad/s)


def _ee_in_world(t_s: float) -> np.ndarray:
    """``[x y z yaw]`` of the end effector: a base driving along x and turning at ``OMEGA``,
    and an arm link 0.5 m ahead, 0.2 m up, turning at ``JOINT_RATE`` from 0.2 rad."""
    yaw = OMEGA * t_s
    x = V * t_s + 0.5 * np.cos(yaw)
    return np.array([x, 0.5 * np.sin(yaw), 0.2, yaw + JOINT_RATE * t_s + 0.2])


def _two_rate_tree(store: Any, seconds: float, arm_until: float) -> list[tuple[int, str, str, Any]]:
    """An odometry publisher (``world -> base``, 50 Hz) and an arm's (``base -> ee``, 10 Hz,
    7 ms after the odometry's ticks, silent after ``arm_until`` s) on one ``/tf``; each
    message logged 2 ms after its stamp."""
    rows = []
    for i in range(int(seconds * 50)):
        t = i / 50
        odom = ("world", "base", (V * t, 0.0, 0.0), OMEGA * t)
        rows.append((T0 + i * NS // 50, odom))
        if i % 5 == 0 and t < arm_until:
            arm = ("base", "ee", (0.5, 0.0, 0.2), JOINT_RATE * (t + 0.007) + 0.2)
            rows.append((T0 + i * NS // 50 + 7 * NS // 1000, arm))
    return [(stamp + 2 * NS // 1000, "/tf", TF, _tf_rotated(store, stamp, link))
            for stamp, link in rows]  # fmt: skip


def _chain_picks(
    frame: str, parent: str, static: str | None, messages: Iterable[tuple[int, str, Any]]
) -> tuple[np.ndarray, np.ndarray]:
    """Every sample a ``TfChain`` of ``frame`` in ``parent`` takes from ``(log ns, topic,
    message)`` in log order: ``(stamps [n] ns, poses [n, 7] x y z qx qy qz qw)``."""
    from frtc_data.convert.tf_frames import TfChain

    chain, stamps, poses = TfChain(frame, parent, static), [], []
    for log_ns, topic, message in messages:
        picked = chain.pick(message, topic, log_ns)
        if picked is not None:
            t, q = picked[0].transform.translation, picked[0].transform.rotation
            stamps.append(picked[1])
            poses.append([t.x, t.y, t.z, q.x, q.y, q.z, q.w])
    return np.asarray(stamps, dtype=np.int64), np.asarray(poses)


def _chain_samples(rows: list[tuple[int, str, str, Any]]) -> list[tuple[int, np.ndarray]]:
    """``(stamp ns, [x y z yaw])`` of every sample a ``TfChain`` of ``ee`` in ``world`` takes."""
    from scipy.spatial.transform import Rotation

    stamps, poses = _chain_picks("ee", "world", None, ((n, t, m) for n, t, _, m in rows))
    yaw = Rotation.from_quat(poses[:, 3:]).as_rotvec()[:, 2]
    return [(int(s), np.r_[p[:3], y]) for s, p, y in zip(stamps, poses, yaw, strict=True)]


def test_links_published_at_two_rates_are_composed_at_one_time() -> None:
    """An end effector on a driving base, its two links from two publishers (50 and 10 Hz):
    each sample is the pose at its stamp, every link interpolated there as tf2 does. Composed
    from each link's latest transform instead, the arm's link is up to 93 ms older than the
    base's, 0.03 rad off at these speeds."""
    samples = _chain_samples(_two_rate_tree(get_typestore(Stores.ROS2_HUMBLE), 2.0, 9.0))
    stamps = np.array([s for s, _ in samples])
    # each arm message advances the common time twice: to the base's stamp before it, then to
    # its own once the base's next one is in
    assert len(samples) == 39 and np.all(np.diff(stamps) > 0)
    for stamp, pose in samples:
        np.testing.assert_allclose(pose, _ee_in_world((stamp - T0) / NS), atol=1e-9)


def test_a_link_that_stops_holds_its_last_transform() -> None:
    """The arm's publisher stops after 1 s: the pose goes on with the base's motion (the arm
    held at its last transform, 0.9 s) once it is 1 s behind, instead of the stream ending."""
    samples = _chain_samples(_two_rate_tree(get_typestore(Stores.ROS2_HUMBLE), 3.0, 1.0))
    times = np.array([(s - T0) / NS for s, _ in samples])
    assert times.max() > 2.9  # the base's last tick
    for t_s, (_, pose) in zip(times, samples, strict=True):
        truth = _ee_in_world(t_s)
        if t_s > 0.907 + 1.0:  # held: the arm's joint stays at its last angle
            truth[3] -= JOINT_RATE * (t_s - 0.907)
        np.testing.assert_allclose(pose, truth, atol=1e-9)
    assert not np.any((times > 0.907) & (times < 1.9)), "no sample inside the hold window"


@pytest.mark.integration
def test_a_converted_pose_through_two_rates_is_the_pose_at_its_stamp(tmp_path: Path) -> None:
    """The same tree written as a rosbag2 and converted at 10 Hz: every row is the end
    effector's pose at one stamp of the recording (composed there), not a mix of two times."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    path = write_messages(tmp_path / "rig", False, store, _two_rate_tree(store, 2.0, 9.0))
    source = {"topic": "/tf", "frame": "ee", "parent": "world"}
    features = {"observation.state": [source], "action": {"from": "observation.state", "shift": 1}}
    state = _state(_convert(tmp_path, path, features))
    from scipy.spatial.transform import Rotation

    rows = np.concatenate(
        [state[:, :3], Rotation.from_quat(state[:, 3:7]).as_rotvec()[:, 2:]], axis=1
    )
    stamps = [i / 10 + 0.007 for i in range(20)] + [i / 50 for i in range(100)]
    truth = np.stack([_ee_in_world(t) for t in stamps])
    error = np.abs(rows[:, None, :] - truth[None, :, :]).max(axis=2).min(axis=1)
    assert len(rows) >= 15 and error.max() < 1e-5


def _chain_poses(
    recording: Path, frame: str, parent: str, at: np.ndarray | None = None
) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """``frame``'s pose in ``parent`` (which must be above it) at the times ``at`` (s; default:
    every stamp of a moving link of the path), composed independently as tf2 does: each /tf
    link interpolated there (``np.interp``, scipy's ``Slerp``), /tf_static links fixed.
    ``([n, 7] x y z qx qy qz qw, the silences longer than 1 s of the path's moving links)``."""
    from scipy.spatial.transform import Rotation, Slerp

    moving: dict[str, tuple[str, list[float], list[np.ndarray], list[np.ndarray]]] = {}
    fixed: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    with AnyReader([recording]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/tf", "/tf_static")]
        for conn, _, raw in reader.messages(connections=conns):
            for t in reader.deserialize(raw, conn.msgtype).transforms:
                p, q = t.transform.translation, t.transform.rotation
                child, above = t.child_frame_id.strip("/"), t.header.frame_id.strip("/")
                pos, quat = np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])
                if conn.topic == "/tf_static":
                    fixed[child] = (above, pos, quat)
                    continue
                link = moving.setdefault(child, (above, [], [], []))
                link[1].append(t.header.stamp.sec + t.header.stamp.nanosec * 1e-9)
                link[2].append(pos)
                link[3].append(quat)
    path, f = [], frame
    while f != parent:
        path.append(f)
        f = moving[f][0] if f in moving else fixed[f][0]
    times = np.unique(np.concatenate([moving[f][1] for f in path if f in moving]))
    times = times if at is None else np.asarray(at, dtype=np.float64)
    silences: list[tuple[float, float]] = []
    pos, rot = np.zeros((len(times), 3)), Rotation.identity(len(times))
    for f in path:  # up from the frame: pose in the link's parent
        if f in fixed:
            t_link, r_link = np.tile(fixed[f][1], (len(times), 1)), Rotation.from_quat(fixed[f][2])
        else:
            stamps, order = np.unique(np.asarray(moving[f][1]), return_index=True)
            positions = np.stack(moving[f][2])[order]
            t_link = np.stack([np.interp(times, stamps, positions[:, k]) for k in range(3)], 1)
            quats = np.stack(moving[f][3])[order]
            r_link = Slerp(stamps, Rotation.from_quat(quats))(np.clip(times, stamps[0], stamps[-1]))
            silences += [(stamps[i], stamps[i + 1]) for i in np.flatnonzero(np.diff(stamps) > 1)]
        pos, rot = r_link.apply(pos) + t_link, r_link * rot
    return np.concatenate([pos, rot.as_quat()], axis=1), silences


@pytest.mark.integration
def test_a_gripper_pose_in_the_base_frame_of_a_real_pr2(
    conformance_dir: Path, tmp_path: Path
) -> None:
    recording = conformance_dir / "jsk" / "pr1012_sensors.bag"  # ROS1 names: "/base_link"
    source = {"topic": "/tf", "frame": "l_gripper_tool_frame", "parent": "base_link"}
    features = {"observation.state": [source], "action": {"from": "observation.state", "shift": 1}}
    state = _state(_convert(tmp_path, recording, features))
    truth = _chain_poses(recording, "l_gripper_tool_frame", "base_link")[0].astype(np.float32)
    sign = np.where(np.sum(state[:, None, 3:] * truth[None, :, 3:], axis=2) < 0, -1.0, 1.0)
    position = np.abs(state[:, None, :3] - truth[None, :, :3]).max(axis=2)
    rotation = np.abs(state[:, None, 3:] - sign[..., None] * truth[None, :, 3:]).max(axis=2)
    assert (position + rotation).min(axis=1).max() < 1e-5  # each frame one of the true poses
    assert 0.3 < np.linalg.norm(state[0, :3]) < 1.5  # an arm's reach, not a link's offset


@pytest.mark.integration
def test_a_robot_base_in_the_map_frame_of_a_real_nav2_run(
    conformance_dir: Path, tmp_path: Path
) -> None:
    """nav2's TurtleBot: ``map -> odom`` from amcl (post-dated, at the scans) and ``odom ->
    base_link`` from the odometry on one /tf. Each sample is tf2's pose at its stamp, composed
    independently (scipy), except inside a link's silences of more than 1 s (amcl pauses
    twice), where frtc holds the silent link; and the pose converts. Composed from each link's
    newest transform, the stamps went back 1.7 s and the recording was refused as a clock
    step."""
    recording = conformance_dir / "evo" / "nav2_turtlebot.mcap"
    with AnyReader([recording]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/tf", "/tf_static")]
        messages = (
            (log_ns, conn.topic, reader.deserialize(raw, conn.msgtype))
            for conn, log_ns, raw in reader.messages(connections=conns)
        )
        stamps, found = _chain_picks("base_link", "map", "/tf_static", messages)
    at = stamps / NS
    truth, silences = _chain_poses(recording, "base_link", "map", at)
    held = np.zeros(len(at), dtype=bool)
    for start, end in silences:
        held |= (at > start) & (at < end)
    sign = np.where(np.sum(found[:, 3:] * truth[:, 3:], axis=1) < 0, -1.0, 1.0)  # q and -q
    error = np.abs(found - np.concatenate([truth[:, :3], sign[:, None] * truth[:, 3:]], axis=1))
    assert len(silences) == 3 and held.sum() < 0.03 * len(at)
    assert np.all(np.diff(at) > 0) and error[~held].max() < 1e-6

    source = {"topic": "/tf", "frame": "base_link", "parent": "map"}
    features = {"observation.state": [source], "action": {"from": "observation.state", "shift": 1}}
    state = _state(_convert(tmp_path, recording, features))
    assert len(state) > 900 and np.ptp(state[:, 0]) > 0.5  # a path through the map


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ({"topic": "/tf", "parent": "base"}, "parent needs frame"),
        ({"topic": "/tf", "frame": "/ee", "parent": "ee"}, "parent and frame are both '/ee'"),
        ({"topic": "/tf", "frame": "ee", "parent": " "}, "parent must name a frame"),
        ({"topic": "/tf", "frame": "ee", "parnt": "base"}, "unknown key 'parnt' (did you mean"),
    ],
)
def test_a_mistyped_tf_source_is_named_at_load(source: dict[str, str], message: str) -> None:
    from frtc_data.convert.mapping import parse_mapping
    from frtc_data.errors import MappingError

    with pytest.raises(MappingError, match=re.escape(message)):
        parse_mapping({"fps": 10, "features": {"observation.state": source}}, origin="m.yaml")
