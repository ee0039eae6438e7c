"""A ROS1 bag read front to back, record by record: the readable prefix of a damaged bag.

rosbags reads a ROS1 bag through its index, which is written last, when the recorder
closes the file. A bag whose recorder was killed, or whose copy was cut short, has no
usable index, and a corrupt chunk stops rosbags' message stream. This module walks the
records from the start instead (ROS bag format 2.0: a header of ``name=value`` fields
and a data block per record; chunks hold connection and message records, compressed
with none, bz2 or lz4), and stops at the first record that does not parse, keeping
everything before it. A chunk cut in the middle gives the records that decompress
completely.

Messages come in file order (chunk after chunk), which is how the recorder wrote them.
"""

from __future__ import annotations

import bz2
import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, BinaryIO

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

MAGIC = b"#ROSBAG V2.0\n"
OP_MSGDATA, OP_BAGHEADER, OP_CHUNK, OP_CONNECTION = 2, 3, 5, 7
# a record header or data block longer than this is a corrupt length field, not data
_MAX_BLOCK = 1 << 30


class ScanError(Exception):
    """A record that does not parse: where the readable prefix ends."""


@dataclass(frozen=True)
class ScanConnection:
    """A connection record: the topic and its message type and definition."""

    conn: int
    topic: str
    msgtype: str
    msgdef: str


@dataclass
class ScanResult:
    """What one pass found: connections, messages per connection, and where it stopped."""

    connections: dict[int, ScanConnection] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    chunks: int = 0
    stopped: str | None = None  # why the pass ended before the end of the file


def _fields(blob: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(blob):
        if pos + 4 > len(blob):
            raise ScanError("a header field length is cut off")
        (size,) = struct.unpack_from("<I", blob, pos)
        pos += 4
        if pos + size > len(blob):
            raise ScanError("a header field runs past its header")
        name, sep, value = blob[pos : pos + size].partition(b"=")
        if not sep:
            raise ScanError("a header field has no '='")
        out[name.decode("latin-1")] = value
        pos += size
    return out


def _block(buf: memoryview, pos: int) -> tuple[bytes, int]:
    """The length-prefixed block of a decompressed chunk at ``pos``, and the next position."""
    if pos + 4 > len(buf):
        raise ScanError("a block length is cut off")
    (size,) = struct.unpack_from("<I", buf, pos)
    if size > _MAX_BLOCK or pos + 4 + size > len(buf):
        raise ScanError("a block is cut off")
    return bytes(buf[pos + 4 : pos + 4 + size]), pos + 4 + size


def _file_block(src: BinaryIO, partial: bool) -> tuple[bytes, bool]:
    """The next length-prefixed block of a file, and whether it is whole; with
    ``partial`` a block cut off by the end of the file comes back as far as it goes."""
    head = src.read(4)
    if len(head) < 4:
        raise ScanError("a block length is cut off")
    (size,) = struct.unpack("<I", head)
    if size > _MAX_BLOCK:
        raise ScanError(f"a block claims {size} bytes")
    data = src.read(size)
    if len(data) < size and not partial:
        raise ScanError(f"a block is cut off after {len(data)} of {size} bytes")
    return data, len(data) == size


def _op(h: dict[str, bytes]) -> int:
    op = h.get("op")
    if op is None or len(op) != 1:
        raise ScanError("a record has no op field")
    return op[0]


def _u32(h: dict[str, bytes], name: str) -> int:
    v = h.get(name)
    if v is None or len(v) != 4:
        raise ScanError(f"a record lacks its {name} field")
    return int(struct.unpack("<I", v)[0])


def _time_ns(h: dict[str, bytes]) -> int:
    v = h.get("time")
    if v is None or len(v) != 8:
        raise ScanError("a message record lacks its time field")
    sec, nsec = struct.unpack("<II", v)
    return int(sec) * 1_000_000_000 + int(nsec)


def _connection(h: dict[str, bytes], data: bytes) -> ScanConnection:
    info = _fields(data)
    topic = h.get("topic", b"").decode("utf-8", "replace")
    msgtype = info.get("type", b"").decode("utf-8", "replace")
    if not topic or not msgtype:
        raise ScanError("a connection record lacks its topic or type")
    # the topic as rosbags normalizes it (repeated slashes collapsed, a leading one kept)
    name = "/" * topic.startswith("/") + "/".join(x for x in topic.split("/") if x)
    return ScanConnection(
        _u32(h, "conn"),
        name,
        msgtype,
        info.get("message_definition", b"").decode("utf-8", "replace"),
    )


def _decompress(compression: bytes, data: bytes) -> tuple[bytes, bool]:
    """The chunk's records, and whether all of them came out (False: a cut chunk)."""
    if compression == b"none":
        return data, True
    if compression == b"bz2":
        d = bz2.BZ2Decompressor()
        try:
            out = d.decompress(data)
        except (OSError, ValueError, EOFError):
            return b"", False
        return out, d.eof
    if compression == b"lz4":
        import lz4.frame

        lz = lz4.frame.LZ4FrameDecompressor()
        try:
            out = lz.decompress(data)
        except RuntimeError:
            return b"", False
        return out, lz.eof
    raise ScanError(f"a chunk has unknown compression {compression!r}")


class Rosbag1Scan:
    """Front-to-back passes over one ROS1 bag (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with path.open("rb") as fh:
            if fh.read(len(MAGIC)) != MAGIC:
                raise ScanError("the file does not start with '#ROSBAG V2.0'")
        self.result = ScanResult()
        for _ in self._records(self.result, None):
            pass

    def messages(self, conns: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        """``(conn, time_ns, data)`` of the readable prefix, in file order."""
        return self._records(ScanResult(), conns)

    def _records(
        self, result: ScanResult, conns: set[int] | None
    ) -> Iterator[tuple[int, int, bytes]]:
        with self.path.open("rb") as fh:
            fh.seek(len(MAGIC))
            while True:
                at = fh.tell()
                if not fh.read(1):
                    return  # the end of the file, between records
                fh.seek(at)
                try:
                    header, _ = _file_block(fh, partial=False)
                    h = _fields(header)
                    op = _op(h)
                    # a chunk cut short still holds the records before the cut
                    data, complete = _file_block(fh, partial=op == OP_CHUNK)
                    records: list[tuple[dict[str, bytes], bytes]] = []
                    if op == OP_CHUNK:
                        body, whole = _decompress(h.get("compression", b""), data)
                        complete = complete and whole
                        records = list(_inner(memoryview(body)))
                    elif op in (OP_CONNECTION, OP_MSGDATA):
                        records = [(h, data)]
                except ScanError as err:
                    result.stopped = f"byte {at}: {err}"
                    return
                if op == OP_CHUNK:
                    result.chunks += 1
                for rh, rdata in records:
                    try:
                        rop = _op(rh)
                        if rop == OP_CONNECTION:
                            c = _connection(rh, rdata)
                            result.connections.setdefault(c.conn, c)
                        elif rop == OP_MSGDATA:
                            conn, stamp = _u32(rh, "conn"), _time_ns(rh)
                            result.counts[conn] = result.counts.get(conn, 0) + 1
                            if conns is None or conn in conns:
                                yield conn, stamp, rdata
                    except ScanError as err:
                        result.stopped = f"byte {at} (in a chunk): {err}"
                        return
                if not complete:
                    result.stopped = f"byte {at}: a chunk is cut off or corrupt"
                    return


def _inner(buf: memoryview) -> Iterator[tuple[dict[str, bytes], bytes]]:
    """The complete records of a (possibly cut) decompressed chunk."""
    pos = 0
    while pos < len(buf):
        try:
            header, pos2 = _block(buf, pos)
            data, pos3 = _block(buf, pos2)
            h = _fields(header)
        except ScanError:
            return  # a record cut at the end of a partial chunk
        yield h, data
        pos = pos3
