"""ROS1 ``.bag`` files (uncompressed, bz2 or lz4 chunks, in any chunk order) via rosbags.

A bag without a usable index (its recorder was killed, or the copy was cut short) is read
front to back instead (:mod:`.rosbag1_scan`): its readable prefix is extracted and the
loss is recorded in the reader's warnings (the manifest's ``warnings``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag1 import Reader

from pipeline.errors import BagFormatError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic, normalize_msgtype
from pipeline.io.readers.rosbag1_scan import Rosbag1Scan, ScanError
from pipeline.io.readers.types import IDL, MSG, ROS1

if TYPE_CHECKING:
    from collections.abc import Collection, Generator
    from pathlib import Path

    from pipeline.io.readers.types import TypeRegistry


def _format_error(path: Path, err: BaseException) -> BagFormatError:
    return BagFormatError(
        f"{path}: cannot read the ROS1 bag ({str(err) or type(err).__name__}); it may be truncated "
        "or unindexed: "
        "run 'rosbag reindex' on it, or re-copy the file"
    )


class Rosbag1Reader(BagReader):
    """A ROS1 bag. rosbags reads its index, so chunk order and compression do not matter."""

    format = BagFormat.ROS1

    def __init__(self, path: Path, types: TypeRegistry) -> None:
        super().__init__(path, types)
        self._scan: Rosbag1Scan | None = None
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as err:  # a damaged index raises rosbags' ReaderError, struct, lz4
            # and bz2 errors, and bare AssertionErrors (found by bench/fuzz.py)
            self._open_scan(err)
            return
        topics: dict[str, Topic] = {}
        for conn in self._reader.connections:
            fmt = IDL if conn.msgdef.format == MessageDefinitionFormat.IDL else MSG
            types.add(conn.msgtype, fmt, conn.msgdef.data)
            prev = topics.get(conn.topic)
            count = conn.msgcount + (prev.msgcount if prev else 0)
            topics[conn.topic] = Topic(conn.topic, conn.msgtype, count, ROS1)
        self._topics = topics

    def _open_scan(self, err: BaseException) -> None:
        """No usable index: read the bag front to back and keep its readable prefix."""
        try:
            scan = Rosbag1Scan(self.path)
        except (OSError, ScanError) as scan_err:
            raise _format_error(self.path, err) from scan_err
        res = scan.result
        if not any(res.counts.get(c, 0) for c in res.connections):
            raise _format_error(self.path, err) from err
        self._scan = scan
        topics: dict[str, Topic] = {}
        for cid, c in sorted(res.connections.items()):
            msgtype = normalize_msgtype(c.msgtype)
            self.types.add(msgtype, MSG, c.msgdef)
            prev = topics.get(c.topic)
            count = res.counts.get(cid, 0) + (prev.msgcount if prev else 0)
            topics[c.topic] = Topic(c.topic, msgtype, count, ROS1)
        self._topics = topics
        n = sum(res.counts.get(c, 0) for c in res.connections)
        self.warnings.append(
            f"the ROS1 bag's index is unreadable ({str(err) or type(err).__name__}): read "
            f"{res.chunks} chunks front to back"
            + (f", stopped at {res.stopped}" if res.stopped else "")
            + f"; the file is truncated or was not closed; extracted the readable prefix ({n} "
            "messages). 'rosbag reindex' repairs an unclosed bag"
        )

    @property
    def topics(self) -> dict[str, Topic]:
        return self._topics

    def content_files(self) -> list[Path]:
        return [self.path]

    def messages(self, topics: Collection[str] | None = None) -> Generator[RawMessage, None, None]:
        if self._scan is not None:
            conns = self._scan.result.connections
            wanted = {cid for cid, c in conns.items() if topics is None or c.topic in topics}
            for cid, stamp, data in self._scan.messages(wanted):
                yield RawMessage(conns[cid].topic, stamp, data)
            return
        chosen = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not chosen:
            return
        n = 0
        try:
            for conn, stamp, data in self._reader.messages(connections=chosen):
                yield RawMessage(conn.topic, stamp, data)
                n += 1
        except Exception as err:  # corrupt chunks raise rosbags, bz2, lz4 and struct errors
            if n == 0:
                raise _format_error(self.path, err) from err
            note = (
                f"the ROS1 bag's messages stop early ({str(err) or type(err).__name__}): a "
                "chunk is corrupt; extracted the messages before it, in time order"
            )
            if note not in self.warnings:  # the bag may be streamed more than once
                self.warnings.append(note)

    def close(self) -> None:
        if self._scan is None:
            self._reader.close()
