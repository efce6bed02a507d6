"""``frtc-data inspect``: what a recording holds, per topic, before converting it.

One pass over the messages (timestamps only) gives counts, first/last log times and
rates; up to ``sample`` messages per topic, spread evenly over the topic, are decoded
to measure the capture/log skew (``header.stamp`` or Foxglove ``timestamp`` minus the
log time). Image payloads are deserialised for those samples only, never decompressed.
"""

from __future__ import annotations

import json
import re
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_data.readers.base import capture_stamp_ns
from frtc_data.readers.open import open_recording
from frtc_data.readers.ros2 import frtc_output_kind
from frtc_data.readers.splits import open_split_bag, part_names
from frtc_data.readers.types import ROS_ENCODINGS  # the ones whose definitions --msg-dir gives

DEFAULT_SAMPLE = 200


@dataclass
class Skew:
    """Capture stamp minus log time over the sampled messages, in seconds."""

    median_s: float
    min_s: float
    max_s: float
    sampled: int
    without_stamp: int = 0


@dataclass
class TopicReport:
    """One topic's line of the inspection."""

    name: str
    msgtype: str
    encoding: str
    count: int
    rate_hz: float | None
    first_ns: int | None
    last_ns: int | None
    definition_found: bool
    skew: Skew | None = None
    note: str = ""
    definition_error: str = ""
    frames: list[str] = field(default_factory=list)  # a tf topic's "parent -> child" transforms


@dataclass
class InspectReport:
    """The whole inspection (``--json`` prints :meth:`to_dict`)."""

    path: str
    container: str
    detail: str
    start_ns: int | None
    end_ns: int | None
    message_count: int
    topics: list[TopicReport] = field(default_factory=list)
    salvage: dict[str, Any] | None = None
    parts: list[str] = field(default_factory=list)  # the files of a split ROS1 bag, in order

    @property
    def duration_s(self) -> float:
        """Seconds between the first and the last message (0 when empty)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def missing_definitions(self) -> list[tuple[str, str]]:
        """(topic, type) of every topic that cannot be decoded."""
        return [(t.name, t.msgtype) for t in self._undecodable()]

    def _undecodable(self) -> list[TopicReport]:
        return [t for t in self.topics if not t.definition_found]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out = asdict(self)
        out["duration_s"] = self.duration_s
        out["missing_definitions"] = [
            {"topic": t.name, "type": t.msgtype, "parse_error": t.definition_error}
            for t in self._undecodable()
        ]
        out["suggested_mapping"] = suggest_mapping(self.topics)
        return out


@dataclass
class _Tally:
    stride: int
    count: int = 0
    first: int | None = None
    last: int | None = None
    skews: list[int] = field(default_factory=list)
    unstamped: int = 0
    note: str = ""
    frames: dict[str, None] = field(default_factory=dict)  # tf: "parent -> child", in order


def inspect_recording(
    path: str | Path,
    *,
    msg_dirs: Iterable[str | Path] = (),
    salvage: bool = False,
    sample: int = DEFAULT_SAMPLE,
    parts: Sequence[Path] = (),
) -> InspectReport:
    """Inspect ``path`` (any container :func:`open_recording` reads), or the ``parts`` of a
    split ROS1 bag (:func:`~frtc_data.readers.splits.split_groups`) as one recording."""
    if len(parts) <= 1:
        refuse_non_recording(Path(path))
    rec = (
        open_split_bag(parts, msg_dirs=msg_dirs, salvage=salvage)
        if len(parts) > 1
        else open_recording(path, msg_dirs=msg_dirs, salvage=salvage)
    )
    with rec:
        infos = rec.topics()
        strides = {name: max(1, -(-info.count // max(sample, 1))) for name, info in infos.items()}
        # by topic, then by message type: one topic name can carry several types (channels)
        tallies: dict[str, dict[str, _Tally]] = {
            name: {info.msgtype: _Tally(stride=strides[name])} for name, info in infos.items()
        }
        for message in rec.messages():
            by_type = tallies[message.topic]
            tally = by_type.get(message.msgtype)
            if tally is None:
                tally = by_type[message.msgtype] = _Tally(stride=strides[message.topic])
            if tally.first is None:
                tally.first = message.log_time_ns
            tally.last = message.log_time_ns
            if tally.count % tally.stride == 0 and infos[message.topic].definition_found:
                _sample_skew(tally, message.decode, message.log_time_ns)
            if is_tf_type(message.msgtype) and infos[message.topic].definition_found:
                _tf_frames(tally, message.decode)
            tally.count += 1
        topics = [
            _topic_report(infos[name], msgtype, tally)
            for name in infos
            for msgtype, tally in _shown(tallies[name])
        ]
        damaged = rec.salvage.damaged
        return InspectReport(
            path=str(path),
            container=rec.container,
            detail=rec.detail,
            start_ns=rec.start_ns(),
            end_ns=rec.end_ns(),
            message_count=sum(t.count for t in topics),
            topics=topics,
            salvage=asdict(rec.salvage) if damaged else None,
            parts=[str(p) for p in parts] if len(parts) > 1 else [],
        )


def refuse_non_recording(path: Path) -> None:
    """Refuse (one line) a LeRobot dataset or a latent cache passed as a recording, saying what
    it is and which verb describes it (a rosbag2 reader would call it a bag folder without
    metadata.yaml)."""
    kind = frtc_output_kind(path) if path.is_dir() else None
    if kind is None:
        return
    if kind == "cache":
        raise FrtcUserError(
            f"{path} is a latent cache, not a recording: describe it with "
            f"'frtc-data cache-info {path}'"
        )
    info_path = path / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        info = {}
    info = info if isinstance(info, dict) else {}
    version = str(info.get("codebase_version") or "of unknown version")
    labels = {"total_episodes": "episode", "total_frames": "frame", "total_tasks": "task"}
    counts = [
        f"{info[key]} fps" if key == "fps" else f"{info[key]} {labels[key]}{'s' * (info[key] != 1)}"
        for key in ("total_episodes", "total_frames", "fps", "total_tasks")
        if key in info
    ]
    held = f" ({', '.join(counts)})" if counts else ""
    old = re.match(r"v?([0-2])\.", version)
    then = (
        "convert it to v3.0 with LeRobot's 'python -m lerobot.scripts.convert_dataset_v21_to_v30 "
        f"--repo-id=local/{path.name} --root={path} --push-to-hub=false'"
        + ("" if version == "v2.1" else " (it takes v2.1: bring older formats to v2.1 first)")
        + ", then cache it"
        if old
        else "cache it"
    )
    raise FrtcUserError(
        f"{path} is a LeRobot dataset {version}{held}, not a recording: 'frtc-data inspect' "
        f"lists the topics of a .bag, .mcap or rosbag2 recording; its features are in "
        f"{info_path}; {then} with 'frtc-data cache-latents {path} --encoder NAME --output CACHE'"
    )


def _sample_skew(tally: _Tally, decode: Any, log_time_ns: int) -> None:
    if tally.note:
        return
    try:
        message = decode()
    except FrtcUserError as err:
        tally.note = str(err)
        return
    stamp = capture_stamp_ns(message)
    transforms = getattr(message, "transforms", None) if stamp is None else None
    if transforms:  # a tf message has no header: its (first) transform's stamp
        stamp = capture_stamp_ns(transforms[0])
    if stamp is None:
        tally.unstamped += 1
    else:
        tally.skews.append(stamp - log_time_ns)


MAX_TF_FRAMES = 200  # transforms listed per tf topic


def is_tf_type(msgtype: str) -> bool:
    """A tf topic's type (``tf2_msgs/msg/TFMessage``, ROS1's ``tf/tfMessage``)."""
    return msgtype.rsplit("/", 1)[-1] in ("TFMessage", "tfMessage")


def _tf_frames(tally: _Tally, decode: Any) -> None:
    """Add the ``parent -> child`` transforms of one tf message (every message is read: each
    publisher has its own frames, and a slow one would be missed by sampling)."""
    if tally.note or len(tally.frames) >= MAX_TF_FRAMES:
        return
    try:
        transforms = getattr(decode(), "transforms", None) or ()
    except FrtcUserError as err:
        tally.note = str(err)
        return
    for t in transforms:
        parent = str(getattr(getattr(t, "header", None), "frame_id", "") or "?")
        tally.frames[f"{parent} -> {getattr(t, 'child_frame_id', '') or '?'}"] = None


def _shown(by_type: dict[str, _Tally]) -> list[tuple[str, _Tally]]:
    """The rows of one topic: its listed type, then each other type its messages have."""
    return list(by_type.items())


def _topic_report(info: Any, msgtype: str, tally: _Tally) -> TopicReport:
    rate = None
    if tally.count > 1 and tally.first is not None and tally.last is not None:
        span = tally.last - tally.first
        rate = (tally.count - 1) * 1e9 / span if span > 0 else None
    skew = None
    if tally.skews:
        skew = Skew(
            median_s=statistics.median(tally.skews) / 1e9,
            min_s=min(tally.skews) / 1e9,
            max_s=max(tally.skews) / 1e9,
            sampled=len(tally.skews),
            without_stamp=tally.unstamped,
        )
    return TopicReport(
        name=info.name,
        msgtype=msgtype,
        encoding=info.encoding,
        count=tally.count,
        rate_hz=rate,
        first_ns=tally.first,
        last_ns=tally.last,
        definition_found=info.definition_found,
        skew=skew,
        note=tally.note,
        definition_error=info.definition_error,
        frames=list(tally.frames),
    )


def format_report(report: InspectReport) -> str:
    """The human-readable table."""
    lines = [
        f"path:       {report.path}",
        *([f"parts:      {part_names([Path(p) for p in report.parts])}"] if report.parts else []),
        f"container:  {report.container}" + (f" ({report.detail})" if report.detail else ""),
        f"messages:   {report.message_count} on {len({t.name for t in report.topics})} topics",
        f"duration:   {report.duration_s:.3f} s",
        f"start/end:  {_stamp(report.start_ns)} / {_stamp(report.end_ns)}",
    ]
    if report.salvage:
        lines.append(f"salvaged:   {report.salvage['detail']}")
    header = ("topic", "type", "enc", "count", "rate Hz", "skew median s", "skew range s")
    rows = [header] + [_row(t) for t in report.topics]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines.append("")
    for row in rows:
        lines.append("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    shared = _shared_topics(report.topics)
    if shared:
        lines.append("")
        lines.append(
            f"topics with several message types ({len(shared)}), one row per type above: a "
            "mapping that reads one gets messages of every type on it"
        )
        lines.extend(f"  {name}: {', '.join(types)}" for name, types in shared.items())
    for topic in (t for t in report.topics if t.frames):
        lines.append("")
        lines.append(
            f"transforms on {topic.name} ({len(topic.frames)}"
            f"{'+' if len(topic.frames) >= MAX_TF_FRAMES else ''}; a mapping reads one with "
            "{topic: " + topic.name + ", frame: CHILD}, its pose in another frame with "
            "parent: FRAME):"
        )
        shown = topic.frames[:24]
        more = f", ... ({len(topic.frames) - len(shown)} more)" if len(topic.frames) > 24 else ""
        lines.append("  " + ", ".join(shown) + more)
    noted = [t for t in report.topics if t.note]
    if noted:
        lines.append("")
        lines.append(f"messages that do not decode ({len(noted)} topics):")
        lines.extend(f"  {t.name}: {t.note}" for t in noted)
    missing = report.missing_definitions
    if missing:
        lines.append("")
        ros = any(t.encoding in ROS_ENCODINGS and t.msgtype for t in report._undecodable())
        hint = ": pass --msg-dir DIR with their .msg files" if ros else ""
        lines.append(f"missing definitions ({len(missing)}){hint}")
        lines.extend(_missing_line(t) for t in report.topics if not t.definition_found)
    lines.extend(_suggestion_lines(report.topics))
    return "\n".join(lines)


_IMAGE_TYPES = frozenset(
    {"sensor_msgs/Image", "sensor_msgs/CompressedImage", "foxglove/RawImage"}
    | {"foxglove/CompressedImage"}
)
_JOINT_STATE = "sensor_msgs/JointState"
_TRAJECTORY = "trajectory_msgs/JointTrajectory"  # a leader's or servo's command: an action
# numeric types convert flattens, and the field to map (see docs/convert.md)
_NUMERIC_FIELDS: dict[str, str | list[str]] = {
    "geometry_msgs/PoseStamped": "pose",
    "geometry_msgs/Pose": "",
    "geometry_msgs/TwistStamped": "twist",
    "geometry_msgs/Twist": "",
    "geometry_msgs/WrenchStamped": "wrench",
    "geometry_msgs/PoseWithCovarianceStamped": "pose",
    "nav_msgs/Odometry": "pose",
    "std_msgs/Float64MultiArray": "data",
    "std_msgs/Float32MultiArray": "data",
    "std_msgs/Float64": "data",
    "std_msgs/Float32": "data",
    "std_msgs/Bool": "data",
    "std_msgs/Int32": "data",
    "std_msgs/Int64": "data",
    "geometry_msgs/TransformStamped": "transform",
    "sensor_msgs/Joy": ["axes", "buttons"],
    "foxglove/PoseInFrame": "pose",
}
_ACTION_WORDS = re.compile(r"leader|master|command|cmd|target|teleop|goal|desired|setpoint", re.I)
_GENERIC_IMAGE_PARTS = frozenset(
    {"image_raw", "image", "compressed", "image_rect_color", "image_rect", "raw", "color"}
    | {"rgb", "image_color"}
)


def _kind(msgtype: str) -> str:
    """``pkg/Type`` for ``pkg/msg/Type``, ``pkg::Type`` and ``pkg.Type`` alike."""
    return re.sub(r"/msg/|::|\.", "/", msgtype)


def suggest_mapping(topics: list[TopicReport]) -> dict[str, Any] | None:
    """A mapping to start from (None when no image or JointState topic has messages).

    Cameras become ``observation.images.<name from the topic>``; JointState ``position``s
    of topics named like a command (leader, master, cmd, ...), else JointTrajectory
    ``points.positions`` (a leader's or servo's command), the ``action``; the other
    JointStates the ``observation.state``; without a command topic the action is the next state
    (``shift: 1``). ``fps`` is the fastest camera's rate (at most 30), else 30 or the
    fastest joint rate below it. A topic logged once is marked ``latched``.
    """
    usable = [t for t in topics if t.count > 0 and t.definition_found]
    features: dict[str, Any] = {}
    cameras = [t for t in usable if _kind(t.msgtype) in _IMAGE_TYPES]
    for topic in cameras:
        name, n = _camera_name(topic.name), 2
        while f"observation.images.{name}" in features:
            name, n = f"{_camera_name(topic.name)}_{n}", n + 1
        features[f"observation.images.{name}"] = {"topic": topic.name}
    joints = [t for t in usable if _kind(t.msgtype) == _JOINT_STATE]
    state = [t for t in joints if not _ACTION_WORDS.search(t.name)]
    commands = [_source(t, "position") for t in joints if _ACTION_WORDS.search(t.name)]
    if not commands:  # a leader's joint states are the command; else the trajectory sent
        commands = [
            _source(t, "points.positions") for t in usable if _kind(t.msgtype) == _TRAJECTORY
        ]
    if state:
        features["observation.state"] = [_source(t, "position") for t in state]
        features["action"] = commands or {"from": "observation.state", "shift": 1}
    elif commands:
        features["action"] = commands
    if not features:
        return None
    rates = [t.rate_hz for t in cameras if t.rate_hz]
    if rates:
        fps = max(1, min(30, round(max(rates))))
    else:
        fastest = max((t.rate_hz for t in joints if t.rate_hz), default=30.0)
        fps = max(1, min(30, round(fastest)))
    return {"fps": fps, "features": features}


def _source(topic: TopicReport, field_name: str | list[str]) -> dict[str, Any]:
    source: dict[str, Any] = {"topic": topic.name}
    if field_name:
        source["field"] = field_name
    if topic.count == 1:
        source["latched"] = True
    return source


def _camera_name(topic: str) -> str:
    """``/camera_f/color/image_raw`` -> ``camera_f``: the topic less its generic parts."""
    parts = [p for p in topic.strip("/").split("/") if p.lower() not in _GENERIC_IMAGE_PARTS]
    return re.sub(r"[^A-Za-z0-9_]", "_", "_".join(parts)) or "camera"


def _suggestion_lines(topics: list[TopicReport]) -> list[str]:
    """The suggested mapping as YAML, and the other numeric topics a mapping could add."""
    mapping = suggest_mapping(topics)
    extra = [
        t
        for t in topics
        if t.count > 0 and t.definition_found and _kind(t.msgtype) in _NUMERIC_FIELDS
    ]
    lines = []
    if mapping is not None:
        lines += ["", "mapping to start from (save as rig.yaml; check names, fps and the action):"]
        lines.append(f"  fps: {mapping['fps']}")
        lines.append("  features:")
        for name, spec in mapping["features"].items():
            lines.append(f"    {name}: {_flow(spec)}")
    if extra:
        lines += ["", "other numeric topics, as mapping sources (see docs/convert.md):"]
    for topic in extra:
        source = _source(topic, _NUMERIC_FIELDS[_kind(topic.msgtype)])
        lines.append(f"  {topic.name} ({topic.msgtype}): {_flow(source)}")
    return lines


def _flow(spec: Any) -> str:
    """One YAML flow value (``{topic: /a, field: position}``, lists of them)."""
    if isinstance(spec, list):
        return "[" + ", ".join(_flow(s) for s in spec) + "]"
    if isinstance(spec, dict):
        return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in spec.items()) + "}"
    if isinstance(spec, bool):
        return "true" if spec else "false"
    if isinstance(spec, str) and not re.fullmatch(r"[A-Za-z0-9_./-]+", spec):
        return json.dumps(spec)
    return str(spec)


def _shared_topics(topics: list[TopicReport]) -> dict[str, list[str]]:
    """Topic name -> its message types, for the names that carry more than one."""
    types: dict[str, list[str]] = {}
    for topic in topics:
        types.setdefault(topic.name, []).append(topic.msgtype)
    return {name: found for name, found in types.items() if len(found) > 1}


def _missing_line(topic: TopicReport) -> str:
    if not topic.msgtype:  # an MCAP channel without a schema: no type to look up
        return f"  {topic.name}: no schema, message type unknown (--msg-dir cannot help)"
    if topic.encoding == "protobuf":
        why = "its protobuf schema is missing or unreadable in the recording"
        return f"  {topic.name}: {topic.msgtype} ({why}; --msg-dir cannot help)"
    if topic.encoding not in ROS_ENCODINGS:
        why = f"message encoding {topic.encoding!r} is not supported: cdr, ros1, protobuf, json are"
        return f"  {topic.name}: {topic.msgtype} ({why}; --msg-dir cannot help)"
    if not topic.definition_error:
        return f"  {topic.name}: {topic.msgtype}"
    why = f"the recording's definition could not be parsed: {topic.definition_error}"
    return f"  {topic.name}: {topic.msgtype} ({why})"


def _row(topic: TopicReport) -> tuple[str, ...]:
    rate = f"{topic.rate_hz:.2f}" if topic.rate_hz is not None else "-"
    if topic.skew is not None:
        median = f"{topic.skew.median_s:+.6f}"
        spread = f"[{topic.skew.min_s:+.6f}, {topic.skew.max_s:+.6f}]"
        if topic.skew.without_stamp:
            sampled = topic.skew.sampled + topic.skew.without_stamp
            spread += f", {topic.skew.without_stamp} of {sampled} sampled without stamp"
    else:
        median = "undecodable" if topic.note else "no stamp"
        if not topic.definition_found:
            median = "unparsed definition" if topic.definition_error else "no definition"
        spread = "-"
    return (topic.name, topic.msgtype, topic.encoding, str(topic.count), rate, median, spread)


def _stamp(value: int | None) -> str:
    """Integer nanoseconds as exact seconds with nine decimals (a float would round them)."""
    if value is None:
        return "-"
    sec, nsec = divmod(abs(value), 1_000_000_000)
    return f"{'-' if value < 0 else ''}{sec}.{nsec:09d}"
