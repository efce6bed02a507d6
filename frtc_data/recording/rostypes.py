"""ROS message types for the writers: names, definitions, and dict -> message building.

Messages reach the writer as nested dicts of fields (``{"header": {"stamp": {"sec": 1,
"nanosec": 2}, "frame_id": "cam"}, "data": ...}``). :class:`RosTypes` wraps a rosbags
typestore (ROS 2 Humble or ROS 1 Noetic) plus user-registered ``.msg`` definitions and
turns such dicts into the typestore's dataclasses, filling absent fields with their
defaults (zero, empty string, empty array) and rejecting unknown ones.

Type names are kept internally in the ROS 2 form ``pkg/msg/Type`` (rosbags does the same
for ROS 1); :func:`normalize_msgtype` accepts both spellings.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

from frtc_data.errors import FrtcUserError, did_you_mean

# rosbags base type name -> numpy dtype of a numeric array field.
NUMPY_DTYPES: dict[str, type[np.generic]] = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "octet": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}
TIME_TYPES = ("builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration")
HEADER_TYPE = "std_msgs/msg/Header"
BYTE_TYPES = ("uint8", "byte", "char", "octet")  # arrays of these are byte strings

# A field descriptor as rosbags stores it: (Nodetype, args).
FieldDesc = tuple[int, Any]


def is_flat_header(name: str, desc: FieldDesc) -> bool:
    """True for a ``header: std_msgs/Header`` field (flattened to timestamp + frame_id)."""
    return name == "header" and desc[0] == Nodetype.NAME and desc[1] == HEADER_TYPE


def normalize_msgtype(msgtype: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``; anything else raises FrtcUserError."""
    parts = msgtype.strip().split("/")
    if len(parts) == 2 and all(parts):
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and all(parts):
        return msgtype.strip()
    raise FrtcUserError(
        f"message type {msgtype!r} is not a ROS type name: use 'package/msg/Type' "
        "(e.g. 'sensor_msgs/msg/JointState')"
    )


def ros1_msgtype(msgtype: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs/JointState`` (the ROS 1 spelling)."""
    pkg, _, name = normalize_msgtype(msgtype).split("/")
    return f"{pkg}/{name}"


def time_ns_to_stamp(value: int) -> dict[str, int]:
    """Integer nanoseconds -> ``{"sec": s, "nanosec": ns}``."""
    sec, nanosec = divmod(int(value), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def stamp_parts(value: Any) -> tuple[int, int]:
    """A time as int nanoseconds or ``{"sec", "nanosec"}`` (or ``nsec``) -> (sec, nanosec)."""
    if isinstance(value, int | np.integer):
        sec, nanosec = divmod(int(value), 1_000_000_000)
        return sec, nanosec
    if isinstance(value, Mapping):
        unknown = set(value) - {"sec", "nanosec", "nsec"}
        if unknown:
            raise FrtcUserError(
                f"time field has unknown key {sorted(unknown)[0]!r}: use 'sec' and 'nanosec'"
            )
        return int(value.get("sec", 0)), int(value.get("nanosec", value.get("nsec", 0)))
    if hasattr(value, "sec") and hasattr(value, "nanosec"):
        return int(value.sec), int(value.nanosec)
    raise FrtcUserError(
        f"time value {value!r} is not int nanoseconds nor {{'sec': ..., 'nanosec': ...}}"
    )


class RosTypes:
    """A typestore for one ROS generation plus user types, and a dict -> message builder.

    ``ros_version`` 2 uses the ROS 2 Humble stock types, 1 the ROS 1 Noetic ones.
    """

    def __init__(self, ros_version: int) -> None:
        self.ros_version = ros_version
        store = Stores.ROS2_HUMBLE if ros_version == 2 else Stores.ROS1_NOETIC
        self.store: Typestore = get_typestore(store)
        self._builders: dict[str, Callable[[Any, str], Any]] = {}

    def register(self, msgtype: str, msgdef: str) -> str:
        """Add a type from ``.msg`` text (dependencies may follow as ``MSG: pkg/Type`` blocks)."""
        name = normalize_msgtype(msgtype)
        try:
            types = get_types_from_msg(msgdef, name)
            self.store.register(types)
        except Exception as exc:  # rosbags raises several parser/typesys errors
            raise FrtcUserError(
                f"cannot register message type {name!r}: {exc}; check the .msg text"
            ) from exc
        self._builders.clear()
        return name

    def require(self, msgtype: str) -> str:
        """The normalised name of a known type; unknown types raise with a hint."""
        name = normalize_msgtype(msgtype)
        if name not in self.store.fielddefs:
            raise FrtcUserError(
                f"message type {name!r} has no definition{did_you_mean(name, self.store.fielddefs)}"
                "; register it first with RecordingWriter.register_type(msgtype, msg_text)"
            )
        return name

    def fields(self, msgtype: str) -> list[tuple[str, FieldDesc]]:
        """The (name, descriptor) list of a known type (constants excluded)."""
        return list(self.store.fielddefs[msgtype][1])

    def build(self, msgtype: str, msg: Any) -> Any:
        """A typestore dataclass of ``msgtype`` from a nested dict (or a ready instance)."""
        return self._builder(msgtype)(msg, msgtype)

    def _builder(self, msgtype: str) -> Callable[[Any, str], Any]:
        builder = self._builders.get(msgtype)
        if builder is None:
            builder = self._make_builder(msgtype)
            self._builders[msgtype] = builder
        return builder

    def _make_builder(self, msgtype: str) -> Callable[[Any, str], Any]:
        cls = self.store.types[msgtype]
        plan = [(name, self._converter(desc)) for name, desc in self.fields(msgtype)]
        names = [name for name, _ in plan]
        is_time = msgtype in TIME_TYPES

        def build(value: Any, path: str) -> Any:
            if isinstance(value, cls):
                return value
            if value is None:
                value = {}
            if is_time and not isinstance(value, Mapping):
                sec, nanosec = stamp_parts(value)
                return cls(sec, nanosec)
            if not isinstance(value, Mapping):
                raise FrtcUserError(
                    f"field {path!r} must be a dict of {msgtype} fields, got {type(value).__name__}"
                )
            for key in value:
                if key not in names and not (is_time and key == "nsec"):
                    raise FrtcUserError(
                        f"{msgtype} has no field {key!r} (at {path!r}){did_you_mean(key, names)}"
                    )
            if is_time:
                return cls(*stamp_parts(value))
            args = [convert(value.get(name), f"{path}.{name}") for name, convert in plan]
            return cls(*args)

        return build

    def _converter(self, desc: FieldDesc) -> Callable[[Any, str], Any]:
        kind, args = desc
        if kind == Nodetype.BASE:
            return _base_converter(args[0])
        if kind == Nodetype.NAME:
            return lambda value, path: self._builder(args)(value, path)
        (sub_kind, sub_args), length = args
        fixed = length if kind == Nodetype.ARRAY else 0
        if sub_kind == Nodetype.BASE and sub_args[0] in NUMPY_DTYPES:
            return _array_converter(NUMPY_DTYPES[sub_args[0]], fixed)
        item = self._converter((sub_kind, sub_args))

        def convert_list(value: Any, path: str) -> list[Any]:
            items = [] if value is None else list(value)
            if fixed and value is None:
                items = [None] * fixed
            if fixed and len(items) != fixed:
                raise FrtcUserError(f"field {path!r} needs exactly {fixed} items, got {len(items)}")
            return [item(v, f"{path}[{i}]") for i, v in enumerate(items)]

        return convert_list


def _base_converter(type_name: str) -> Callable[[Any, str], Any]:
    cast: Callable[[Any], Any] = int
    default: Any = 0
    if type_name == "string":
        cast, default = str, ""
    elif type_name == "bool":
        cast, default = bool, False
    elif type_name.startswith("float"):
        cast, default = float, 0.0

    def convert(value: Any, path: str) -> Any:
        if value is None:
            return default
        try:
            return cast(value)
        except (TypeError, ValueError):
            raise FrtcUserError(
                f"field {path!r} must be a {type_name}, got {type(value).__name__}"
            ) from None

    return convert


def _array_converter(dtype: type[np.generic], fixed: int) -> Callable[[Any, str], np.ndarray]:
    def convert(value: Any, path: str) -> np.ndarray:
        if value is None:
            arr = np.zeros(fixed, dtype=dtype)
        elif isinstance(value, bytes | bytearray | memoryview) and dtype is np.uint8:
            arr = np.frombuffer(value, dtype=np.uint8)
        else:
            arr = np.asarray(value)
            if arr.dtype != dtype:
                arr = arr.astype(dtype)
            arr = arr.reshape(-1)
        if fixed and arr.size != fixed:
            raise FrtcUserError(f"field {path!r} needs exactly {fixed} values, got {arr.size}")
        return arr

    return convert
