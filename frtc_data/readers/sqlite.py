"""rosbag2 sqlite3 storage files (``.db3``), with or without ``metadata.yaml``.

Topics, types and (in newer bags) definitions come from the file's own tables. To
stream in log-time order without sorting blobs, a first query reads only
``(id, timestamp, topic_id)``; if the rows are already in time order (the usual case)
the payloads stream in row order, otherwise they are fetched one by one in sorted
order. A file cut short is detected from its page count; with ``salvage=True`` the
rows that still read are used.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from urllib.request import pathname2url

import numpy as np

from frtc_data.errors import RecordingError, TruncatedRecordingError
from frtc_data.readers.base import SalvageInfo
from frtc_data.readers.merge import FILE_ORDER_SHIFT, Channel, Entry

MAGIC = b"SQLite format 3\x00"


def _declared_size(path: Path) -> int | None:
    """Bytes the sqlite header says the file holds (None when the header cannot tell)."""
    with path.open("rb") as f:
        head = f.read(100)
    if len(head) < 100 or not head.startswith(MAGIC):
        return None
    (page_size,) = struct.unpack_from(">H", head, 16)
    page_size = 65536 if page_size == 1 else page_size
    change, pages, valid_for = (struct.unpack_from(">I", head, off)[0] for off in (24, 28, 92))
    if pages == 0 or change != valid_for:
        return None
    return int(page_size) * int(pages)


def pending_wal(path: Path) -> Path | None:
    """``path``'s write-ahead log when it holds data (a recorder in WAL mode, such as
    rosbag2's ``resilient`` preset, that stopped before checkpointing), else None."""
    wal = path.with_name(path.name + "-wal")
    return wal if wal.is_file() and wal.stat().st_size > 0 else None


class Sqlite3File:
    """One ``.db3`` file as a source of :mod:`frtc_data.readers.merge`."""

    def __init__(
        self,
        path: Path,
        *,
        salvage: bool = False,
        file_index: int = 0,
        decompress: Callable[[bytes | memoryview], bytes | memoryview] | None = None,
    ) -> None:
        self.path = path
        self._order = file_index << FILE_ORDER_SHIFT
        self._decompress = decompress
        self._salvage_mode = salvage
        self.salvage = SalvageInfo()
        self._rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        declared, size = _declared_size(path), path.stat().st_size
        self._cut = declared is not None and size < declared
        if self._cut and not salvage:
            raise TruncatedRecordingError(
                f"{path} is cut off ({size} of {declared} bytes); pass --salvage to read "
                "the rows that are still intact"
            )
        self._scratch: Path | None = None
        wal = pending_wal(path)
        target = path
        if (self._cut and declared is not None) or wal is not None:
            target = self._scratch_copy(declared if self._cut else None, wal)
        # immutable: no lock or -shm file beside the user's bag (a WAL is read from the copy)
        flags = "mode=ro" if wal is not None else "mode=ro&immutable=1"
        uri = f"file:{pathname2url(str(target.resolve()))}?{flags}"
        self._db = sqlite3.connect(uri, uri=True, check_same_thread=False)
        try:
            self.channels, self._by_id = self._read_topics()
            self._range = self._read_counts()
        except sqlite3.DatabaseError as err:
            self.close()
            if self._cut:
                raise RecordingError(
                    f"{path} is cut off before its topic table ends; nothing can be salvaged"
                ) from err
            raise RecordingError(f"{path} is not a readable rosbag2 sqlite3 file ({err})") from err
        except BaseException:
            self.close()
            raise
        journal = path.with_name(path.name + "-journal")
        if not self.channels and journal.is_file() and journal.stat().st_size > 0:
            self.close()
            raise RecordingError(
                f"{path} holds no topics, and its rollback journal {journal.name} is beside it: "
                "the recorder stopped before it committed anything (it was killed while "
                "writing), so none of its messages were saved; record it again"
            )

    def _scratch_copy(self, declared: int | None, wal: Path | None) -> Path:
        """A temporary copy of the file (and of its write-ahead log, ``wal``).

        ``declared`` (salvage): zero-pad the copy to the size its header declares; sqlite
        refuses a file shorter than its page count, padded the intact pages read and the
        missing ones fail only when a query reaches them. A WAL holds the rows a recorder
        committed but never checkpointed into the file; sqlite reads them from the copied
        log (an immutable open of the original would skip them).
        """
        self._scratch = Path(tempfile.mkdtemp(prefix="frtc-sqlite-"))
        target = self._scratch / self.path.name
        with self.path.open("rb") as src, target.open("wb") as dst:
            shutil.copyfileobj(src, dst)
            if declared is not None:
                dst.truncate(declared)
        if wal is not None:
            shutil.copyfile(wal, self._scratch / wal.name)
        return target

    def _read_topics(self) -> tuple[list[Channel], dict[int, Channel]]:
        tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master")}
        if not {"topics", "messages"} <= tables:
            raise RecordingError(f"{self.path} is an sqlite file but not a rosbag2 bag")
        definitions: dict[str, tuple[str, str]] = {}
        if "message_definitions" in tables:
            query = (
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            )
            for msgtype, encoding, text in self._db.execute(query):
                definitions.setdefault(msgtype, (encoding, text))
        by_id: dict[int, Channel] = {}
        for tid, name, msgtype, fmt in self._db.execute(
            "SELECT id, name, type, serialization_format FROM topics ORDER BY id"
        ):
            schema_encoding, text = definitions.get(msgtype, ("", ""))
            by_id[int(tid)] = Channel(
                topic=name,
                msgtype=msgtype,
                encoding=fmt or "cdr",
                schema_encoding=schema_encoding if schema_encoding != "unknown" else "",
                schema=text.encode(),
            )
        return list(by_id.values()), by_id

    def _read_counts(self) -> tuple[int, int] | None:
        if self._salvage_mode:
            return self._scan_rows()
        query = (
            "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) "
            "FROM messages GROUP BY topic_id"
        )
        starts, ends = [], []
        for tid, count, start, end in self._db.execute(query):
            if tid in self._by_id:
                self._by_id[tid].count = int(count)
                starts.append(int(start))
                ends.append(int(end))
        return (min(starts), max(ends)) if starts else None

    def _scan_rows(self) -> tuple[int, int] | None:
        """Salvage: read (id, timestamp, topic) until the first unreadable page."""
        ids: list[int] = []
        stamps: list[int] = []
        topics: list[int] = []
        problem = ""
        try:
            for rid, stamp, tid in self._db.execute(
                "SELECT id, timestamp, topic_id FROM messages ORDER BY id"
            ):
                if rid is None or stamp is None or tid is None:
                    problem = f"rows after id {ids[-1] if ids else 0} are zeroed"
                    break
                ids.append(rid)
                stamps.append(stamp)
                topics.append(tid)
        except sqlite3.DatabaseError as err:
            problem = f"rows after id {ids[-1] if ids else 0} are unreadable ({err})"
        self._rows = (np.array(ids, np.int64), np.array(stamps, np.int64), np.array(topics))
        for tid, channel in self._by_id.items():
            channel.count = int(np.count_nonzero(self._rows[2] == tid))
        if self._cut or problem:
            self.salvage = SalvageInfo(
                damaged=True,
                detail=f"{self.path.name}: {problem or 'the file is cut off'}; "
                f"recovered {len(ids)} messages",
                messages_recovered=len(ids),
                last_good_log_time_ns=max(stamps) if stamps else None,
            )
        return (min(stamps), max(stamps)) if stamps else None

    def start_ns(self) -> int | None:
        """Log time of the first message."""
        return self._range[0] if self._range else None

    def end_ns(self) -> int | None:
        """Log time of the last message."""
        return self._range[1] if self._range else None

    def entries(self, keys: frozenset[int]) -> Iterator[Entry]:
        """Entries of channel ``keys`` in log-time order (ties in row order)."""
        key_of = {tid: ch.key for tid, ch in self._by_id.items() if ch.key in keys}
        if not key_of:
            return
        try:
            if self._rows is None and self._time_index_sorts(len(key_of)):
                yield from self._stream(key_of, None, "timestamp, id")
                return
            ids, stamps, tids = self._index(list(key_of))
            if len(ids) == 0:
                return
            if bool(np.all(np.diff(stamps) >= 0)):
                yield from self._stream(key_of, int(ids[-1]), "id")
            else:
                yield from self._fetch(key_of, ids, stamps, tids)
        except sqlite3.DatabaseError as err:
            if not self._salvage_mode:
                raise RecordingError(f"{self.path} is corrupt ({err})") from err
            self.salvage.damaged = True
            self.salvage.detail += f"; reading stopped early ({err})"

    def _index(self, tids: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._rows is not None:
            ids, stamps, topics = self._rows
            mask = np.isin(topics, tids)
            return ids[mask], stamps[mask], topics[mask]
        marks = ",".join("?" * len(tids))
        query = (
            f"SELECT id, timestamp, topic_id FROM messages WHERE topic_id IN ({marks}) ORDER BY id"
        )
        try:
            rows = np.array(self._db.execute(query, tids).fetchall(), dtype=np.int64).reshape(-1, 3)
        except sqlite3.DatabaseError as err:
            raise RecordingError(f"{self.path} is corrupt ({err})") from err
        return rows[:, 0], rows[:, 1], rows[:, 2]

    def _time_index_sorts(self, topics: int) -> bool:
        """Whether sqlite orders by (timestamp, id) through an index, without sorting blobs."""
        query = self._stream_query(topics, None, "timestamp, id")
        plan = self._db.execute(f"EXPLAIN QUERY PLAN {query}", [0] * topics).fetchall()
        details = " ".join(str(row[-1]) for row in plan)
        return "USING INDEX" in details and "TEMP B-TREE" not in details

    @staticmethod
    def _stream_query(topics: int, last_id: int | None, order: str) -> str:
        marks = ",".join("?" * topics)
        upto = " AND id <= ?" if last_id is not None else ""
        return (
            "SELECT id, timestamp, topic_id, data FROM messages "
            f"WHERE topic_id IN ({marks}){upto} ORDER BY {order}"
        )

    def _stream(self, key_of: dict[int, int], last_id: int | None, sort: str) -> Iterator[Entry]:
        """Rows sorted by ``sort`` (``id`` when already time-sorted, or ``timestamp, id``)."""
        params = [*key_of] if last_id is None else [*key_of, last_id]
        cursor = self._db.execute(self._stream_query(len(key_of), last_id, sort), params)
        order, unpack = self._order, self._decompress
        for rid, stamp, tid, data in cursor:  # row by row: payloads may be megabytes
            yield stamp, order, rid, key_of[tid], unpack(data) if unpack else data

    def _fetch(
        self, key_of: dict[int, int], ids: np.ndarray, stamps: np.ndarray, tids: np.ndarray
    ) -> Iterator[Entry]:
        order, unpack = self._order, self._decompress
        for i in np.lexsort((ids, stamps)):
            row = self._db.execute("SELECT data FROM messages WHERE id = ?", (int(ids[i]),))
            (data,) = row.fetchone()
            yield (
                int(stamps[i]),
                order,
                int(ids[i]),
                key_of[int(tids[i])],
                (unpack(data) if unpack else data),
            )

    def close(self) -> None:
        """Close the database (and drop a salvage copy)."""
        self._db.close()
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None
