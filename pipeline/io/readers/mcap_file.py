"""Standalone ``.mcap`` files, ros1 or ros2 profile, read with mcap's streaming reader.

rosbags' AnyReader refuses ros1-profile MCAP and mcap's indexed reader fails on
chunk-indexed files whose summary omits repeated channels, so messages are
always streamed in file order. Topics and counts come from the summary section
when it is complete, else from one streaming pass. A file cut short (or damaged
in the middle) yields its readable prefix and records a warning. A cut that falls
inside a chunk keeps the chunk's whole records before it: the chunk's bytes that are
there are decompressed as a stream (none, zstd or lz4) and read record by record. A
chunk that is whole but does not decompress or check is corrupt, and yields nothing.
"""

from __future__ import annotations

import contextlib
import io
import struct
from typing import TYPE_CHECKING, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader

from pipeline.errors import BagFormatError
from pipeline.io.readers.base import BagFormat, BagReader, RawMessage, Topic, normalize_msgtype
from pipeline.io.readers.types import IDL, MSG

if TYPE_CHECKING:
    from collections.abc import Collection, Generator, Iterator
    from pathlib import Path

    from mcap.summary import Summary

    from pipeline.io.readers.types import TypeRegistry

MAGIC = b"\x89MCAP0\r\n"
CHUNK_OPCODE = 0x06
SCHEMA_OPCODE = 0x03
CHANNEL_OPCODE = 0x04
MESSAGE_OPCODE = 0x05
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
# MCAP schema encodings whose text rosbags can parse
SCHEMA_FORMATS = {"ros1msg": MSG, "ros2msg": MSG, "ros2idl": IDL}


def _complete_summary(summary: Summary | None) -> bool:
    if summary is None or summary.statistics is None:
        return False
    counts = summary.statistics.channel_message_counts
    if any(cid not in summary.channels for cid in counts):
        return False
    return all(
        ch.schema_id == 0 or ch.schema_id in summary.schemas for ch in summary.channels.values()
    )


def chunk_records(chunk: Chunk) -> list[object]:
    """The Schema, Channel and Message records of a whole chunk, in order.

    What mcap's ``breakup_chunk`` returns, read with ``struct`` on the decompressed bytes:
    other record types inside a chunk are skipped, and a record that runs past the end of
    the chunk, or a compression that is not none, zstd or lz4, raises (the chunk is corrupt,
    and the caller ends the stream there).
    """
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    out: list[object] = []
    pos, end = 0, len(data)
    head, msg_head = _RECORD_HEAD, _MESSAGE_HEAD
    while pos < end:
        opcode, length = head.unpack_from(data, pos)
        start = pos + head.size
        pos = start + length
        if pos > end:
            raise ValueError(f"a record of {length} bytes runs past the end of its chunk")
        if opcode == MESSAGE_OPCODE:
            if length < msg_head.size:
                raise ValueError(f"a message record of {length} bytes is too short")
            channel_id, sequence, log_time, publish_time = msg_head.unpack_from(data, start)
            out.append(
                Message(
                    channel_id=channel_id,
                    log_time=log_time,
                    data=data[start + msg_head.size : pos],
                    publish_time=publish_time,
                    sequence=sequence,
                )
            )
        elif opcode in (SCHEMA_OPCODE, CHANNEL_OPCODE):
            body = ReadDataStream(io.BytesIO(data[start:pos]))
            out.append(Schema.read(body) if opcode == SCHEMA_OPCODE else Channel.read(body))
    return out


class McapFileReader(BagReader):
    """One standalone MCAP file (any profile)."""

    format = BagFormat.MCAP

    def __init__(self, path: Path, types: TypeRegistry) -> None:
        super().__init__(path, types)
        self._size = path.stat().st_size
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self.profile = ""
        counts: dict[int, int] | None = None
        try:
            with path.open("rb") as fh:
                reader = make_reader(fh)
                self.profile = reader.get_header().profile
                summary = reader.get_summary()
            if (
                summary is not None
                and summary.statistics is not None
                and _complete_summary(summary)
            ):
                self._schemas = dict(summary.schemas)
                self._channels = dict(summary.channels)
                counts = dict(summary.statistics.channel_message_counts)
        except Exception:
            pass
        if counts is None:
            counts = self._scan()
        self._counts = counts
        self._topics = self._build_topics()

    def _records(self, fh: BinaryIO) -> Iterator[object]:
        # The size limit keeps a corrupt length field from allocating gigabytes. Chunks come
        # whole and are broken up by chunk_records (mcap's own loop reads a chunk's records
        # through a Python stream object, which was most of the time of reading a bag).
        return iter(StreamReader(fh, record_size_limit=self._size, emit_chunks=True).records)

    def _scan(self) -> dict[int, int]:
        counts: dict[int, int] = {}
        for rec in self._stream():
            if isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
        return counts

    def _stream(self) -> Iterator[object]:
        """All records in file order, registering schemas and channels as they pass."""
        seen_any = False
        with self.path.open("rb") as fh:
            it = self._records(fh)
            while True:
                at = fh.tell()  # where the next top-level record starts
                try:
                    rec = next(it)
                    recs = chunk_records(rec) if isinstance(rec, Chunk) else (rec,)
                except StopIteration:
                    return
                except Exception as err:  # mcap raises struct, EOF, CRC, decompression errors
                    kept = self._cut_chunk(at) if seen_any else []
                    if not seen_any:
                        raise BagFormatError(
                            f"{self.path}: not a readable MCAP file ({type(err).__name__}: {err}); "
                            "check that it is an .mcap log and was copied completely"
                        ) from err
                    note = (
                        f"MCAP stream ends early ({type(err).__name__}: {err}): the file is "
                        "truncated or corrupt; extracted the readable prefix"
                        + (f" ({len(kept)} records of a chunk cut short)" if kept else "")
                    )
                    if note not in self.warnings:  # the file may be streamed more than once
                        self.warnings.append(note)
                    for rec in kept:
                        self._register(rec)
                        yield rec
                    return
                seen_any = True
                for one in recs:
                    self._register(one)
                    yield one

    def _register(self, rec: object) -> None:
        if isinstance(rec, Schema):
            self._schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            self._channels.setdefault(rec.id, rec)

    def _cut_chunk(self, at: int) -> list[object]:
        """The whole records of a chunk at byte ``at`` that the end of the file cuts short.

        A chunk record is ``0x06``, its u64 length, then start and end times (u64), the
        uncompressed size (u64) and CRC (u32), the compression name (u32 length + text)
        and the records' u64 length before the records. Nothing for a chunk that is whole
        (its damage is corruption, not a cut) or whose head is cut.
        """
        with self.path.open("rb") as fh:
            fh.seek(at)
            head = fh.read(9)
            if len(head) < 9 or head[0] != CHUNK_OPCODE:
                return []
            length = struct.unpack("<Q", head[1:])[0]
            body = fh.read(min(length, self._size))
        fixed = 8 + 8 + 8 + 4
        if len(body) >= length or len(body) < fixed + 4:
            return []
        (name_len,) = struct.unpack_from("<I", body, fixed)
        start = fixed + 4 + name_len + 8
        if len(body) < start:
            return []
        compression = body[fixed + 4 : fixed + 4 + name_len]
        data = body[start:]
        try:
            if compression == b"":
                raw = data
            elif compression == b"zstd":
                import zstandard

                raw = zstandard.ZstdDecompressor().decompressobj().decompress(data)
            elif compression == b"lz4":
                import lz4.frame

                raw = lz4.frame.LZ4FrameDecompressor().decompress(data)
            else:
                return []
        except Exception:  # a stream that breaks before its first block
            return []
        kept: list[object] = []
        reader = StreamReader(io.BytesIO(raw), skip_magic=True, record_size_limit=len(raw) + 1)
        # the record that the cut falls inside, and the end of the data, end the loop
        with contextlib.suppress(Exception):
            for rec in reader.records:
                kept.append(rec)
        return kept

    def _build_topics(self) -> dict[str, Topic]:
        topics: dict[str, Topic] = {}
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            msgtype = normalize_msgtype(schema.name) if schema is not None else ""
            if schema is not None and schema.encoding in SCHEMA_FORMATS:
                self.types.add(
                    msgtype, SCHEMA_FORMATS[schema.encoding], schema.data.decode("utf-8", "replace")
                )
            prev = topics.get(ch.topic)
            count = self._counts.get(cid, 0) + (prev.msgcount if prev else 0)
            topics[ch.topic] = Topic(ch.topic, msgtype, count, ch.message_encoding)
        return topics

    @property
    def topics(self) -> dict[str, Topic]:
        return self._topics

    def content_files(self) -> list[Path]:
        return [self.path]

    def messages(self, topics: Collection[str] | None = None) -> Generator[RawMessage, None, None]:
        wanted = None if topics is None else set(topics)
        # channel id -> topic to yield, or None to skip
        ids: dict[int, str | None] = {}
        for rec in self._stream():
            if not isinstance(rec, Message):
                continue
            if rec.channel_id not in ids:
                ch = self._channels.get(rec.channel_id)
                if ch is None:
                    self.warnings.append(
                        f"messages on channel {rec.channel_id} (no Channel record) skipped"
                    )
                    ids[rec.channel_id] = None
                    continue
                ids[rec.channel_id] = ch.topic if wanted is None or ch.topic in wanted else None
            topic = ids[rec.channel_id]
            if topic is not None:
                yield RawMessage(topic, rec.log_time, rec.data)
