"""Synthetic teleop recordings in every container, with the exact truth of what is in them.

    spec = standard_spec()
    truth = write_teleop_recording(tmp_path / "run.mcap", "mcap", spec)
    mapping = teleop_mapping(spec)          # the converter mapping for it (a dict)

A recording has cameras (``CameraSpec``: any of ``IMAGE_KINDS``) at ``camera_hz`` and arms
(``ArmSpec``: ``sensor_msgs/JointState``) at ``joint_hz``; action arms are leaders, state
arms followers that track their leader ``follower_lag_s`` late. Each stream starts at a
seeded phase within its first period. Header (capture) stamps are exact; the log time of a
message is ``header + header_log_skew_s (+ camera_extra_skew_s for cameras) +
U[0, log_jitter_s]`` (kept non-decreasing per stream). Options add out-of-order capture
stamps (adjacent samples written swapped), duplicate messages (written twice, same stamps
and values) and episode markers (``std_msgs/String`` on ``marker_topic``, data = the task
of the episode it starts).
Messages are written in log-time order. The content is the same in every format.

Camera frames code their sample index (see :mod:`frtc_data.testing.teleop_images`):
``decode_sample_index(rgb)`` recovers it after JPEG and resizing; a red cell checks
colour order.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.recording import RECORDING_FORMATS, RecordingWriter
from frtc_data.testing.teleop_images import (
    DEPTH_KINDS,
    IMAGE_KINDS,
    MAX_INDEX,
    ROS_ONLY_KINDS,
    FrameRenderer,
    check_camera,
)

NS = 1_000_000_000
COMPRESSED_OUTPUT = ("jpeg", "png", "compressed_depth")  # kinds whose bytes are fresh arrays


@dataclass(frozen=True)
class CameraSpec:
    """One camera: name, frame size and image kind (one of ``IMAGE_KINDS``)."""

    name: str
    height: int = 48
    width: int = 64
    kind: str = "jpeg"
    topic: str | None = None  # default /<name>/image_raw[/compressed] or /<name>/depth/image_raw
    texture: int = 0  # grey levels (0..40) of drifting noise: realistic JPEG sizes

    def __post_init__(self) -> None:
        check_camera(self.kind, self.height, self.width)
        if not 0 <= self.texture <= 40:
            raise FrtcUserError(f"camera {self.name!r}: texture must be within 0..40")

    @property
    def resolved_topic(self) -> str:
        """The topic the camera publishes on."""
        if self.topic:
            return self.topic
        if self.kind == "compressed_depth":
            return f"/{self.name}/depth/image_raw/compressedDepth"
        if self.kind in DEPTH_KINDS:
            return f"/{self.name}/depth/image_raw"
        suffix = "/compressed" if self.kind in ("jpeg", "png") else ""
        return f"/{self.name}/image_raw{suffix}"


@dataclass(frozen=True)
class ArmSpec:
    """One arm's ``JointState`` stream; ``role`` "state" (follower) or "action" (leader)."""

    name: str
    joints: int = 6
    role: str = "state"
    topic: str | None = None  # default /<name>/joint_states

    def __post_init__(self) -> None:
        if self.role not in ("state", "action"):
            raise FrtcUserError(f"arm {self.name!r}: role must be 'state' or 'action'")
        if self.joints < 1:
            raise FrtcUserError(f"arm {self.name!r}: needs at least one joint")

    @property
    def resolved_topic(self) -> str:
        """The topic the arm publishes on."""
        return self.topic or f"/{self.name}/joint_states"


@dataclass(frozen=True)
class TeleopSpec:
    """What a synthetic teleop recording contains (all times in seconds)."""

    duration_s: float = 2.0  # header-time span of every stream
    cameras: tuple[CameraSpec, ...] = (CameraSpec("front"),)
    arms: tuple[ArmSpec, ...] = (
        ArmSpec("follower", role="state"),
        ArmSpec("leader", role="action"),
    )
    camera_hz: float = 30.0
    joint_hz: float = 100.0
    start_s: float = 1_700_000_000.0  # header time of the recording's start
    follower_lag_s: float = 0.05  # a state arm is its leader this much later
    log_jitter_s: float = 0.0  # log time = header + skew + U[0, jitter]
    header_log_skew_s: float = 0.0  # constant offset of log time after the header stamp
    camera_extra_skew_s: float = 0.0  # cameras only, on top (transport latency of images)
    marker_topic: str = "/episode_marker"
    episode_starts_s: tuple[float, ...] = ()  # seconds after start_s: a marker each
    out_of_order: int = 0  # per sensor stream: adjacent samples written swapped
    duplicates: int = 0  # per sensor stream: messages written twice
    task: str = "synthetic teleop"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.duration_s <= 0 or self.camera_hz <= 0 or self.joint_hz <= 0:
            raise FrtcUserError("duration_s, camera_hz and joint_hz must be positive")
        skews = (self.header_log_skew_s, self.header_log_skew_s + self.camera_extra_skew_s)
        if self.log_jitter_s < 0 or self.start_s + min(skews) < 0:
            raise FrtcUserError("log_jitter_s must be >= 0 and log times must stay positive")
        topics = [c.resolved_topic for c in self.cameras] + [a.resolved_topic for a in self.arms]
        if len(set(topics)) != len(topics):
            raise FrtcUserError(f"camera/arm topics must be distinct, got {topics}")
        if self.duration_s * self.camera_hz > MAX_INDEX:
            raise FrtcUserError(f"at most {MAX_INDEX} frames per camera can be coded")

    @property
    def state_arms(self) -> tuple[ArmSpec, ...]:
        """Arms whose positions are the observation state (followers)."""
        return tuple(a for a in self.arms if a.role == "state")

    @property
    def action_arms(self) -> tuple[ArmSpec, ...]:
        """Arms whose positions are the action (leaders)."""
        return tuple(a for a in self.arms if a.role == "action")


@dataclass
class StreamTruth:
    """Every message of one topic in write (= log) order.

    ``header_ns``/``log_ns``: int64 ``[N]``; ``sample``: int64 ``[N]``, the sample each
    message carries (a camera frame codes it); arms: ``position``/``velocity``/``effort``
    float64 ``[N, J]`` and ``joint_names``; markers: ``texts``.
    """

    topic: str
    msgtype: str
    kind: str  # camera | arm | marker
    header_ns: np.ndarray
    log_ns: np.ndarray
    sample: np.ndarray
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    effort: np.ndarray | None = None
    joint_names: list[str] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.header_ns)

    def stamps(self, clock: str = "header") -> np.ndarray:
        """``header_ns`` or ``log_ns``."""
        if clock not in ("header", "log"):
            raise ValueError(f"clock must be 'header' or 'log', got {clock!r}")
        return self.header_ns if clock == "header" else self.log_ns

    def select(self, ticks_ns: np.ndarray, clock: str = "header") -> np.ndarray:
        """For each tick, the message (write-order index) with the latest stamp <= tick.

        Stamps are stably sorted, so of equal stamps the one written last wins; -1 where
        no message is at or before the tick.
        """
        stamps = self.stamps(clock)
        order = np.argsort(stamps, kind="stable")
        pos = np.searchsorted(stamps[order], np.asarray(ticks_ns, dtype=np.int64), side="right")
        return np.where(pos > 0, order[np.maximum(pos - 1, 0)], -1)


@dataclass
class TeleopTruth:
    """What :func:`write_teleop_recording` wrote: the spec, the path and every stream."""

    spec: TeleopSpec
    fmt: str
    path: Path
    streams: dict[str, StreamTruth]  # by topic, sensors and marker

    def __getitem__(self, topic: str) -> StreamTruth:
        return self.streams[topic]

    @property
    def message_count(self) -> int:
        """All messages written."""
        return sum(len(s) for s in self.streams.values())

    def tick_grid(self, fps: int, topics: list[str], clock: str = "header") -> np.ndarray:
        """The converter's grid: ``t0 + round(f·1e9/fps)`` from the latest first stamp over
        ``topics`` up to the earliest last stamp (int64 ns)."""
        firsts = [int(self.streams[t].stamps(clock).min()) for t in topics]
        lasts = [int(self.streams[t].stamps(clock).max()) for t in topics]
        t0, t1 = max(firsts), min(lasts)
        count = (t1 - t0) * fps // NS + 2 if t1 >= t0 else 0
        frames = np.arange(count, dtype=np.int64)
        ticks = t0 + (frames * NS + fps // 2) // fps  # round(f·1e9/fps), half up
        return ticks[ticks <= t1]


def standard_spec(**overrides: Any) -> TeleopSpec:
    """The spec tests and the README use: 2 s, a JPEG and a raw camera, 6-joint arms."""
    base: dict[str, Any] = {
        "duration_s": 2.0,
        "cameras": (
            CameraSpec("front", 48, 64, "jpeg"),
            CameraSpec("wrist", 48, 64, "rgb8"),
        ),
        "log_jitter_s": 0.002,
        "header_log_skew_s": 0.005,
        "seed": 0,
    }
    base.update(overrides)
    return TeleopSpec(**base)


def recording_path(directory: str | Path, fmt: str, stem: str | None = None) -> Path:
    """Where a recording of ``fmt`` goes in ``directory``: ``.bag``, a folder, or ``.mcap``.

    The default stem ``teleop_<fmt>`` keeps every format apart in one directory.
    """
    if fmt not in RECORDING_FORMATS:
        raise FrtcUserError(f"unknown recording format {fmt!r}")
    stem = stem or "teleop_" + fmt.replace("-", "_")
    if fmt == "ros1":
        return Path(directory) / f"{stem}.bag"
    if fmt.startswith("ros2"):
        return Path(directory) / stem
    return Path(directory) / f"{stem}.mcap"


def teleop_mapping(
    spec: TeleopSpec,
    *,
    fps: int = 30,
    clock: str = "header",
    resize: tuple[int, int] | None = None,
    max_age: float | None = None,
) -> dict[str, Any]:
    """A converter mapping (issue 2's YAML shape, as a dict) for recordings of ``spec``."""
    features: dict[str, Any] = {}
    for cam in spec.cameras:
        source: dict[str, Any] = {"topic": cam.resolved_topic}
        if resize is not None:
            source["resize"] = list(resize)
        features[f"observation.images.{cam.name}"] = source
    features["observation.state"] = [
        {"topic": a.resolved_topic, "field": "position"} for a in spec.state_arms
    ]
    features["action"] = [
        {"topic": a.resolved_topic, "field": "position"} for a in spec.action_arms
    ]
    mapping: dict[str, Any] = {
        "fps": fps,
        "robot_type": "frtc_synthetic",
        "task": spec.task,
        "clock": clock,
        "features": features,
    }
    if max_age is not None:
        mapping["max_age"] = max_age
    if spec.episode_starts_s:
        mapping["episodes"] = {"split_on": spec.marker_topic, "task_field": "data"}
    return mapping


def joint_trajectory(
    spec: TeleopSpec, arm: ArmSpec, header_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, effort ``[N, J]`` of ``arm`` at capture stamps ``header_ns``.

    A leader's joint q moves as ``0.4·sin(2π·f_q·t + φ) + 0.1·q`` (f_q = 0.3 + 0.11·q Hz);
    its follower (the state arm of the same rank) is the same curve ``follower_lag_s`` later.
    """
    group = spec.state_arms if arm.role == "state" else spec.action_arms
    rank = group.index(arm)
    t = (header_ns.astype(np.float64) - spec.start_s * NS) / NS
    if arm.role == "state":
        t = t - spec.follower_lag_s
    q = np.arange(arm.joints, dtype=np.float64)
    freq = 0.3 + 0.11 * q
    phase = 0.7 * rank + 0.5 * q
    angle = 2 * np.pi * freq[None, :] * t[:, None] + phase[None, :]
    position = 0.4 * np.sin(angle) + 0.1 * q[None, :]
    velocity = 0.4 * 2 * np.pi * freq[None, :] * np.cos(angle)
    effort = 2.0 * position - 0.1 * velocity
    return position, velocity, effort


def _sample_times(
    spec: TeleopSpec, hz: float, rng: np.random.Generator, skew_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(header_ns, log_ns, sample) of one sensor stream in write order."""
    period_ns = NS / hz
    count = int(np.floor(spec.duration_s * hz - 1e-9)) + 1
    phase_ns = int(rng.integers(0, int(period_ns)))
    start_ns = round(spec.start_s * NS) + phase_ns
    header: np.ndarray = start_ns + np.round(np.arange(count) * period_ns).astype(np.int64)
    jitter = rng.integers(0, round(spec.log_jitter_s * NS) + 1, size=count)
    log: np.ndarray = np.maximum.accumulate(header + round(skew_s * NS) + jitter)
    sample: np.ndarray = np.arange(count, dtype=np.int64)
    swaps = _pick(rng, count - 1, spec.out_of_order, spacing=2)
    for k in swaps:  # write k+1 before k: capture stamps go backwards once
        header[[k, k + 1]] = header[[k + 1, k]]
        sample[[k, k + 1]] = sample[[k + 1, k]]
    dups = np.sort(_pick(rng, count, spec.duplicates, spacing=1))
    if len(dups):
        header = np.insert(header, dups + 1, header[dups])
        log = np.insert(log, dups + 1, log[dups])
        sample = np.insert(sample, dups + 1, sample[dups])
    return header, log, sample


def _pick(rng: np.random.Generator, n: int, k: int, spacing: int) -> np.ndarray:
    """``k`` positions in ``0..n-1`` at least ``spacing`` apart (fewer if they do not fit)."""
    slots = np.arange(0, max(n, 0), spacing)
    k = min(k, len(slots))
    return np.sort(rng.choice(slots, size=k, replace=False)) if k else np.zeros(0, np.int64)


def build_truth(spec: TeleopSpec, fmt: str, path: Path) -> TeleopTruth:
    """Every stamp and value the recording will hold (no image is rendered here)."""
    rng = np.random.default_rng(spec.seed)
    streams: dict[str, StreamTruth] = {}
    for cam in spec.cameras:
        skew = spec.header_log_skew_s + spec.camera_extra_skew_s
        header, log, sample = _sample_times(spec, spec.camera_hz, rng, skew)
        compressed = cam.kind in ("jpeg", "png", "compressed_depth")
        msgtype = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        streams[cam.resolved_topic] = StreamTruth(
            cam.resolved_topic, msgtype, "camera", header, log, sample
        )
    for arm in spec.arms:
        header, log, sample = _sample_times(spec, spec.joint_hz, rng, spec.header_log_skew_s)
        position, velocity, effort = joint_trajectory(spec, arm, header)
        names = [f"{arm.name}_joint_{q}" for q in range(arm.joints)]
        streams[arm.resolved_topic] = StreamTruth(
            arm.resolved_topic, "sensor_msgs/msg/JointState", "arm", header, log, sample,
            position, velocity, effort, names,
        )  # fmt: skip
    if spec.episode_starts_s:
        header = np.array([round((spec.start_s + s) * NS) for s in spec.episode_starts_s])
        log = header + round(spec.header_log_skew_s * NS)
        texts = [f"{spec.task} #{i}" for i in range(len(header))]
        streams[spec.marker_topic] = StreamTruth(
            spec.marker_topic, "std_msgs/msg/String", "marker", header, log,
            np.arange(len(header)), texts=texts,
        )  # fmt: skip
    return TeleopTruth(spec, fmt, Path(path), streams)


def _events(truth: TeleopTruth) -> Iterator[tuple[StreamTruth, int]]:
    """(stream, message index) of every message in global log-time order (stable)."""
    streams = list(truth.streams.values())
    logs = np.concatenate([s.log_ns for s in streams])
    owner = np.concatenate([np.full(len(s), i) for i, s in enumerate(streams)])
    within = np.concatenate([np.arange(len(s)) for s in streams])
    for e in np.lexsort((within, owner, logs)):
        yield streams[owner[e]], int(within[e])


def write_teleop_recording(
    path: str | Path, fmt: str, spec: TeleopSpec, *, workers: int = 2
) -> TeleopTruth:
    """Write a synthetic teleop recording of ``spec`` to ``path`` in ``fmt``; return its truth.

    ``workers`` threads render and compress JPEG/PNG frames ahead of the writer (OpenCV
    releases the GIL); the output is the same for any ``workers``.
    """
    ros_only = [c.name for c in spec.cameras if c.kind in ROS_ONLY_KINDS]
    if ros_only and fmt in ("mcap-protobuf", "mcap-json"):
        raise FrtcUserError(f"cameras {ros_only} (compressed_depth) exist only in the ROS formats")
    truth = build_truth(spec, fmt, Path(path))
    with RecordingWriter(path, fmt) as writer:
        for stream, i, msg in _messages(truth, workers):
            writer.write(stream.topic, stream.msgtype, int(stream.log_ns[i]), msg)
    return truth


Renderers = dict[str, tuple[CameraSpec, FrameRenderer]]


def _renderers(spec: TeleopSpec) -> Renderers:
    return {
        c.resolved_topic: (c, FrameRenderer(c.height, c.width, c.kind, c.texture))
        for c in spec.cameras
    }


def _messages(truth: TeleopTruth, workers: int) -> Iterator[tuple[StreamTruth, int, Any]]:
    """(stream, index, message dict) in write order; compressed frames made ahead in threads.

    Raw frames reference their renderer's reused buffer, so they are made on this thread
    just before they are written.
    """
    main = _renderers(truth.spec)
    if workers <= 1:
        for stream, i in _events(truth):
            yield stream, i, _message(stream, i, main)
        return
    local = threading.local()

    def make(stream: StreamTruth, i: int) -> dict[str, Any]:
        if not hasattr(local, "renderers"):
            local.renderers = _renderers(truth.spec)
        return _message(stream, i, local.renderers)

    ahead = {c.resolved_topic for c in truth.spec.cameras if c.kind in COMPRESSED_OUTPUT}
    pending: deque[tuple[StreamTruth, int, Future[dict[str, Any]] | None]] = deque()
    with ThreadPoolExecutor(workers) as pool:
        for stream, i in _events(truth):
            pending.append(
                (stream, i, pool.submit(make, stream, i) if stream.topic in ahead else None)
            )
            while len(pending) > 4 * workers or (pending and pending[0][2] is None):
                head, k, future = pending.popleft()
                yield head, k, _message(head, k, main) if future is None else future.result()
        while pending:
            head, k, future = pending.popleft()
            yield head, k, _message(head, k, main) if future is None else future.result()


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    sec, nanosec = divmod(int(stamp_ns), NS)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def _message(stream: StreamTruth, i: int, renderers: Renderers) -> dict[str, Any]:
    if stream.kind == "marker":
        return {"data": stream.texts[i]}
    if stream.kind == "arm":
        assert stream.position is not None and stream.velocity is not None
        assert stream.effort is not None
        return {
            "header": _header(stream.header_ns[i], "base_link"),
            "name": stream.joint_names,
            "position": stream.position[i],
            "velocity": stream.velocity[i],
            "effort": stream.effort[i],
        }
    cam, render = renderers[stream.topic]
    _, fields = render(int(stream.sample[i]))
    return {"header": _header(stream.header_ns[i], f"{cam.name}_optical"), **fields}


__all__ = [
    "IMAGE_KINDS",
    "ArmSpec",
    "CameraSpec",
    "StreamTruth",
    "TeleopSpec",
    "TeleopTruth",
    "build_truth",
    "joint_trajectory",
    "recording_path",
    "standard_spec",
    "teleop_mapping",
    "write_teleop_recording",
]
