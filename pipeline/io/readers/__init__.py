"""Bag readers, one per format, behind :class:`BagReader`; :func:`open_bag` picks one.

The format is detected once, from the bytes and the folder layout:

============================  ====================================================
input                         reader
============================  ====================================================
file starting ``#ROSBAG V2.0``  :class:`Rosbag1Reader` (ROS1 .bag)
file starting ``\\x89MCAP0\\r\\n``  :class:`McapFileReader` (standalone MCAP, any profile)
folder with ``metadata.yaml``   :class:`Rosbag2Reader` (ROS2 bag, sqlite3 or mcap storage)
folder with one .db3/.mcap      that file, read as above (a ROS2 storage file without metadata)
============================  ====================================================

Anything else (zero-byte file, other magic, empty folder) is a :class:`BagFormatError`.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import BagFormatError, InputNotFoundError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic, normalize_msgtype
from pipeline.io.readers.mcap_file import MAGIC as MCAP_MAGIC
from pipeline.io.readers.mcap_file import McapFileReader
from pipeline.io.readers.rosbag1 import Rosbag1Reader
from pipeline.io.readers.rosbag2 import METADATA, STORAGE_SUFFIXES, Rosbag2Reader
from pipeline.io.readers.types import TypeRegistry

ROSBAG1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

_READERS: dict[BagFormat, type[BagReader]] = {
    BagFormat.ROS1: Rosbag1Reader,
    BagFormat.ROS2: Rosbag2Reader,
    BagFormat.MCAP: McapFileReader,
}


def detect_format(path: Path) -> tuple[BagFormat, Path]:
    """Return the format of ``path`` and the path its reader opens.

    Raises:
        InputNotFoundError: ``path`` does not exist.
        BagFormatError: ``path`` is not a log this pipeline reads.
    """
    path = Path(path)
    if not path.exists():
        raise InputNotFoundError(f"{path}: no such file or folder; check the path of the bag")
    if path.is_dir():
        if (path / METADATA).is_file():
            return BagFormat.ROS2, path
        storage = sorted(p for p in path.iterdir() if p.suffix in STORAGE_SUFFIXES)
        if len(storage) == 1:
            return detect_format(storage[0])
        what = f"{len(storage)} .db3/.mcap files" if storage else "no .db3/.mcap files"
        raise BagFormatError(
            f"{path}: a folder without {METADATA} and with {what}; pass a ROS2 bag folder "
            "(with metadata.yaml) or the storage files one by one"
        )
    size = path.stat().st_size
    if size == 0:
        raise BagFormatError(f"{path}: the file is empty (0 bytes); re-copy or re-record the log")
    with path.open("rb") as fh:
        head = fh.read(max(len(ROSBAG1_MAGIC), len(MCAP_MAGIC), len(SQLITE_MAGIC)))
    if head.startswith(ROSBAG1_MAGIC):
        return BagFormat.ROS1, path
    if head.startswith(MCAP_MAGIC):
        return BagFormat.MCAP, path
    if head.startswith(SQLITE_MAGIC) and path.suffix == ".db3":
        return BagFormat.ROS2, path
    raise BagFormatError(
        f"{path}: not a bag (starts with {head[:16]!r}); expected a ROS1 .bag, a ROS2 bag "
        "folder or a standalone .mcap file"
    )


def open_bag(path: Path, msg_dir: Path | None = None) -> BagReader:
    """Open ``path`` with the reader of its format.

    Args:
        path: A ROS1 .bag, a ROS2 bag folder, or a standalone .mcap file.
        msg_dir: Extra ``.msg`` definitions for ROS2 logs that lack them.

    Raises:
        InputNotFoundError: ``path`` does not exist.
        BagFormatError: Not a readable log.
    """
    fmt, target = detect_format(path)
    types = TypeRegistry(msg_dir)
    return _READERS[fmt](target, types)


__all__ = [
    "BagFormat",
    "BagReader",
    "McapFileReader",
    "RawMessage",
    "Rosbag1Reader",
    "Rosbag2Reader",
    "Topic",
    "TypeRegistry",
    "detect_format",
    "normalize_msgtype",
    "open_bag",
]
