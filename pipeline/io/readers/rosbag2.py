"""ROS2 bag folders (metadata.yaml + sqlite3 or mcap storage, split over several files)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from rosbags.interfaces import ConnectionExtRosbag2, MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError

from pipeline.errors import BagFormatError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic
from pipeline.io.readers.types import IDL, KNOWN_ENCODINGS, MSG

if TYPE_CHECKING:
    from collections.abc import Collection, Generator
    from pathlib import Path

    from pipeline.io.readers.types import TypeRegistry

METADATA = "metadata.yaml"
STORAGE_SUFFIXES = (".db3", ".mcap")


def _format_error(path: Path, err: BaseException) -> BagFormatError:
    text = str(err)
    if "Serialization format" in text:
        return BagFormatError(
            f"{path}: unknown serialization format ({text}); only ros1 and cdr logs can be "
            "read; re-record the bag with the default (cdr) serialization"
        )
    return BagFormatError(
        f"{path}: cannot read the ROS2 bag ({text}); it may be truncated or its "
        f"{METADATA} may not match its files: re-copy the bag or run 'ros2 bag reindex'"
    )


class Rosbag2Reader(BagReader):
    """A ROS2 bag folder read through rosbags' rosbag2 reader."""

    format = BagFormat.ROS2

    def __init__(self, path: Path, types: TypeRegistry) -> None:
        super().__init__(path, types)
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as err:  # yaml, sqlite3, mcap and rosbags errors all mean "unreadable"
            raise _format_error(path, err) from err
        topics: dict[str, Topic] = {}
        for conn in self._reader.connections:
            enc = (
                conn.ext.serialization_format if isinstance(conn.ext, ConnectionExtRosbag2) else ""
            )
            if enc not in KNOWN_ENCODINGS:
                raise _format_error(path, ReaderError(f"Serialization format {enc!r}"))
            if conn.msgdef.format != MessageDefinitionFormat.NONE:
                fmt = IDL if conn.msgdef.format == MessageDefinitionFormat.IDL else MSG
                types.add(conn.msgtype, fmt, conn.msgdef.data)
            prev = topics.get(conn.topic)
            count = conn.msgcount + (prev.msgcount if prev else 0)
            topics[conn.topic] = Topic(conn.topic, conn.msgtype, count, enc)
        self._topics = topics

    @property
    def topics(self) -> dict[str, Topic]:
        return self._topics

    def content_files(self) -> list[Path]:
        if self.path.is_file():  # a lone .db3 storage file
            return [self.path]
        files = sorted(p for p in self.path.iterdir() if p.suffix in STORAGE_SUFFIXES)
        return [self.path / METADATA, *files]

    def messages(self, topics: Collection[str] | None = None) -> Generator[RawMessage, None, None]:
        try:
            yield from self._messages(topics)
        except Exception as err:  # sqlite3/mcap/rosbags errors on damaged storage
            raise _format_error(self.path, err) from err

    def _messages(self, topics: Collection[str] | None) -> Generator[RawMessage, None, None]:
        storages = getattr(self._reader.storage, "storages", None)
        if storages is None or self._reader.compression_mode == "message":
            conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
            if conns:
                for conn, stamp, data in self._reader.messages(connections=conns):
                    yield RawMessage(conn.topic, stamp, data)
            return
        # Match storage connections by topic alone: rosbags also compares QoS profiles,
        # which real bags (rosbag2's own test bags) record differently in metadata.yaml and
        # in storage, and then yields nothing. Split files are read in their recorded order.
        for storage in storages:
            conns = [c for c in storage.connections if topics is None or c.topic in topics]
            if conns:
                for conn, stamp, data in storage.messages(conns, None, None):
                    yield RawMessage(conn.topic, stamp, data)

    def close(self) -> None:
        self._reader.close()
