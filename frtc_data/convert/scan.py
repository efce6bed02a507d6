"""Pass 1: read every mapped topic once for times (and the values of numeric sources).

Image topics contribute only their stamps here (plus one decoded sample for the shape); pixel
decoding happens in pass 2 and only for the samples the grid selects.
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.convert.fields import Extractor, get_member
from frtc_data.convert.grid import StreamTimes
from frtc_data.convert.heap import frozen_heap
from frtc_data.convert.images import FrameDataError, decode_message
from frtc_data.convert.joints import MergedValues, merge
from frtc_data.convert.mapping import MappingSpec, Source
from frtc_data.convert.tf_frames import TfChain, TfFrame
from frtc_data.errors import FrtcUserError, MappingError, closest
from frtc_data.readers.base import Message, Recording, capture_stamp_ns

IMAGE_TYPES = ("Image", "CompressedImage", "RawImage")

MAX_UNSTAMPED_SHARE = 0.5
"""Under ``clock: header`` a stream keeps its header clock while fewer than this share of its
messages lack a capture stamp (zero or none, e.g. published before ``/clock`` arrived); those
messages are left out and counted. At this share or above the stream uses its log time."""


def is_image_type(msgtype: str) -> bool:
    """True for sensor_msgs Image / CompressedImage and foxglove RawImage / CompressedImage."""
    return msgtype.replace("::", "/").split("/")[-1].split(".")[-1] in IMAGE_TYPES


MAX_BACKWARD_JUMP_NS = 1_000_000_000
"""Under ``clock: header`` a stream whose capture stamp, message to message in log order, goes
back by more than this (a simulator reset, a clock step) is refused: on the header clock its
samples from before and after the jump would interleave. Smaller steps back (messages
captured out of order) are sorted."""


@dataclass(frozen=True)
class SourceRef:
    """A source of a feature, addressed by position in the mapping."""

    feature: str  # feature key
    index: int  # position among the feature's sources
    source: Source

    @property
    def label(self) -> str:
        """Human name: ``feature[i] <- topic`` (``<- /tf [base_link]`` for one tf frame)."""
        return f"{self.feature}[{self.index}] <- {self.source.stream}"


@dataclass
class TopicScan:
    """What pass 1 learned about one topic of one recording."""

    topic: str  # the mapping's topic name
    name: str  # the recording's topic name (may differ by a leading '/')
    msgtype: str
    image: bool
    log_ns: array = field(default_factory=lambda: array("q"))  # int64 per message
    capture_ns: array = field(default_factory=lambda: array("q"))  # 0 where a message has none
    file_order: array = field(default_factory=lambda: array("q"))  # Message.file_order
    file_position: array = field(default_factory=lambda: array("q"))  # Message.file_position
    times: StreamTimes | None = None  # the clock the grid uses, after finish()
    clock: str = "log"  # "header" or "log" (what ``times`` holds)
    clock_note: str = ""  # why the clock differs from the mapping's, if it does
    unstamped: int = 0  # messages left out: no capture stamp, on the header clock
    texts: list[str] = field(default_factory=list)  # marker task texts (split topic only)
    bad: dict[int, str] = field(default_factory=dict)  # undecodable image messages: index -> why
    first_good: int = 0  # image topics: the messages before it cannot be decoded (off the clock)

    @property
    def count(self) -> int:
        """Number of messages."""
        return len(self.log_ns)

    def selectable(self) -> StreamTimes:
        """``times`` without the messages known to be undecodable (:attr:`bad`): they keep
        their place in the grid's bounds and silences, but no tick takes them."""
        assert self.times is not None
        if not self.bad:
            return self.times
        order = self.times.order
        keep = ~np.isin(order, np.fromiter(self.bad, dtype=np.intp, count=len(self.bad)))
        return StreamTimes(self.times.stamps, order[keep])

    def bad_note(self) -> str:
        """``N undecodable frames (the first: message i, log time t s: why)``."""
        index = min(self.bad)
        sec, nsec = divmod(int(self.log_ns[index]), 1_000_000_000)
        return (
            f"{len(self.bad)} undecodable frame(s) (the first: message {index}, log time "
            f"{sec}.{nsec:09d} s: {self.bad[index]})"
        )

    def skew_ms(self) -> dict[str, float] | None:
        """Capture stamp minus log time over stamped messages: median / min / max in ms."""
        cap = np.asarray(self.capture_ns, dtype=np.int64)
        log = np.asarray(self.log_ns, dtype=np.int64)
        ok = cap != 0
        if not ok.any():
            return None
        skew = (cap[ok] - log[ok]) / 1e6
        return {
            "median": float(np.median(skew)),
            "min": float(skew.min()),
            "max": float(skew.max()),
        }

    def backward_jump(self) -> tuple[int, int, int] | None:
        """The largest step back of the capture stamps between consecutive stamped messages
        (in log order) beyond ``MAX_BACKWARD_JUMP_NS``: ``(message index, its log time, ns
        back)``, or None. The step down after a lone stamp far ahead of both neighbours (a
        glitch, sorted to its place) does not count."""
        cap = np.asarray(self.capture_ns, dtype=np.int64)
        stamped = np.flatnonzero(cap)
        if stamped.size < 2:
            return None
        times = cap[stamped]
        back = times[:-1] - times[1:]  # back[j]: how far message j + 1 steps back from j
        glitch = np.zeros(back.size, dtype=bool)
        glitch[1:] = times[2:] >= times[:-2] - MAX_BACKWARD_JUMP_NS
        back[glitch] = 0
        worst = int(np.argmax(back))
        if back[worst] <= MAX_BACKWARD_JUMP_NS:
            return None
        index = int(stamped[worst + 1])
        return index, int(self.log_ns[index]), int(back[worst])

    def reset_in_file(self) -> tuple[int, int, int] | None:
        """Where this stream's time, in the order its messages were written, steps back by
        more than ``MAX_BACKWARD_JUMP_NS`` and then runs on into the time it had already
        covered: ``(message index, its log time, ns back)``, or None.

        A recorder on simulation time (``use_sim_time``) whose simulator is reset writes its
        later messages with the earlier times again, on its log clock and in their headers
        alike; ``messages()`` yields them sorted by time, interleaved with the earlier ones,
        on either clock. A step back whose later messages stay before everything already
        written (chunks merely written out of time order) does not count, nor does the step
        down after a lone time far ahead of both neighbours. Uses the stream's own clock
        (call after :meth:`finish`).
        """
        times = np.asarray(self.capture_ns if self.clock == "header" else self.log_ns, np.int64)
        written = np.lexsort((np.asarray(self.file_position), np.asarray(self.file_order)))
        written = written[times[written] != 0] if self.clock == "header" else written
        if written.size < 2:
            return None
        seq = times[written]
        back = seq[:-1] - seq[1:]  # back[j]: how far the (j + 1)-th written steps back from j
        back[1:][seq[2:] >= seq[:-2] - MAX_BACKWARD_JUMP_NS] = 0
        steps = np.flatnonzero(back > MAX_BACKWARD_JUMP_NS) + 1
        if steps.size == 0:
            return None
        earliest_before = np.minimum.accumulate(seq)[steps - 1]
        latest_after = np.maximum.accumulate(seq[::-1])[::-1][steps]
        resets = steps[latest_after > earliest_before + MAX_BACKWARD_JUMP_NS]
        if resets.size == 0:
            return None
        step = int(resets[0])
        index = int(written[step])
        return index, int(self.log_ns[index]), int(back[step - 1])

    def finish(self, clock: str) -> None:
        """Choose this stream's clock and build its sorted times.

        Under ``clock: header`` a stream keeps the header clock while fewer than
        ``MAX_UNSTAMPED_SHARE`` of its messages lack a capture stamp; those are left out
        (``unstamped``). Otherwise, and when every stamped message carries the same stamp
        while the log times move (a driver that never updates ``header.stamp``: on that clock
        the stream would collapse the grid to one tick), it falls back to log time, with a
        ``clock_note``.
        """
        cap = np.asarray(self.capture_ns, dtype=np.int64)
        log = np.asarray(self.log_ns, dtype=np.int64)
        stamped = cap != 0
        missing = int(cap.size - stamped.sum())
        frozen = _frozen_stamp(cap[stamped], log[stamped])
        decodable = np.arange(cap.size) >= self.first_good if self.first_good else None
        if clock == "header" and missing < MAX_UNSTAMPED_SHARE * cap.size and frozen is None:
            self.clock, self.unstamped = "header", missing
            keep = stamped if missing else decodable
            if missing and decodable is not None:
                keep = stamped & decodable
            self.times = StreamTimes.from_stamps(cap, keep)
            return
        self.clock = "log"
        if clock == "header" and frozen is not None:
            self.clock_note = (
                f"all {int(stamped.sum())} stamped messages have the same capture stamp "
                f"({frozen / 1e9:.3f} s), the header stamp never changes: log time used"
            )
        elif clock == "header":
            self.clock_note = (
                f"{missing} of {cap.size} messages have no capture stamp: log time used"
            )
        self.times = StreamTimes.from_stamps(log, decodable)


def _frozen_stamp(capture: np.ndarray, log: np.ndarray) -> int | None:
    """The one capture stamp (ns) of two or more messages whose log times differ, else None."""
    if capture.size < 2 or capture.min() != capture.max() or log.min() == log.max():
        return None
    return int(capture[0])


@dataclass
class SourceValues:
    """Numeric values of one source, one row per message of its topic (log order)."""

    values: np.ndarray  # float32 [n_messages, dim]
    names: list[str]
    merged: MergedValues | None = None  # several publishers' joint sets (rows forward-filled)
    streams: list[TopicScan] = field(default_factory=list)  # merged: one per joint set


@dataclass
class ImageInfo:
    """Shape of one image source's decoded (and resized) frames."""

    shape: tuple[int, ...]  # (h, w, 3) colour or (h, w) depth
    depth: bool


@dataclass
class Scan:
    """Pass-1 result for one recording."""

    topics: dict[str, TopicScan]  # by mapping topic name
    values: dict[SourceRef, SourceValues]  # numeric sources
    images: dict[SourceRef, ImageInfo]  # image sources
    salvage: dict[str, Any]


def source_refs(mapping: MappingSpec) -> list[SourceRef]:
    """Every source of every (non-derived) feature, in mapping order."""
    return [SourceRef(f.key, i, s) for f in mapping.features for i, s in enumerate(f.sources)]


def _split_hint(where: str) -> str:
    """What to do when ``where`` looks like a later part of a ROS1 split bag, whose latched
    topics only its first part holds ("" otherwise)."""
    from frtc_data.readers.splits import SPLIT_GAP_S, split_part

    part = split_part(Path(where))
    if part is None or part[1] == 0:
        return ""
    return (
        f"; if {Path(where).name} is part {part[1]} of a split recording (rosbag record "
        f"--split), pass all its parts ({part[0]}_*.bag) as INPUTs: they convert as one "
        f"when each starts within {SPLIT_GAP_S:g} s of the previous part's end"
    )


def resolve_topics(mapping: MappingSpec, available: dict[str, Any], where: str) -> dict[str, str]:
    """Mapping topic -> recording topic; a missing topic fails naming the closest ones."""
    out = {}
    for topic in mapping.topics():
        alternatives = (topic, "/" + topic.lstrip("/"), topic.lstrip("/"))
        found = next((t for t in alternatives if t in available), None)
        if found is None:
            near = closest(topic, available, n=3)
            hint = (
                f"; closest: {', '.join(near)}"
                if near
                else f"; topics: {', '.join(sorted(available)[:8])}"
            )
            raise MappingError(f"topic '{topic}' not found in {where}{hint}{_split_hint(where)}")
        if available[found].count == 0:
            raise MappingError(_no_messages(mapping, topic, available, where))
        out[topic] = found
    return out


def _no_messages(mapping: MappingSpec, topic: str, available: dict[str, Any], where: str) -> str:
    """Why a mapped topic that the recording lists but never recorded on cannot be used."""
    split = mapping.episodes
    if split is not None and topic == split.split_on:
        fix = "drop episodes: to convert the recording as one episode, or map another split_on"
    else:
        fix = "remove it from the mapping, or convert a recording in which it was published"
    busy = sorted(name for name, info in available.items() if info.count)
    listed = f" (topics with messages: {', '.join(busy[:8])})" if busy else ""
    return (
        f"topic '{topic}' has no messages in {where}: it is listed, but nothing was recorded "
        f"on it; {fix}{listed}"
    )


def scan_recording(
    rec: Recording, mapping: MappingSpec, progress: Callable[[int], object] | None = None
) -> Scan:
    """Pass 1 over ``rec``: times of every mapped topic, values of numeric sources."""
    with frozen_heap():
        return _scan_recording(rec, mapping, progress)


def _scan_recording(
    rec: Recording, mapping: MappingSpec, progress: Callable[[int], object] | None
) -> Scan:
    info = rec.topics()
    names = resolve_topics(mapping, info, str(rec.path))
    refs = source_refs(mapping)
    streams = {r.source.stream: r.source for r in refs}
    if mapping.episodes is not None:
        streams.setdefault(mapping.episodes.split_on, Source(mapping.episodes.split_on))
    topics = {  # a tf frame's stream is named like its source: ``/tf [base_link]``
        key: TopicScan(key, names[s.topic] + key.removeprefix(s.topic),
                       info[names[s.topic]].msgtype, is_image_type(info[names[s.topic]].msgtype))
        for key, s in streams.items()
    }  # fmt: skip
    _check_sources(mapping, topics, refs)
    readers: dict[str, list[tuple[TopicScan, TfFrame | TfChain | None]]] = {}
    for key, source in streams.items():
        reader = _tf_reader(source, names[source.topic], info)
        readers.setdefault(names[source.topic], []).append((topics[key], reader))
        if isinstance(reader, TfChain) and reader.static is not None:  # its static links
            readers.setdefault(reader.static, []).append((topics[key], reader))
    by_stream: dict[str, list[SourceRef]] = {}
    for ref in refs:
        by_stream.setdefault(ref.source.stream, []).append(ref)
    extractors = {r: Extractor(r.source.stream, _fields(r.source), r.source.select) for r in refs}
    rows = {r: _Rows() for r in refs}
    images: dict[SourceRef, ImageInfo] = {}
    split = mapping.episodes
    split_name = names[split.split_on] if split is not None else None
    need_decode = mapping.clock == "header"
    raw_stamps = {n: _RawStamp(info[n].encoding) for n, rs in readers.items() if rs[0][0].image}
    pending = 0
    for msg in rec.messages(list(readers)):
        decoded: Any = None
        for scan, frame in readers[msg.topic]:
            users = by_stream.get(scan.topic, ())
            if frame is not None:  # one frame of a tf topic: only the messages that hold it
                decoded = msg.decode() if decoded is None else decoded
                picked = frame.pick(decoded, msg.topic, msg.log_time_ns)
                if picked is None:
                    continue
                _scan_numeric(scan, msg, picked[0], picked[1], users, extractors, rows)
                continue
            if scan.image:  # pixels stay undecoded; the stamp comes from the raw bytes if it can
                scan.capture_ns.append(raw_stamps[msg.topic].stamp(msg) if need_decode else 0)
                _append_position(scan, msg)
                for ref in users:
                    index = len(scan.log_ns) - 1
                    if ref not in images and index not in scan.bad:
                        try:
                            images[ref] = _image_info(msg, index, ref)
                        except FrameDataError as err:  # a damaged first frame: try the next
                            scan.bad[index] = bad_reason(err)
                            scan.first_good = index + 1
            else:
                decoded = msg.decode() if decoded is None else decoded
                _scan_numeric(
                    scan, msg, decoded, capture_stamp_ns(decoded) or 0, users, extractors, rows
                )
            if msg.topic == split_name and split is not None and scan.topic == split.split_on:
                decoded = msg.decode() if decoded is None else decoded
                scan.texts.append(_marker_text(decoded, split.task_field, split.split_on))
        pending += 1
        if progress is not None and pending >= 256:
            progress(pending)
            pending = 0
    if progress is not None and pending:
        progress(pending)
    for ref in refs:
        if topics[ref.source.stream].image and ref not in images:
            raise _no_decodable_frame(topics[ref.source.stream], ref, str(rec.path))
    for name, frames in readers.items():
        for scan, frame in frames:
            if frame is not None and scan.count == 0 and name != frame.static:
                raise MappingError(frame.absent_error(name, str(rec.path)))
    for scan in topics.values():
        scan.finish(mapping.clock)
    if split is not None:
        _align_marker(topics[split.split_on], [topics[r.source.stream] for r in refs])
    values = {
        r: _source_values(rows[r].array(), extractors[r], topics[r.source.stream], mapping.clock)
        for r in refs
        if not topics[r.source.stream].image
    }
    return Scan(topics, values, images, _salvage_dict(rec))


def _fields(source: Source) -> tuple[str, ...]:
    """The paths a source reads; a composed tf pose's default is its whole ``transform``."""
    if source.parent is not None and not source.fields:
        return ("transform",)
    return source.fields


TF_STATIC = "/tf_static"  # where tf2 publishes the tree's fixed links (latched)


def _tf_reader(source: Source, topic: str, info: dict[str, Any]) -> TfFrame | TfChain | None:
    """What picks ``source``'s samples out of ``topic``'s tf messages (None: not a tf frame);
    a composed pose also reads the recording's ``/tf_static``."""
    if source.frame is None:
        return None
    if source.parent is None:
        return TfFrame(source.frame)
    static = next((n for n in (TF_STATIC, TF_STATIC[1:]) if n in info and info[n].count), None)
    return TfChain(source.frame, source.parent, None if static == topic else static)


def _append_position(scan: TopicScan, msg: Message) -> None:
    """Record ``msg``'s log time and place in the file as the stream's next message."""
    scan.log_ns.append(msg.log_time_ns)
    scan.file_order.append(msg.file_order)
    scan.file_position.append(msg.file_position)


def _scan_numeric(
    scan: TopicScan,
    msg: Message,
    payload: Any,
    capture_ns: int,
    users: Sequence[SourceRef],
    extractors: dict[SourceRef, Extractor],
    rows: dict[SourceRef, _Rows],
) -> None:
    """Add ``payload`` (a decoded message, or the transform one tf frame picked out of it)
    as the next message of ``scan``, with a row of values for each source reading it."""
    _append_position(scan, msg)
    scan.capture_ns.append(capture_ns)
    for ref in users:
        try:
            rows[ref].append(extractors[ref].extract(payload))
        except MappingError as err:
            raise _at_message(err, msg, len(scan.log_ns) - 1, ref.source.stream) from err


def _source_values(
    rows: np.ndarray, extractor: Extractor, topic: TopicScan, clock: str
) -> SourceValues:
    """A source's values; those of several publishers' joint sets merged per joint."""
    if extractor.merged is None:
        return SourceValues(rows, extractor.names)
    assert topic.times is not None
    merged = merge(
        extractor.merged,
        rows,
        topic.times.stamps,
        topic.times.order,
        np.asarray(topic.log_ns, dtype=np.int64),
    )
    streams = [_set_stream(topic, merged, k, clock) for k in merged.contributing]
    return SourceValues(rows, extractor.names, merged, streams)


def _set_stream(topic: TopicScan, merged: MergedValues, k: int, clock: str) -> TopicScan:
    """The messages of joint set ``k`` of a merged topic as a stream of their own (one
    publisher's), on which the clock rules and time checks run as on any stream's; a set
    that would leave the topic's header clock (no capture stamps in an otherwise stamped
    topic) is refused."""
    ids = merged.set_ids
    pick = np.flatnonzero(ids == k)
    label = merged.sets[k].label()
    sub = TopicScan(topic.topic, f"{topic.name} {label}", topic.msgtype, False)
    for name in ("log_ns", "capture_ns", "file_order", "file_position"):
        getattr(sub, name).extend(np.asarray(getattr(topic, name), dtype=np.int64)[pick].tolist())
    sub.finish(clock)
    if topic.clock == "header" and sub.clock != "header":
        raise MappingError(
            f"topic {topic.name}: the messages of its joint set {label} are on the "
            f"{sub.clock} clock ({sub.clock_note}) but its other messages on the "
            "header clock: one topic's publishers must share a clock to be merged per joint; "
            "convert with clock: log"
        )
    return sub


class _Rows:
    """Rows of one source's values, appended into a doubling float32 buffer (no per-row objects)."""

    def __init__(self) -> None:
        self._buf = np.zeros((0, 0), dtype=np.float32)
        self._n = 0

    def append(self, row: np.ndarray) -> None:
        if self._n == self._buf.shape[0]:
            grown = np.zeros((max(64, 2 * self._n), row.size), dtype=np.float32)
            if self._n:
                grown[: self._n] = self._buf[: self._n]
            self._buf = grown
        self._buf[self._n] = row
        self._n += 1

    def array(self) -> np.ndarray:
        """float32 ``[n, dim]``."""
        return self._buf[: self._n].copy()


class _RawStamp:
    """Header stamps of image messages read from their serialised bytes (no deserialising).

    ROS1 and CDR ``Image``/``CompressedImage`` begin with ``std_msgs/Header``, whose stamp sits
    at bytes 4..12 (after ROS1's ``seq`` or CDR's encapsulation header). The first message of
    a topic is decoded as well and the fast path is kept only if both agree.
    """

    def __init__(self, encoding: str) -> None:
        self.encoding = encoding
        self.fast: bool | None = None if encoding in ("cdr", "ros1") else False

    def stamp(self, msg: Message) -> int:
        """The message's capture stamp in ns (0 when it has none)."""
        if self.fast:
            return _stamp_from_bytes(msg.raw, self.encoding)
        decoded = capture_stamp_ns(msg.decode()) or 0
        if self.fast is None:
            try:
                self.fast = _stamp_from_bytes(msg.raw, self.encoding) == decoded and decoded != 0
            except struct.error:
                self.fast = False
        return decoded


def _stamp_from_bytes(raw: bytes | memoryview, encoding: str) -> int:
    if encoding == "ros1":
        sec, nsec = struct.unpack_from("<II", raw, 4)
    else:  # CDR: byte 1 of the encapsulation header is 1 (or 3) for little endian
        order = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack_from(f"{order}iI", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def _align_marker(marker: TopicScan, streams: list[TopicScan]) -> None:
    """Put a marker without capture stamps on the header clock of the streams it cuts.

    Markers (e.g. ``std_msgs/String``) rarely carry a header; when the streams use header
    time, the marker's log time is shifted by their median capture-minus-log offset.
    """
    if marker.clock == "header":
        return
    offsets = [_stamped_offsets(s) for s in streams if s.clock == "header" and s is not marker]
    if not offsets:
        return
    offset = int(np.median(np.concatenate(offsets)))
    marker.times = StreamTimes.from_stamps(np.asarray(marker.log_ns, dtype=np.int64) + offset)
    marker.clock = "log+offset"
    marker.clock_note = (
        f"no capture stamps: log time shifted by the streams' median capture-log offset "
        f"({offset / 1e6:+.3f} ms)"
    )


def _stamped_offsets(scan: TopicScan) -> np.ndarray:
    """Capture minus log time (ns) of the messages that have a capture stamp, int64 ``[k]``."""
    cap = np.asarray(scan.capture_ns, dtype=np.int64)
    return cap[cap != 0] - np.asarray(scan.log_ns, dtype=np.int64)[cap != 0]


def _at_message(err: MappingError, msg: Message, index: int, topic: str) -> MappingError:
    """``err`` (which begins ``topic {topic}: ``) of message ``index`` of a topic, saying
    which message it is; the first message's errors (about the mapping) pass unchanged."""
    if index == 0:
        return err
    sec, nsec = divmod(msg.log_time_ns, 1_000_000_000)
    where = f"topic {msg.topic} message {index} (log time {sec}.{nsec:09d} s)"
    return MappingError(f"{where}: {str(err).removeprefix(f'topic {topic}: ')}")


def bad_reason(err: FrameDataError) -> str:
    """Why an image message cannot be decoded, without :func:`decode_message`'s prefix
    naming the message."""
    return str(err.__cause__ or err)


def _no_decodable_frame(topic: TopicScan, ref: SourceRef, where: str) -> FrtcUserError:
    """The error for a camera none of whose messages can be decoded."""
    sec, nsec = divmod(int(topic.log_ns[0]), 1_000_000_000)
    return FrtcUserError(
        f"{where}: none of the {topic.count} messages of camera topic {topic.name} can be "
        f"decoded, so {ref.feature} has no frame (the first, message 0 at log time "
        f"{sec}.{nsec:09d} s: {topic.bad[0]}); remove {ref.feature} from the mapping, or "
        "convert a recording in which the camera worked"
    )


def _image_info(msg: Message, index: int, ref: SourceRef) -> ImageInfo:
    """Shape of the first frame of an image source (message ``index`` of its topic)."""
    frame = decode_message(msg, index=index, resize=ref.source.resize)
    return ImageInfo(tuple(int(x) for x in frame.shape), frame.ndim == 2)


def _marker_text(payload: Any, task_field: str | None, topic: str) -> str:
    if task_field is None:
        return ""
    value = payload
    for part in task_field.split("."):
        value = get_member(value, part)
    if value is None:
        raise MappingError(f"episodes.task_field '{task_field}' not found in messages of {topic}")
    return str(value)


def _check_sources(
    mapping: MappingSpec, topics: dict[str, TopicScan], refs: list[SourceRef]
) -> None:
    for ref in refs:
        scan = topics[ref.source.stream]
        if scan.image and ref.source.frame is not None:
            raise MappingError(
                f"{ref.label}: frame picks a transform out of a tf topic, not an image"
            )
        if scan.image and (ref.source.fields or ref.source.select):
            raise MappingError(f"{ref.label}: an image topic takes no field/select (use resize)")
        if not scan.image and ref.source.resize is not None:
            raise MappingError(f"{ref.label}: resize applies to image topics only ({scan.msgtype})")
        base = ref.source.relative_to
        if base is not None and any(topics[s.stream].image for s in mapping.feature(base).sources):
            raise MappingError(
                f"{ref.label}: relative_to '{base}' is an image feature; name a numeric one "
                "(e.g. observation.state)"
            )
    for feat in mapping.features:
        kinds = {topics[s.stream].image for s in feat.sources}
        if True in kinds and len(feat.sources) > 1:
            raise MappingError(f"feature {feat.key}: an image feature has exactly one source")
        if feat.derived is not None and any(
            topics[s.stream].image for s in mapping.feature(feat.derived.from_feature).sources
        ):
            raise MappingError(
                f"feature {feat.key}: from: must name a numeric feature, not an image"
            )


def _salvage_dict(rec: Recording) -> dict[str, Any]:
    info = getattr(rec, "salvage", None)
    if info is None:
        return {"damaged": False}
    return {
        "damaged": bool(info.damaged),
        "detail": info.detail,
        "messages_recovered": int(info.messages_recovered),
        "last_good_log_time_ns": info.last_good_log_time_ns,
    }
