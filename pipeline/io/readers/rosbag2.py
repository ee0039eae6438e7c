"""ROS2 bag folders (metadata.yaml + sqlite3 or mcap storage, split over several files)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from rosbags.interfaces import ConnectionExtRosbag2, MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError

from pipeline.errors import BagFormatError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic
from pipeline.io.readers.mcap_file import McapFileReader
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
    if "malformed" in text:
        return BagFormatError(
            f"{path}: cannot read the ROS2 bag ({text}): its sqlite3 storage is truncated or "
            "corrupt, and sqlite cannot read a damaged file; recover the readable rows with "
            "'sqlite3 BAG.db3 .recover | sqlite3 RECOVERED.db3', or re-copy the bag"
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
        self._mcaps: list[McapFileReader] = []
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as err:  # yaml, sqlite3, mcap and rosbags errors all mean "unreadable"
            self._open_mcaps(err)
            return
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

    def _open_mcaps(self, err: BaseException) -> None:
        """rosbags cannot open the bag: mcap storage files are streamed one by one instead,
        each yielding its readable prefix (a file cut short has no summary or end magic,
        which rosbags needs). sqlite3 storage has no such fallback."""
        files = (
            sorted(p for p in self.path.iterdir() if p.suffix == ".mcap")
            if self.path.is_dir()
            else []
        )
        if not files:
            raise _format_error(self.path, err) from err
        try:
            self._mcaps = [McapFileReader(f, self.types) for f in files]
        except BagFormatError as mcap_err:
            raise _format_error(self.path, err) from mcap_err
        topics: dict[str, Topic] = {}
        for m in self._mcaps:
            for name, t in m.topics.items():
                if t.encoding not in KNOWN_ENCODINGS:
                    raise _format_error(
                        self.path, ReaderError(f"Serialization format {t.encoding!r}")
                    )
                prev = topics.get(name)
                topics[name] = Topic(
                    name, t.msgtype, t.msgcount + (prev.msgcount if prev else 0), t.encoding
                )
        if not any(t.msgcount for t in topics.values()):
            raise _format_error(self.path, err) from err
        self._topics = topics
        self.warnings.append(
            f"rosbags cannot open the ROS2 bag ({str(err) or type(err).__name__}): its "
            f"{len(files)} mcap storage file(s) were streamed one by one instead"
        )

    @property
    def topics(self) -> dict[str, Topic]:
        return self._topics

    def content_files(self) -> list[Path]:
        if self.path.is_file():  # a lone .db3 storage file
            return [self.path]
        files = sorted(p for p in self.path.iterdir() if p.suffix in STORAGE_SUFFIXES)
        return [self.path / METADATA, *files]

    def messages(self, topics: Collection[str] | None = None) -> Generator[RawMessage, None, None]:
        if self._mcaps:
            for m in self._mcaps:
                yield from m.messages(topics)
                self.warnings.extend(w for w in m.warnings if w not in self.warnings)
            return
        n = 0
        try:
            for msg in self._messages(topics):
                yield msg
                n += 1
        except Exception as err:  # sqlite3/mcap/rosbags errors on damaged storage
            if n:
                raise _format_error(self.path, err) from err
            # rosbags reads an mcap file's summary first, and a cut file has none
            self._open_mcaps(err)
            yield from self.messages(topics)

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
        if not self._mcaps:
            self._reader.close()
