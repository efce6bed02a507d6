"""Message definitions for ROS payloads: recording first, then ``--msg-dir``, then stock.

One :class:`TypeResolver` per opened recording keeps one rosbags typestore per wire
encoding (``cdr`` starts from the latest ROS2 store, ``ros1`` from ROS1 Noetic). The
definitions a recording carries win over every other source, because they are what its
bytes were written with; user ``.msg`` files fill the gaps and may replace stock types.

``--msg-dir`` layout: every ``*.msg`` below the folder (recursively) defines one type
named after the file. In ``<pkg>/msg/<Type>.msg`` (a ROS workspace) it is
``<pkg>/msg/<Type>``; in ``<pkg>/srv/`` or ``<pkg>/action/`` it is ``<pkg>/srv/<Type>``
(e.g. service event types such as ``AddTwoInts_Event``); a flat ``<pkg>/<Type>.msg``
is ``<pkg>/msg/<Type>``. The package is always the name of the folder above.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from frtc_data.errors import FrtcUserError, RecordingError

ROS_ENCODINGS = ("cdr", "ros1")
_BASE_STORES = {"cdr": Stores.LATEST, "ros1": Stores.ROS1_NOETIC}
_SECTION = "=" * 80 + "\n"
_KINDS = ("msg", "srv", "action")
_COPY_BELOW = 1 << 16

Decoder = Callable[[bytes | memoryview], Any]


def load_msg_dirs(msg_dirs: Iterable[str | Path]) -> dict[str, str]:
    """Read user ``.msg`` files: ``{"pkg/msg/Type": text}`` (see the module docstring)."""
    found: dict[str, str] = {}
    for raw_dir in msg_dirs:
        root = Path(raw_dir).expanduser()
        if not root.is_dir():
            raise FrtcUserError(f"--msg-dir {root}: not a folder of .msg files")
        for file in sorted(root.rglob("*.msg")):
            kind = file.parent.name if file.parent.name in _KINDS else "msg"
            package = file.parent.parent if file.parent.name in _KINDS else file.parent
            found.setdefault(f"{package.name}/{kind}/{file.stem}", file.read_text("utf-8"))
    return found


def parse_definition(msgtype: str, schema_encoding: str, text: str) -> dict[str, Any]:
    """Parse a recording's definition text into rosbags type trees (empty when unusable).

    ``schema_encoding`` is ``msg``/``ros1msg``/``ros2msg`` (concatenated ``MSG:``
    sections) or ``ros2idl`` (``IDL:`` sections).
    """
    if not text.strip():
        return {}
    try:
        if schema_encoding == "ros2idl":
            if text.startswith(_SECTION + "IDL: ") or f"\n{_SECTION}IDL: " in text:
                types: dict[str, Any] = {}
                for section in text.split(_SECTION):
                    if section.startswith("IDL: "):
                        types.update(get_types_from_idl(section.split("\n", 1)[1]))
                return types
            return dict(get_types_from_idl(text))
        return dict(get_types_from_msg(text, normalize_msgtype(msgtype)))
    except (TypesysError, IndexError, ValueError):
        return {}


class TypeResolver:
    """Collects definitions, then builds decoders per (encoding, message type)."""

    def __init__(self, msg_dirs: Iterable[str | Path] = ()) -> None:
        self._user = load_msg_dirs(msg_dirs)
        self._recorded: dict[str, dict[str, Any]] = {enc: {} for enc in ROS_ENCODINGS}
        self._stores: dict[str, Typestore] = {}

    def add(
        self, encoding: str, msgtype: str, schema_encoding: str, text: str, digest: str = ""
    ) -> None:
        """Remember a definition carried by the recording (first one of a name wins).

        ``digest`` is a ROS1 connection's md5sum: when it equals the stock type's, the
        definitions are the same and parsing the text is skipped.
        """
        recorded = self._recorded.get(encoding)
        if recorded is None or self._stores or normalize_msgtype(msgtype) in recorded:
            return
        if digest and encoding == "ros1" and digest == _stock_md5(normalize_msgtype(msgtype)):
            return
        for name, tree in parse_definition(msgtype, schema_encoding, text).items():
            recorded.setdefault(name, tree)

    def _store(self, encoding: str, *, recorded: bool = True) -> Typestore:
        name = encoding if recorded else f"{encoding}:stock"
        store = self._stores.get(name)
        if store is None:
            defs = self._recorded[encoding] if recorded else {}
            store = _build_store(encoding, defs, self._user)
            self._stores[name] = store
        return store

    def has_definition(self, encoding: str, msgtype: str) -> bool:
        """Whether ``msgtype`` and every type it nests are defined for ``encoding``."""
        if encoding not in self._recorded:
            return False
        return _complete(self._store(encoding), normalize_msgtype(msgtype), set())

    def decoder(self, encoding: str, msgtype: str, topic: str) -> Decoder:
        """A function raw bytes -> rosbags message object (assumes ``has_definition``).

        Should the recording's own definition not fit its bytes (some recorders store
        placeholder definitions), the stock/``--msg-dir`` definition is tried and, if
        it fits, used for the rest of the topic.
        """
        name = normalize_msgtype(msgtype)
        stores = [self._store(encoding)]
        if name in self._recorded[encoding]:
            stock = self._store(encoding, recorded=False)
            if _complete(stock, name, set()):
                stores.append(stock)
        method = "deserialize_cdr" if encoding == "cdr" else "deserialize_ros1"
        funcs: list[Callable[[bytes | memoryview, str], Any]] = [
            getattr(store, method) for store in stores
        ]

        def decode(raw: bytes | memoryview) -> Any:
            if len(raw) < _COPY_BELOW and isinstance(raw, memoryview):
                raw = raw.tobytes()  # small payloads deserialise faster from bytes
            try:
                return funcs[0](raw, name)
            except SerdeError as err:
                first = err
            for func in funcs[1:]:
                try:
                    message = func(raw, name)
                except SerdeError:
                    continue
                funcs[:] = [func]
                return message
            raise RecordingError(
                f"a message on {topic} does not decode as {msgtype} ({first}); the "
                "recording is corrupt or its definition differs (check --msg-dir)"
            ) from first

        return decode


def missing_decoder(msgtype: str, topic: str, reason: str = "") -> Decoder:
    """A decoder that explains why ``topic`` cannot be decoded."""
    if reason:
        text = f"cannot decode topic {topic} ({msgtype}): {reason}"
    else:
        pkg, _, name = normalize_msgtype(msgtype).partition("/msg/")
        text = (
            f"cannot decode topic {topic}: no definition of {msgtype} in the recording, the "
            f"stock ROS types or --msg-dir; pass --msg-dir DIR holding {pkg}/msg/{name}.msg"
        )

    def decode(_raw: bytes | memoryview) -> Any:
        raise FrtcUserError(text)

    return decode


@functools.cache
def _stock_md5(name: str) -> str:
    """md5sum of the stock ROS1 Noetic definition of ``name`` ("" when not stock)."""
    store = _stock_ros1()
    if name not in store.fielddefs:
        return ""
    try:
        return store.generate_msgdef(name, ros_version=1)[1]
    except (KeyError, TypesysError):
        return ""


@functools.cache
def _stock_ros1() -> Typestore:
    from rosbags.typesys import get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def _build_store(encoding: str, recorded: dict[str, Any], user: dict[str, str]) -> Typestore:
    from rosbags.typesys import get_typestore

    store = get_typestore(_BASE_STORES[encoding])
    types: dict[str, Any] = {}
    for name, text in user.items():
        for sub, tree in parse_definition(name, "msg", text).items():
            types.setdefault(sub, tree)
    types.update(recorded)
    if not types:
        return store
    for name in types:
        store.fielddefs.pop(name, None)
        store.types.pop(name, None)
        store.cache.pop(name, None)
    try:
        store.register(types)
    except (TypesysError, SyntaxError, NameError) as err:
        raise RecordingError(f"cannot use the message definitions found ({err})") from err
    return store


def _complete(store: Typestore, name: str, seen: set[str]) -> bool:
    if name in seen:
        return True
    entry = store.fielddefs.get(name)
    if entry is None:
        return False
    seen.add(name)
    for _field, desc in entry[1]:
        nodetype: Any = desc[0]
        detail: Any = desc[1]
        if nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            nodetype, detail = detail[0][0], detail[0][1]
        if nodetype == Nodetype.NAME and not _complete(store, str(detail), seen):
            return False
    return True
