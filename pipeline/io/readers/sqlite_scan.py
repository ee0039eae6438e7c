"""The readable rows of a damaged ROS2 sqlite3 storage file (``.db3``).

rosbags, and sqlite itself by default, refuse a ``.db3`` whose header promises more pages
than the file holds (a copy cut short, a recorder killed mid-write): "database disk image
is malformed". With ``PRAGMA writable_schema`` on a read-only, immutable connection sqlite
opens it anyway, and a scan of ``messages`` in row order yields every row up to the first
page it cannot read.

sqlite reads a page past the end of the file as zeros. A zeroed table page gives rows
whose fields are empty (seen in the tests' cut bags), so the scan stops at the first such
row. A cut inside a message's chain of overflow pages could, in principle, give a row
whole in length with a zeroed tail and no error; the tests' cut bags have not shown it,
but in a file shorter than its header says the last row read is dropped anyway, as a
guard: rows are appended in order, and only the one that straddles the cut can hold
pages past it.
"""

from __future__ import annotations

import sqlite3
import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Generator
    from pathlib import Path

#: rosbag2's ``message_definitions.encoding`` values, by the registry's names
ENCODINGS = {"ros2msg": "msg", "ros2idl": "idl"}


class SqliteScanError(Exception):
    """The file's schema or topics cannot be read: nothing of it is usable."""


@dataclass
class DbTopic:
    """One row of a storage file's ``topics`` table."""

    name: str
    msgtype: str
    encoding: str


@dataclass
class SqliteScan:
    """One ``.db3`` file, opened for its readable rows.

    Attributes:
        path: the file.
        topics: ``topics.id`` -> its topic.
        definitions: ``(msgtype, "msg" | "idl", text)`` from ``message_definitions``.
        truncated: the file is shorter than its header's page count.
        rows: readable message rows (set by :meth:`count`).
        counts: readable messages per topic name (set by :meth:`count`).
        error: why the scan stopped early, if it did (set by :meth:`count`).
    """

    path: Path
    topics: dict[int, DbTopic] = field(default_factory=dict)
    definitions: list[tuple[str, str, str]] = field(default_factory=list)
    truncated: bool = False
    rows: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    error: str | None = None

    @classmethod
    def open(cls, path: Path) -> SqliteScan:
        """Read the file's topics and definitions; :class:`SqliteScanError` if they're lost."""
        scan = cls(path, truncated=_short_of_header(path))
        try:
            con = scan._connect()
            try:
                for tid, name, msgtype, fmt in con.execute(
                    "SELECT id, name, type, serialization_format FROM topics"
                ):
                    scan.topics[int(tid)] = DbTopic(str(name), str(msgtype), str(fmt))
                scan.definitions = _definitions(con)
            finally:
                con.close()
        except sqlite3.Error as err:
            raise SqliteScanError(str(err) or type(err).__name__) from err
        return scan

    def _connect(self) -> sqlite3.Connection:
        uri = f"{self.path.resolve().as_uri()}?mode=ro&immutable=1"
        con = sqlite3.connect(uri, uri=True)
        con.execute("PRAGMA writable_schema = ON")  # open a file shorter than its header
        return con

    def count(self) -> None:
        """Scan the file once: how many rows are readable, per topic, and where it stops."""
        counts: dict[str, int] = {}
        n = 0
        last: str | None = None
        for _tid, name, _stamp, _data in self._rows():
            if last is not None:
                counts[last] = counts.get(last, 0) + 1
                n += 1
            last = name
        if last is not None and not self.truncated:
            counts[last] = counts.get(last, 0) + 1
            n += 1
        self.rows, self.counts = n, counts

    def messages(self, topics: set[str] | None) -> Generator[tuple[str, int, bytes], None, None]:
        """``(topic, stamp_ns, data)`` of the first :attr:`rows` readable rows, in row order."""
        for i, (_tid, name, stamp, data) in enumerate(self._rows()):
            if i >= self.rows:
                return
            if topics is None or name in topics:
                yield name, stamp, data

    def _rows(self) -> Generator[tuple[int, str, int, bytes], None, None]:
        try:
            con = self._connect()
        except sqlite3.Error as err:
            self.error = str(err) or type(err).__name__
            return
        try:
            cur = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
            while True:
                try:
                    row = cur.fetchone()
                except sqlite3.Error as err:  # the first page it cannot read
                    self.error = str(err) or type(err).__name__
                    return
                if row is None:
                    return
                tid, stamp, data = row
                if not (
                    isinstance(tid, int) and isinstance(stamp, int) and isinstance(data, bytes)
                ):
                    # a page past the end reads as zeros: its cells come back empty
                    self.error = "a row with empty fields (a page missing from the file)"
                    return
                topic = self.topics.get(tid)
                if topic is None:
                    continue  # a message of no recorded topic cannot be typed
                yield tid, topic.name, stamp, data
        except sqlite3.Error as err:
            self.error = str(err) or type(err).__name__
        finally:
            con.close()


def _definitions(con: sqlite3.Connection) -> list[tuple[str, str, str]]:
    """``message_definitions`` rows (rosbag2 storage schema 4 and later; none before)."""
    try:
        rows = con.execute(
            "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
        ).fetchall()
    except sqlite3.OperationalError:  # no such table: an older bag
        return []
    return [(str(t), ENCODINGS[str(e)], str(d)) for t, e, d in rows if str(e) in ENCODINGS and d]


def _short_of_header(path: Path) -> bool:
    """Whether the file holds fewer bytes than its header's page size × page count."""
    with path.open("rb") as f:
        head = f.read(100)
    if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
        return True
    page = struct.unpack(">H", head[16:18])[0]
    page = 65536 if page == 1 else page
    pages = struct.unpack(">I", head[28:32])[0]
    return bool(path.stat().st_size < page * pages)
