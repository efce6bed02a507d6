"""The mapping file: which topic and field feeds which LeRobot feature (typed schema).

Shape (issue 2; extended, never changed)::

    fps: 30                 # output rate, frames per second (required)
    robot_type: my_arm      # -> info.json
    task: "pick the cube"   # default task of every episode
    clock: header           # header | log
    max_age: 0.1            # seconds (default 3/fps; .inf allowed)
    on_stale: hold          # hold | drop_episode | error
    max_gap: 5              # seconds every stream may be silent before the episode is split
    episodes: {split_on: /episode_marker, task_field: data}   # optional splitting
    features:
      observation.images.front: {topic: /cam/image_raw/compressed, resize: [240, 320]}
      observation.state: [{topic: /follower/joint_states, field: position}]
      action: [{topic: /leader/joint_states, field: position, select: [0, 1, 2]}]
      # or, for rigs without a leader arm: action: {from: observation.state, shift: 1}
      # or relative actions (leader minus follower at the same tick, LeRobot's "relative"):
      # action: [{topic: /leader/joint_states, field: position, relative_to: observation.state}]
      # one frame of a /tf that several publishers feed (the transform to that child frame):
      # observation.base_pose: {topic: /tf, frame: base_link}
      # an end effector's pose in the base frame, composed through the tree (and /tf_static):
      # observation.ee_pose: {topic: /tf, frame: tool0, parent: base_link}

Every key is checked when the file is loaded: an unknown or mistyped key fails with its full
path (``features.action[0].feild``) and the nearest valid key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from frtc_data.errors import MappingError, did_you_mean
from frtc_data.schema import choice_error, join, read_yaml_text, unknown_key_hint

CLOCKS = ("header", "log")
ON_STALE = ("hold", "drop_episode", "error")
TOP_KEYS = (
    "fps",
    "robot_type",
    "task",
    "clock",
    "max_age",
    "on_stale",
    "max_gap",
    "episodes",
    "features",
)
DEFAULT_MAX_GAP_S = 5.0
"""Seconds in which no mapped stream may have a message (a paused recording, a clock that
stepped ahead) before the episode is split there (``max_gap``; ``.inf``: never split)."""
SOURCE_KEYS = (
    "topic", "field", "select", "max_age", "resize", "latched", "relative_to", "frame", "parent",
)  # fmt: skip
DERIVED_KEYS = ("from", "shift")
EPISODE_KEYS = ("split_on", "task_field")


@dataclass(frozen=True)
class Source:
    """One input stream of a feature: a topic and the part of its messages to read."""

    topic: str  # topic (channel) name in the recording
    fields: tuple[str, ...] = ()  # dotted paths into the message; () = the whole message
    select: tuple[int | str, ...] | None = None  # indices (or names) kept from the flat vector
    max_age_s: float | None = None  # overrides the mapping's max_age for this source
    resize: tuple[int, int] | None = None  # images only: output (height, width)
    latched: bool = False  # published once (e.g. initial scene state): holds forever
    relative_to: str | None = None  # values minus this feature's at the same tick (same width)
    frame: str | None = None  # a tf topic: the transform to this child frame, from the messages
    # that hold it (fields are read from that TransformStamped); one publisher's frames of many
    parent: str | None = None  # with frame: the frame's pose in this one, composed through tf

    @property
    def stream(self) -> str:
        """What the source's samples are: the topic, or one frame of a tf topic
        (``/tf [base_link]``, ``/tf [base -> ee]`` composed), a stream with its own times."""
        if self.frame is None:
            return self.topic
        if self.parent is None:
            return f"{self.topic} [{self.frame}]"
        return f"{self.topic} [{self.parent} -> {self.frame}]"

    def __post_init__(self) -> None:
        if not self.topic:
            raise ValueError("topic must not be empty")
        if self.frame is not None and not self.frame.strip("/ "):
            raise ValueError("frame must name a child frame (child_frame_id), e.g. base_link")
        if self.frame is not None and self.resize is not None:
            raise ValueError("frame picks a transform out of a tf topic; resize is for images")
        if self.parent is not None and self.frame is None:
            raise ValueError("parent needs frame: the child frame whose pose in parent is read")
        if self.parent is not None and not self.parent.strip("/ "):
            raise ValueError("parent must name a frame of the tf tree, e.g. base_link")
        same = self.parent is not None and self.frame is not None
        if same and str(self.parent).strip("/ ") == str(self.frame).strip("/ "):
            raise ValueError(f"parent and frame are both '{self.frame}': name two frames")
        if self.max_age_s is not None and not self.max_age_s > 0:
            raise ValueError(f"max_age must be > 0 seconds, got {self.max_age_s}")
        if self.resize is not None and min(self.resize) <= 0:
            raise ValueError(
                f"resize must be two positive integers [height, width], got {self.resize}"
            )


@dataclass(frozen=True)
class Derived:
    """A feature computed from another one: ``value[f] = other[f + shift]``."""

    from_feature: str  # key of a feature read from sources
    shift: int  # ticks; +1 = the next tick (the episode loses its last ``shift`` ticks)

    def __post_init__(self) -> None:
        if self.shift == 0:
            raise ValueError("shift must be a non-zero number of ticks")


@dataclass(frozen=True)
class Feature:
    """One LeRobot feature: sources concatenated in order, or a shifted copy of another feature."""

    key: str  # LeRobot feature key, e.g. "observation.state"
    sources: tuple[Source, ...] = ()  # read from the recording (empty when derived)
    derived: Derived | None = None  # {from: feature, shift: k}

    def __post_init__(self) -> None:
        if (self.derived is None) != bool(self.sources):
            raise ValueError("a feature is either a list of sources or {from, shift}")


@dataclass(frozen=True)
class EpisodeSplit:
    """Split each input into episodes at the messages of a marker topic."""

    split_on: str  # marker topic; each of its messages starts a new episode at its time
    task_field: str | None = None  # marker field holding the task of the episode it starts


@dataclass(frozen=True)
class MappingSpec:
    """A validated mapping file (see the module docstring for the YAML shape)."""

    fps: int  # output frames per second
    features: tuple[Feature, ...]  # in file order
    robot_type: str = "unknown"  # -> info.json robot_type
    task: str = "teleoperation"  # default task text of every episode
    clock: str = "header"  # header = capture stamps (log time where absent); log = log time
    max_age_s: float | None = None  # a tick whose newest sample is older is stale; None = 3/fps
    on_stale: str = "hold"  # hold | drop_episode | error
    episodes: EpisodeSplit | None = None  # None = one input, one episode
    max_gap_s: float = DEFAULT_MAX_GAP_S  # all streams silent longer: the episode is split

    def __post_init__(self) -> None:
        if not self.max_gap_s > 0:
            raise ValueError(f"max_gap must be > 0 seconds, got {self.max_gap_s}")
        if self.fps <= 0:
            raise ValueError(f"fps must be a positive integer, got {self.fps}")
        if self.clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {self.clock!r}")
        if self.on_stale not in ON_STALE:
            raise ValueError(f"on_stale must be one of {ON_STALE}, got {self.on_stale!r}")
        if self.max_age_s is not None and not self.max_age_s > 0:
            raise ValueError(f"max_age must be > 0 seconds, got {self.max_age_s}")
        if not self.features:
            raise ValueError("features must name at least one feature")
        keys = [f.key for f in self.features]
        for feat in self.features:
            for source in feat.sources:
                if source.relative_to is not None:
                    self._check_relative_base(feat.key, source.relative_to, keys)
            if feat.derived is None:
                continue
            src = feat.derived.from_feature
            base = next((f for f in self.features if f.key == src), None)
            if base is None:
                raise ValueError(f"from: '{src}' is not a feature{did_you_mean(src, keys)}")
            if base.derived is not None:
                raise ValueError(
                    f"from: '{src}' is itself derived; point at a feature with sources"
                )

    def _check_relative_base(self, key: str, base_key: str, keys: list[str]) -> None:
        """``relative_to`` must name another feature read plainly from its sources."""
        base = next((f for f in self.features if f.key == base_key), None)
        if base is None:
            raise ValueError(
                f"relative_to: '{base_key}' is not a feature{did_you_mean(base_key, keys)}"
            )
        if (
            base_key == key
            or base.derived is not None
            or any(s.relative_to is not None for s in base.sources)
        ):
            raise ValueError(
                f"relative_to: '{base_key}' must be another feature read from sources, not "
                "derived or relative itself"
            )

    @property
    def max_gap_ns(self) -> float:
        """``max_gap`` in ns (``inf``: never split at a silence)."""
        return self.max_gap_s * 1e9

    @property
    def default_max_age_s(self) -> float:
        """The mapping-wide max_age in seconds (3 ticks unless given)."""
        return self.max_age_s if self.max_age_s is not None else 3.0 / self.fps

    def max_age_ns(self, source: Source) -> float:
        """Max age of ``source`` in ns (``inf`` allowed); latched sources never go stale."""
        if source.latched:
            return math.inf
        age = source.max_age_s if source.max_age_s is not None else self.default_max_age_s
        return age * 1e9

    def feature(self, key: str) -> Feature:
        """The feature named ``key``."""
        for feat in self.features:
            if feat.key == key:
                return feat
        raise KeyError(key)

    def topics(self) -> list[str]:
        """Every topic the mapping reads (sources, then the split marker), without duplicates."""
        names = [s.topic for f in self.features for s in f.sources]
        if self.episodes is not None:
            names.append(self.episodes.split_on)
        return list(dict.fromkeys(names))


@dataclass
class _Ctx:
    """Where in the file a value sits, for error messages."""

    origin: str
    path: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def at(self, part: str) -> _Ctx:
        return _Ctx(self.origin, join(self.path, part))

    def fail(self, what: str) -> MappingError:
        where = f" at '{self.path}'" if self.path else ""
        return MappingError(f"{self.origin}{where}: {what}")


def load_mapping(path: str | Path) -> MappingSpec:
    """Read and validate a mapping YAML file."""
    return parse_mapping(read_mapping_yaml(Path(path)), origin=str(path))


def read_mapping_yaml(path: Path) -> dict[str, Any]:
    """The file's top-level YAML mapping as plain values (not yet validated).

    Every way the file can fail to be a YAML mapping (missing, unreadable, binary, not UTF-8,
    bad YAML, a list or scalar at the top) is a one-line :class:`MappingError` naming the file.
    """
    if not path.is_file():
        raise MappingError(
            f"mapping file {path} not found: pass an existing YAML file to --mapping"
        )
    text = read_yaml_text(path, "mapping file", MappingError)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise MappingError(f"{path}:{line} is not valid YAML ({_first_line(err)})") from err
    if not isinstance(data, dict):
        got = "nothing (the file is empty)" if data is None else _top_kind(data)
        raise MappingError(
            f"{path}: the top level must be a mapping of keys (fps: ..., features: ...), got {got}"
        )
    return data


def _top_kind(value: Any) -> str:
    if isinstance(value, list):
        return f"a list of {len(value)} item{'s' * (len(value) != 1)}"
    text = repr(value)
    return f"a {type(value).__name__} ({text if len(text) <= 40 else text[:37] + '...'})"


def parse_mapping(data: Any, *, origin: str = "mapping") -> MappingSpec:
    """Validate a mapping already loaded into plain Python values (dicts, lists, scalars)."""
    ctx = _Ctx(origin)
    raw = _as_dict(data, ctx, "a mapping with fps and features")
    _check_keys(raw, TOP_KEYS, ctx)
    for required in ("fps", "features"):
        if required not in raw:
            raise ctx.fail(f"missing required key '{required}'")
    features_raw = _as_dict(raw["features"], ctx.at("features"), "feature key -> source(s)")
    features = tuple(
        _parse_feature(str(key), value, ctx.at("features").at(str(key)))
        for key, value in features_raw.items()
    )
    episodes = raw.get("episodes")
    try:
        return MappingSpec(
            fps=_as_int(raw["fps"], ctx.at("fps")),
            features=features,
            robot_type=_as_str(raw.get("robot_type", "unknown"), ctx.at("robot_type")),
            task=_as_str(raw.get("task", "teleoperation"), ctx.at("task")),
            clock=_choice(raw.get("clock", "header"), CLOCKS, ctx.at("clock")),
            max_age_s=_opt_seconds(raw.get("max_age"), ctx.at("max_age")),
            on_stale=_choice(raw.get("on_stale", "hold"), ON_STALE, ctx.at("on_stale")),
            episodes=None if episodes is None else _parse_split(episodes, ctx.at("episodes")),
            max_gap_s=_opt_seconds(raw.get("max_gap"), ctx.at("max_gap")) or DEFAULT_MAX_GAP_S,
        )
    except ValueError as err:
        raise ctx.fail(str(err)) from err


def _parse_feature(key: str, value: Any, ctx: _Ctx) -> Feature:
    if isinstance(value, dict) and "from" in value:
        _check_keys(value, DERIVED_KEYS, ctx)
        if "shift" not in value:
            raise ctx.fail("missing required key 'shift' (ticks, e.g. shift: 1)")
        try:
            derived = Derived(
                _as_str(value["from"], ctx.at("from")), _as_int(value["shift"], ctx.at("shift"))
            )
        except ValueError as err:
            raise ctx.fail(str(err)) from err
        return Feature(key, derived=derived)
    if isinstance(value, dict):
        return Feature(key, sources=(_parse_source(value, ctx),))
    if isinstance(value, list) and value:
        return Feature(
            key, sources=tuple(_parse_source(v, ctx.at(f"[{i}]")) for i, v in enumerate(value))
        )
    raise ctx.fail(
        "expected a source {topic: ...}, a non-empty list of sources, or {from: ..., shift: ...}"
    )


def _parse_source(value: Any, ctx: _Ctx) -> Source:
    raw = _as_dict(value, ctx, "a source {topic: ..., field: ...}")
    _check_keys(raw, SOURCE_KEYS, ctx)
    if "topic" not in raw:
        raise ctx.fail("missing required key 'topic'")
    field_raw = raw.get("field")
    if field_raw is None:
        fields: tuple[str, ...] = ()
    elif isinstance(field_raw, list):
        fields = tuple(_as_str(f, ctx.at(f"field[{i}]")) for i, f in enumerate(field_raw))
    else:
        fields = (_as_str(field_raw, ctx.at("field")),)
    select = raw.get("select")
    if select is not None:
        if not isinstance(select, list) or not select:
            raise ctx.at("select").fail("expected a non-empty list of indices or names")
        select = tuple(_index_or_name(s, ctx.at(f"select[{i}]")) for i, s in enumerate(select))
    resize = raw.get("resize")
    if resize is not None:
        if not isinstance(resize, list) or len(resize) != 2:
            raise ctx.at("resize").fail("expected [height, width]")
        resize = (_as_int(resize[0], ctx.at("resize[0]")), _as_int(resize[1], ctx.at("resize[1]")))
    latched = raw.get("latched", False)
    if not isinstance(latched, bool):
        raise ctx.at("latched").fail(f"expected true or false, got {latched!r}")
    relative_to = raw.get("relative_to")
    try:
        return Source(
            topic=_as_str(raw["topic"], ctx.at("topic")),
            fields=fields,
            select=select,
            max_age_s=_opt_seconds(raw.get("max_age"), ctx.at("max_age")),
            resize=resize,
            latched=latched,
            relative_to=None
            if relative_to is None
            else _as_str(relative_to, ctx.at("relative_to")),
            frame=None if raw.get("frame") is None else _as_str(raw["frame"], ctx.at("frame")),
            parent=None if raw.get("parent") is None else _as_str(raw["parent"], ctx.at("parent")),
        )
    except ValueError as err:
        raise ctx.fail(str(err)) from err


def _parse_split(value: Any, ctx: _Ctx) -> EpisodeSplit:
    raw = _as_dict(value, ctx, "{split_on: TOPIC}")
    _check_keys(raw, EPISODE_KEYS, ctx)
    if "split_on" not in raw:
        raise ctx.fail("missing required key 'split_on' (the marker topic)")
    task_field = raw.get("task_field")
    return EpisodeSplit(
        split_on=_as_str(raw["split_on"], ctx.at("split_on")),
        task_field=None if task_field is None else _as_str(task_field, ctx.at("task_field")),
    )


def _check_keys(raw: Mapping[str, Any], allowed: tuple[str, ...], ctx: _Ctx) -> None:
    for key in raw:
        if key not in allowed:
            raise ctx.at(str(key)).fail(f"unknown key '{key}'{unknown_key_hint(str(key), allowed)}")


def _as_dict(value: Any, ctx: _Ctx, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ctx.fail(f"expected {what}, got {_kind(value)}")
    return value


def _as_str(value: Any, ctx: _Ctx) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise ctx.fail(f"expected a string, got {_kind(value)}")
    return str(value)


def _as_int(value: Any, ctx: _Ctx) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
        raise ctx.fail(f"expected an integer, got {value!r}")
    return int(value)


def _index_or_name(value: Any, ctx: _Ctx) -> int | str:
    if isinstance(value, str):
        return value
    return _as_int(value, ctx)


def _opt_seconds(value: Any, ctx: _Ctx) -> float | None:
    if value is None:
        return None
    if isinstance(value, str) and value.strip().lower() in ("inf", ".inf"):
        return math.inf
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ctx.fail(f"expected seconds (a number or .inf), got {value!r}")
    if not value > 0:
        raise ctx.fail(f"expected seconds > 0, got {value!r}")
    return float(value)


def _choice(value: Any, options: tuple[str, ...], ctx: _Ctx) -> str:
    text = str(value)
    if text not in options:
        raise ctx.fail(choice_error(text, options))
    return text


def _kind(value: Any) -> str:
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return repr(value)


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
