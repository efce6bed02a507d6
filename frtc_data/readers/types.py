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
import re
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
_IDL_DELIMITER = re.compile(r"^={80}[ \t]*\r?\nIDL: *([^\r\n]*)(?:\r?\n|\Z)", re.MULTILINE)
_NL = "\n"
_KINDS = ("msg", "srv", "action")
_COPY_BELOW = 1 << 16
_PLAIN_CDR = (b"\x00\x00", b"\x00\x01")  # CDR_BE, CDR_LE: what ROS 2 and rosbags use
_XCDR = {
    b"\x00\x02": " (PL_CDR_BE)",
    b"\x00\x03": " (PL_CDR_LE)",
    b"\x00\x06": " (XCDR2 CDR2_BE)",
    b"\x00\x07": " (XCDR2 CDR2_LE)",
    b"\x00\x08": " (XCDR2 D_CDR2_BE)",
    b"\x00\x09": " (XCDR2 D_CDR2_LE)",
    b"\x00\x0a": " (XCDR2 PL_CDR2_BE)",
    b"\x00\x0b": " (XCDR2 PL_CDR2_LE)",
}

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
    """Parse a recording's definition text into rosbags type trees (empty when unusable)."""
    return read_definition(msgtype, schema_encoding, text)[0]


def read_definition(msgtype: str, schema_encoding: str, text: str) -> tuple[dict[str, Any], str]:
    """Parse definition text: ``(types, why)``, ``why`` a one-line reason or "" when all parsed.

    ``schema_encoding`` is ``msg``/``ros1msg``/``ros2msg`` (concatenated ``MSG:``
    sections), ``ros2idl`` (see :func:`_read_idl`) or ``omgidl`` (one IDL text defining the
    type and all it nests, as Foxglove's SDK writes; ``pkg::Type`` names, :func:`type_key`).
    """
    if not text.strip():
        return {}, ""
    if schema_encoding in ("ros2idl", "omgidl"):
        return _read_idl(text)
    try:
        return dict(get_types_from_msg(text, normalize_msgtype(msgtype))), ""
    except (TypesysError, IndexError, ValueError) as err:
        return {}, _parse_reason(err, text)


def type_key(msgtype: str) -> str:
    """The typestore name of ``msgtype``: ``pkg/msg/Type`` for ROS names (``pkg/Type`` too),
    ``pkg/Type`` for OMG IDL's ``pkg::Type`` or ``pkg.Type`` (what rosbags' IDL parser names
    it; ROS names never hold ``::`` or ``.``)."""
    if _is_idl_name(msgtype):
        return msgtype.replace("::", "/").replace(".", "/")
    return normalize_msgtype(msgtype)


def _is_idl_name(msgtype: str) -> bool:
    return "/" not in msgtype and ("::" in msgtype or "." in msgtype)


def _read_idl(text: str) -> tuple[dict[str, Any], str]:
    """rosbag2's ``ros2idl``: ``====`` + ``IDL: pkg/msg/Type`` before each definition.

    Text before the first delimiter is parsed too (plain IDL, or a root definition
    written without one). Preprocessor lines (``#include``, ``#pragma``) are blanked:
    every included type has its own section. Sections that parse are kept when
    another fails; the reason names the failing section.
    """
    types: dict[str, Any] = {}
    reasons: list[str] = []
    chunks = _IDL_DELIMITER.split(text)
    lead = "text before the first IDL: line: " if len(chunks) > 1 else ""
    labels = [lead, *(f"IDL: {name.strip()}: " for name in chunks[1::2])]
    for label, body in zip(labels, chunks[::2], strict=True):
        source = "\n".join(
            "" if line.lstrip().startswith("#") else line for line in body.split("\n")
        )
        if not source.strip():
            continue
        try:
            types.update(get_types_from_idl(source))
        except (TypesysError, IndexError, ValueError) as err:
            reasons.append(label + _parse_reason(err, source))
    return types, "; ".join(reasons)


def _parse_reason(err: Exception, source: str) -> str:
    """rosbags' parse error on one line (it repeats the whole text over several lines)."""
    lines = str(err).splitlines()
    if len(lines) < 3 or not lines[0].startswith("Could not parse") or not lines[2].isdigit():
        return lines[0] if lines else type(err).__name__
    row = source.count("\n", 0, int(lines[2]))
    where = f"could not parse line {row + 1} {source.split(_NL)[row].strip()!r}"
    if lines[0] == "Could not parse:" and len(lines) > 4:  # the last line: what was expected
        return f"{where}, expected {lines[-1]}"
    return where


class TypeResolver:
    """Collects definitions, then builds decoders per (encoding, message type)."""

    def __init__(self, msg_dirs: Iterable[str | Path] = ()) -> None:
        self._user = load_msg_dirs(msg_dirs)
        self._recorded: dict[str, dict[str, Any]] = {enc: {} for enc in ROS_ENCODINGS}
        self._unparsed: dict[tuple[str, str], str] = {}
        self._stores: dict[str, Typestore] = {}

    def add(
        self, encoding: str, msgtype: str, schema_encoding: str, text: str, digest: str = ""
    ) -> None:
        """Remember a definition carried by the recording (first one of a name wins).

        ``digest`` is a ROS1 connection's md5sum: when it equals the stock type's, the
        definitions are the same and parsing the text is skipped.
        """
        recorded = self._recorded.get(encoding)
        if recorded is None or self._stores or type_key(msgtype) in recorded:
            return
        if digest and encoding == "ros1" and digest == _stock_md5(normalize_msgtype(msgtype)):
            return
        types, why = read_definition(msgtype, schema_encoding, text)
        name = type_key(msgtype)
        if types and not why and name not in types:
            shown = ", ".join(sorted(types)[:6]) + (", ..." if len(types) > 6 else "")
            why = f"it defines {shown} but not {name}"
        if why:
            self._unparsed.setdefault((encoding, name), f"{schema_encoding or 'msg'}: {why}")
        for name, tree in types.items():
            recorded.setdefault(name, tree)

    def parse_error(self, encoding: str, msgtype: str) -> str:
        """Why the recording's own definition of ``msgtype`` did not parse ("" if it did)."""
        return self._unparsed.get((encoding, type_key(msgtype)), "")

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
        return _complete(self._store(encoding), type_key(msgtype), set())

    def decoder(self, encoding: str, msgtype: str, topic: str) -> Decoder:
        """A function raw bytes -> rosbags message object (assumes ``has_definition``).

        Should the recording's own definition not fit its bytes (some recorders store
        placeholder definitions), the stock/``--msg-dir`` definition is tried and, if
        it fits, used for the rest of the topic.
        """
        name = type_key(msgtype)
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
            kind = bytes(raw[:2])
            if encoding == "cdr" and len(kind) == 2 and kind not in _PLAIN_CDR:
                raise RecordingError(
                    f"a message on {topic} is CDR with encapsulation 0x{kind.hex()}"
                    f"{_XCDR.get(kind, '')}, which is not supported (plain CDR, 0x0000 or "
                    "0x0001, as ROS 2 writes, is): record the topic as plain CDR (XCDR1)"
                ) from first
            raise RecordingError(
                f"a message on {topic} does not decode as {msgtype} ({first}); the "
                "recording is corrupt or its definition differs (check --msg-dir)"
            ) from first

        return decode


def missing_decoder(
    msgtype: str, topic: str, reason: str = "", *, parse_error: str = ""
) -> Decoder:
    """A decoder that explains why ``topic`` cannot be decoded.

    ``parse_error`` (from :meth:`TypeResolver.parse_error`) says the recording carries
    a definition that rosbags could not parse, rather than none at all.
    """
    pkg, _, name = normalize_msgtype(msgtype).partition("/msg/")
    hint = f"pass --msg-dir DIR holding {pkg}/msg/{name}.msg"
    if _is_idl_name(msgtype):  # an OMG IDL name: --msg-dir's .msg files cannot define it
        hint = "record the topic with an OMG IDL schema that defines it (--msg-dir reads .msg)"
    if reason:
        text = f"cannot decode topic {topic}{f' ({msgtype})' if msgtype else ''}: {reason}"
    elif parse_error:
        text = (
            f"cannot decode topic {topic}: the recording's definition of {msgtype} "
            f"could not be parsed ({parse_error}); {hint}"
        )
    else:
        text = (
            f"cannot decode topic {topic}: no definition of {msgtype} in the recording, the "
            f"stock ROS types or --msg-dir; {hint}"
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
