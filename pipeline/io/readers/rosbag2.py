"""ROS2 bag folders (metadata.yaml + sqlite3 or mcap storage, split over several files).

A bag that rosbags cannot open (a storage file cut short, a recorder killed) is read file
by file instead: mcap storage streamed record by record (:mod:`.mcap_file`), sqlite3
storage row by row (:mod:`.sqlite_scan`). Either way the readable prefix is extracted and
the loss is recorded in the reader's warnings (the manifest's ``warnings``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from rosbags.interfaces import ConnectionExtRosbag2, MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError

from pipeline.errors import BagFormatError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic
from pipeline.io.readers.mcap_file import McapFileReader
from pipeline.io.readers.sqlite_scan import SqliteScan, SqliteScanError
from pipeline.io.readers.types import IDL, KNOWN_ENCODINGS, MSG

if TYPE_CHECKING:
    from collections.abc import Collection, Generator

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
        self._sqlites: list[SqliteScan] = []
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as err:  # yaml, sqlite3, mcap and rosbags errors all mean "unreadable"
            self._open_files(err)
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

    def _open_files(self, err: BaseException) -> None:
        """rosbags cannot read the bag: read its storage files one by one instead."""
        if self._storage_files(".db3"):
            self._open_sqlites(err)
        else:
            self._open_mcaps(err)

    def _storage_files(self, suffix: str) -> list[Path]:
        """The storage files in recording order (:func:`_recording_order`)."""
        if self.path.is_file():
            return [self.path] if self.path.suffix == suffix else []
        return _recording_order(self.path, [p for p in self.path.iterdir() if p.suffix == suffix])

    def _open_sqlites(self, err: BaseException) -> None:
        """Each sqlite3 storage file's readable rows (:mod:`.sqlite_scan`), in file order."""
        if _compressed(self.path):  # message- or file-compressed rows are not read here
            raise _format_error(self.path, err) from err
        lost: list[str] = []
        for f in self._storage_files(".db3"):
            try:
                scan = SqliteScan.open(f)
            except SqliteScanError as scan_err:
                lost.append(f"{f.name} ({scan_err})")
                continue
            scan.count()
            self._sqlites.append(scan)
        if not any(s.rows for s in self._sqlites):
            raise _format_error(self.path, err) from err
        topics: dict[str, Topic] = {}
        for scan in self._sqlites:
            for msgtype, fmt, text in scan.definitions:
                self.types.add(msgtype, IDL if fmt == "idl" else MSG, text)
            for t in scan.topics.values():
                if t.encoding not in KNOWN_ENCODINGS:
                    raise _format_error(
                        self.path, ReaderError(f"Serialization format {t.encoding!r}")
                    )
                prev = topics.get(t.name)
                count = scan.counts.get(t.name, 0) + (prev.msgcount if prev else 0)
                topics[t.name] = Topic(t.name, t.msgtype, count, t.encoding)
        self._topics = topics
        damaged = [
            f"{s.path.name}: {s.rows} messages readable"
            + (f", then '{s.error}'" if s.error else "")
            + (" (the file is shorter than its header says)" if s.truncated else "")
            for s in self._sqlites
            if s.truncated or s.error
        ]
        note = (
            f"rosbags cannot open the ROS2 bag ({str(err) or type(err).__name__}): its sqlite3 "
            "storage was read row by row"
        )
        damaged += [f"{x} unreadable" for x in lost]
        if damaged:
            note += f"; {'; '.join(damaged)}; the storage is truncated or corrupt; extracted the "
            note += "readable prefix"
        self.warnings.append(note)

    def _open_mcaps(self, err: BaseException) -> None:
        """rosbags cannot open the bag: mcap storage files are streamed one by one instead,
        each yielding its readable prefix (a file cut short has no summary or end magic,
        which rosbags needs). sqlite3 storage has no such fallback."""
        files = (
            _recording_order(self.path, [p for p in self.path.iterdir() if p.suffix == ".mcap"])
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
        if self._sqlites:
            wanted = None if topics is None else set(topics)
            for scan in self._sqlites:
                for name, stamp, data in scan.messages(wanted):
                    yield RawMessage(name, stamp, data)
            return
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
            self._open_files(err)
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
        if not self._mcaps and not self._sqlites:
            self._reader.close()


def _bag_info(folder: Path) -> dict[str, Any]:
    """metadata.yaml's ``rosbag2_bagfile_information``; empty where it is missing or damaged."""
    try:
        info = yaml.safe_load((folder / METADATA).read_text())["rosbag2_bagfile_information"]
    except Exception:  # no, or a damaged, metadata.yaml
        return {}
    return info if isinstance(info, dict) else {}


def _recording_order(folder: Path, files: list[Path]) -> list[Path]:
    """``files`` in metadata.yaml's ``relative_file_paths`` order where it is readable,
    else (and after the listed ones) by name with numbers compared as numbers, so that
    ``bag_2`` comes before ``bag_10``."""
    listed = [Path(str(f)).name for f in _bag_info(folder).get("relative_file_paths") or []]

    def key(p: Path) -> tuple[int, tuple[str | int, ...]]:
        if p.name in listed:
            return listed.index(p.name), ()
        return len(listed), tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name))

    return sorted(files, key=key)


def _compressed(path: Path) -> bool:
    """Whether metadata.yaml says the storage is compressed (unreadable: assume not, and
    the rows say what they hold)."""
    info = _bag_info(path)
    return bool(info.get("compression_format")) and bool(info.get("compression_mode"))
