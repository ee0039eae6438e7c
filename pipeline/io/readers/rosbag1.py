"""ROS1 ``.bag`` files (uncompressed, bz2 or lz4 chunks, in any chunk order) via rosbags."""

from __future__ import annotations

from typing import TYPE_CHECKING

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag1 import Reader

from pipeline.errors import BagFormatError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic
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
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as err:  # a damaged index raises rosbags' ReaderError, struct, lz4
            # and bz2 errors, and bare AssertionErrors (found by bench/fuzz.py)
            raise _format_error(path, err) from err
        self._by_id = {c.id: c for c in self._reader.connections}
        topics: dict[str, Topic] = {}
        for conn in self._reader.connections:
            fmt = IDL if conn.msgdef.format == MessageDefinitionFormat.IDL else MSG
            types.add(conn.msgtype, fmt, conn.msgdef.data)
            prev = topics.get(conn.topic)
            count = conn.msgcount + (prev.msgcount if prev else 0)
            topics[conn.topic] = Topic(conn.topic, conn.msgtype, count, ROS1)
        self._topics = topics

    @property
    def topics(self) -> dict[str, Topic]:
        return self._topics

    def content_files(self) -> list[Path]:
        return [self.path]

    def messages(self, topics: Collection[str] | None = None) -> Generator[RawMessage, None, None]:
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        try:
            for conn, stamp, data in self._reader.messages(connections=conns):
                yield RawMessage(conn.topic, stamp, data)
        except Exception as err:  # corrupt chunks raise rosbags, bz2, lz4 and struct errors
            raise _format_error(self.path, err) from err

    def close(self) -> None:
        self._reader.close()
