"""``drift-data extract``: one log -> ``OUT/<bag_id>/`` (DESIGN §3), streamed and atomic.

Exit codes of the errors raised here (see :mod:`pipeline.errors`):

====  =====================  ==========================================================
code  error                  when
====  =====================  ==========================================================
0     (none)                 extracted, or skipped because the manifest matches;
                             also when the log has no motion source (scans + warning)
3     InputNotFoundError     the bag path (or ``--msg-dir``) does not exist
4     BagFormatError         not a bag, zero-byte file, truncated/corrupt beyond use,
                             unknown serialization format (e.g. rosbag2 ``wrong_format``)
5     MissingTypesError      a topic to decode has no type definition (use ``--msg-dir``)
6     MissingDataError       empty log, no PointCloud2 topic (lists the topics),
                             ``--lidar-topic``/``--odom-topic`` not usable, no scan decoded
====  =====================  ==========================================================
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import __version__
from pipeline.atomic import (
    PARQUET_COMPRESSION,
    atomic_dir,
    params_hash,
    sha256_file,
    write_json,
    write_table,
)
from pipeline.errors import BagFormatError, InputNotFoundError, MissingDataError, MissingTypesError
from pipeline.io import extracted
from pipeline.io.motion import ODOM_COLUMNS, TfCollector, frame, odometry_row
from pipeline.io.packets import OusterDecoder
from pipeline.io.pointcloud2 import NS_PER_S, decode_msg
from pipeline.io.readers import open_bag
from pipeline.io.readers.types import KNOWN_ENCODINGS
from pipeline.io.topics import (
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPES,
    Choice,
    choose_lidar,
    choose_motion,
)
from schemas import schema_metadata, spec

if TYPE_CHECKING:
    from collections.abc import Callable

    from pipeline.io.packets import VelodyneDecoder
    from pipeline.io.pointcloud2 import Cloud
    from pipeline.io.readers.base import BagReader, RawMessage

HASH_CHUNK = 1 << 22
# Per-column Parquet encodings of scans.parquet, chosen by measurement on the 586 MB bench
# bag (docs/DECISIONS.md "Extraction against raw message iteration"): byte-stream-split
# makes noisy float coordinates compress under zstd, but the per-point times and rings
# repeat from scan to scan and compress better (and faster) plain.
SPLIT_FLOATS = ("x", "y", "z", "intensity")
# column statistics only where a reader can use them (time ranges); on 26 M point values
# per column they cost write time and say nothing
STATS_COLUMNS = ("stamp_ns", "log_time_ns", "n_points")
BAG_ID_HASH_CHARS = 8


@dataclass
class ExtractConfig:
    """The ``extract`` section of params.yaml (CLI flags override it).

    Attributes:
        lidar_topic: PointCloud2 topic to extract; None auto-detects.
        odom_topic: Odometry or TF topic for motion; None auto-detects.
        msg_dir: Folder of extra ``.msg`` definitions for ROS2 logs that lack them.
        tf_parent: Parent frame of the motion edge when odometry comes from TF.
        tf_child: Child frame of the motion edge.
        row_group_scans: Scans per Parquet row group (bounds memory while streaming).
        zstd_level: zstd compression level of the tables.
    """

    lidar_topic: str | None = None
    odom_topic: str | None = None
    msg_dir: str | None = None
    tf_parent: str = "odom"
    tf_child: str = "base_link"
    row_group_scans: int = 16
    zstd_level: int = 1


@dataclass(frozen=True)
class ExtractResult:
    """What one extraction did."""

    out_dir: Path
    skipped: bool
    manifest: dict[str, Any]


def content_hash(files: list[Path], root: Path) -> tuple[str, int]:
    """sha256 over the files (names relative to ``root`` and bytes) and their total size."""
    import hashlib

    h = hashlib.sha256()
    size = 0
    single = len(files) == 1 and files[0] == root
    for f in files:
        if not single:
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            while block := fh.read(HASH_CHUNK):
                h.update(block)
                size += len(block)
    return h.hexdigest(), size


def bag_stem(path: Path) -> str:
    return path.name if path.is_dir() else path.stem


def config_hash(cfg: ExtractConfig) -> str:
    """Hash of everything that changes the output (params + table versions + tool version)."""
    return params_hash(
        {
            "params": dataclasses.asdict(cfg),
            "scans": spec("scans").version,
            "odom": spec("odom").version,
            "tool": __version__,
        }
    )


class _ScanWriter:
    """Streams scans into ``scans.parquet`` one row group at a time."""

    def __init__(self, path: Path, rows_per_group: int, zstd_level: int) -> None:
        schema = spec("scans").schema.with_metadata(schema_metadata("scans"))
        self.schema = schema
        # Dictionary encoding of high-cardinality float lists costs ~15x the write time for
        # nothing (SPLIT_FLOATS and STATS_COLUMNS above say what else was measured).
        self.writer = pq.ParquetWriter(
            path,
            schema,
            compression=PARQUET_COMPRESSION,
            compression_level=zstd_level,
            use_dictionary=["frame_id"],
            column_encoding={f"{c}.list.element": "BYTE_STREAM_SPLIT" for c in SPLIT_FLOATS},
            write_statistics=list(STATS_COLUMNS),
        )
        self.rows_per_group = rows_per_group
        self.rows: list[tuple[int, int, str, Cloud]] = []
        self.count = 0
        # Parquet encoding and zstd run in C++ without the GIL: one row group is written in
        # the background while the next one is read and decoded (at most one in flight).
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="scans-writer")
        self._pending: Future[None] | None = None

    def add(self, stamp: int, log_time: int, frame_id: str, cloud: Cloud) -> None:
        self.rows.append((stamp, log_time, frame_id, cloud))
        if len(self.rows) >= self.rows_per_group:
            self.flush()

    def _list(
        self, arrays: list[np.ndarray | None], offsets: np.ndarray, dtype: pa.DataType
    ) -> pa.Array:
        present = [a for a in arrays if a is not None]
        np_type = dtype.to_pandas_dtype()
        values = (
            np.concatenate(present).astype(np_type, copy=False) if present else np.zeros(0, np_type)
        )
        if len(present) == len(arrays):
            return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), pa.array(values, dtype))
        # scans without the field: a null list; their points add no values
        sizes = np.array([0 if a is None else a.shape[0] for a in arrays], dtype=np.int64)
        offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
        mask = pa.array([a is None for a in arrays], pa.bool_())
        return pa.ListArray.from_arrays(
            pa.array(offs, pa.int32()), pa.array(values, dtype), mask=mask
        )

    def flush(self) -> None:
        if not self.rows:
            return
        clouds = [r[3] for r in self.rows]
        n = np.array([c.n_points for c in clouds], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(n)]).astype(np.int32)
        f32, u16 = pa.float32(), pa.uint16()
        batch = pa.record_batch(
            [
                pa.array([r[0] for r in self.rows], pa.int64()),
                pa.array([r[1] for r in self.rows], pa.int64()),
                pa.array([r[2] for r in self.rows], pa.string()),
                pa.array(n, pa.int32()),
                self._list([c.x for c in clouds], offsets, f32),
                self._list([c.y for c in clouds], offsets, f32),
                self._list([c.z for c in clouds], offsets, f32),
                self._list([c.intensity for c in clouds], offsets, f32),
                self._list([c.ring for c in clouds], offsets, u16),
                self._list([c.t_offset for c in clouds], offsets, f32),
            ],
            schema=self.schema,
        )
        self._wait()
        self._pending = self._pool.submit(self.writer.write_batch, batch)
        self.count += len(self.rows)
        self.rows = []

    def abort(self) -> None:
        """Close after an error (the temp folder is discarded by the caller)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.writer.close()

    def _wait(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def close(self) -> None:
        """Write what is left and close the file."""
        try:
            self.flush()
            self._wait()
        finally:
            self._pool.shutdown(wait=True)
            self.writer.close()


@dataclass
class _Counters:
    corrupt: dict[str, int] = dataclasses.field(default_factory=dict)
    first_error: dict[str, str] = dataclasses.field(default_factory=dict)
    read: dict[str, int] = dataclasses.field(default_factory=dict)
    points_kept: int = 0
    dropped_nonfinite: int = 0
    dropped_zero: int = 0
    t_min: int | None = None
    t_max: int | None = None

    def seen(self, msg: RawMessage) -> None:
        self.read[msg.topic] = self.read.get(msg.topic, 0) + 1
        t = msg.log_time_ns
        self.t_min = t if self.t_min is None else min(self.t_min, t)
        self.t_max = t if self.t_max is None else max(self.t_max, t)

    def bad(self, topic: str, err: BagFormatError) -> None:
        self.corrupt[topic] = self.corrupt.get(topic, 0) + 1
        self.first_error.setdefault(topic, str(err))


def _check_encodings(reader: BagReader, topics: list[str]) -> None:
    for name in topics:
        enc = reader.topics[name].encoding
        if enc not in KNOWN_ENCODINGS:
            raise BagFormatError(
                f"{reader.path}: topic {name} uses unknown serialization format {enc!r}; only "
                f"{', '.join(KNOWN_ENCODINGS)} can be read; re-record or convert the log"
            )


def _first_scan_points(reader: BagReader, topic: str) -> int:
    """Points in the first decodable message of ``topic`` (0 when none decodes)."""
    with contextlib.closing(reader.messages([topic])) as stream:
        for msg in stream:
            try:
                obj = reader.deserialize(msg)
                return int(obj.width) * int(obj.height)
            except (BagFormatError, MissingTypesError, AttributeError, TypeError):
                return 0
    return 0


def _choice_dict(c: Choice) -> dict[str, Any]:
    return {"topic": c.topic, "kind": c.kind, "why": c.reason, "alternatives": c.alternatives}


def extract_bag(
    bag: Path,
    out_root: Path,
    cfg: ExtractConfig,
    *,
    force: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
    lidar_model: str | None = None,
    calibration: Path | None = None,
    sensor_metadata: Path | None = None,
) -> ExtractResult:
    """Extract one log into ``out_root/<bag_id>/``.

    Args:
        bag: ROS1 .bag, ROS2 bag folder, or standalone .mcap.
        out_root: Folder that receives one sub-folder per bag.
        cfg: Extraction parameters.
        force: Redo even when the existing manifest matches.
        on_progress: Called as ``(messages_done, messages_total)`` while streaming.
        lidar_model: Velodyne model of a packet bag (None: from the packets).
        calibration: Velodyne calibration YAML of a packet bag (None: the bundled one).
        sensor_metadata: Ouster metadata JSON of a packet bag (None: the bag's topic).

    Raises:
        PipelineError: See the module docstring for the exit code of each case.
    """
    bag = Path(bag)
    msg_dir = Path(cfg.msg_dir) if cfg.msg_dir else None
    if msg_dir is not None and not msg_dir.is_dir():
        raise InputNotFoundError(
            f"{msg_dir}: --msg-dir is not a folder; pass a folder of .msg files"
        )
    with open_bag(bag, msg_dir=msg_dir) as reader:
        sha, size = content_hash(reader.content_files(), reader.path)
        bag_id = f"{sha[:BAG_ID_HASH_CHARS]}-{bag_stem(bag)}"
        out_dir = Path(out_root) / bag_id
        phash = config_hash(cfg)
        if lidar_model is not None or calibration is not None:  # packet decoding settings
            cal_file = Path(calibration) if calibration is not None else None
            cal = sha256_file(cal_file) if cal_file is not None and cal_file.is_file() else None
            phash = params_hash({"config": phash, "lidar_model": lidar_model, "calibration": cal})
        if sensor_metadata is not None and Path(sensor_metadata).is_file():
            meta_sha = sha256_file(Path(sensor_metadata))
            phash = params_hash({"config": phash, "sensor_metadata": meta_sha})
        old = out_dir / extracted.MANIFEST
        if not force and old.is_file():
            try:
                prev = json.loads(old.read_text())
            except (OSError, json.JSONDecodeError):
                prev = {}
            if prev.get("sha256") == sha and prev.get("params_hash") == phash:
                return ExtractResult(out_dir, True, prev)
        topics = reader.topics
        if sum(t.msgcount for t in topics.values()) == 0:
            raise MissingDataError(
                f"{bag}: the log is empty (no messages on {len(topics)} topics); "
                "record a log with a LiDAR and odometry"
            )
        lidar = choose_lidar(
            topics, cfg.lidar_topic, bag, density=lambda t: _first_scan_points(reader, t)
        )
        motion = choose_motion(topics, cfg.odom_topic, bag)
        if lidar.topic is None:  # choose_lidar raises instead; keeps the type narrow
            raise MissingDataError(f"{bag}: no LiDAR topic chosen; pass --lidar-topic")
        wanted = [lidar.topic]
        if motion.topic is not None:
            wanted.append(motion.topic)
        tf_topics = [
            n for n in (TF_TOPIC, TF_STATIC_TOPIC) if n in topics and topics[n].msgtype in TF_TYPES
        ]
        wanted += [n for n in tf_topics if n not in wanted]
        _check_encodings(reader, wanted)
        decoder: VelodyneDecoder | OusterDecoder | None = None
        if lidar.kind == "velodyne":
            from pipeline.io.packets import VelodyneDecoder

            decoder = VelodyneDecoder(lidar_model, calibration)
        elif lidar.kind == "ouster":
            decoder = _ouster_decoder(reader, bag, sensor_metadata)
        with atomic_dir(out_dir) as tmp:
            manifest = _stream(reader, tmp, cfg, lidar, motion, wanted, on_progress, decoder)
            manifest.update(
                {
                    "bag_id": bag_id,
                    # the path as given (data/sim/x.mcap in the DAG), not resolved: an
                    # absolute path made the same bag's manifest differ between clones
                    "source": str(bag),
                    "format": reader.format.value,
                    "profile": getattr(reader, "profile", None) or None,
                    "sha256": sha,
                    "size_bytes": size,
                    "params_hash": phash,
                    "params": dataclasses.asdict(cfg),
                    "tool": "drift-data extract",
                    "tool_version": __version__,
                    "schema_versions": {
                        "scans": spec("scans").version,
                        "odom": spec("odom").version,
                    },
                    "topics": {
                        t.name: {"type": t.msgtype, "count": t.msgcount, "encoding": t.encoding}
                        for t in topics.values()
                    },
                }
            )
            write_json(tmp / extracted.MANIFEST, manifest)
        return ExtractResult(out_dir, False, manifest)


def _ouster_decoder(reader: BagReader, bag: Path, sensor_metadata: Path | None) -> OusterDecoder:
    """The Ouster decoder of ``bag``: metadata from ``--sensor-metadata`` or the bag."""
    from pipeline.io.packets import ouster_topics

    if sensor_metadata is not None:
        if not Path(sensor_metadata).is_file():
            raise InputNotFoundError(
                f"{sensor_metadata}: --sensor-metadata file not found; pass the sensor's "
                "metadata JSON"
            )
        return OusterDecoder(Path(sensor_metadata).read_text(), str(sensor_metadata))
    _, topic = ouster_topics(reader.topics)
    if topic is not None:
        for msg in reader.messages([topic]):
            text = getattr(reader.deserialize(msg), "data", None)
            if not isinstance(text, str):
                # a damaged type definition can decode the message without its field
                raise BagFormatError(
                    f"{bag}: the Ouster metadata message on {topic} has no text 'data' field "
                    "(the log's type definition is damaged); pass the sensor's metadata JSON "
                    "with --sensor-metadata FILE"
                )
            return OusterDecoder(text, f"{bag} {topic}")
    raise MissingDataError(
        f"{bag}: Ouster packets but no sensor metadata topic (std_msgs/String '.../metadata'); "
        "pass the sensor's metadata JSON with --sensor-metadata FILE"
    )


def _stream(
    reader: BagReader,
    tmp: Path,
    cfg: ExtractConfig,
    lidar: Choice,
    motion: Choice,
    wanted: list[str],
    on_progress: Callable[[int, int], None] | None,
    decoder: VelodyneDecoder | OusterDecoder | None = None,
) -> dict[str, Any]:
    total = sum(reader.topics[n].msgcount for n in wanted)
    writer = _ScanWriter(tmp / extracted.SCANS, cfg.row_group_scans, cfg.zstd_level)
    tf = TfCollector(cfg.tf_parent, cfg.tf_child)
    odom_rows: list[list[float | int]] = []
    odom_frames: list[tuple[str, str]] = []
    counters = _Counters()
    done = 0
    try:
        for msg in reader.messages(wanted):
            counters.seen(msg)
            done += 1
            if on_progress is not None and done % 64 == 0:
                on_progress(done, total)
            try:
                obj = reader.deserialize(msg)
                if msg.topic == lidar.topic:
                    if isinstance(decoder, OusterDecoder):
                        got = decoder.decode(obj, msg.log_time_ns)
                        if got is None:
                            continue  # the frame is not complete yet
                        stamp, cloud = got
                        frame_id = decoder.frame_id
                    elif decoder is not None:
                        stamp, cloud = decoder.decode(obj)
                        frame_id = frame(obj.header.frame_id)
                    else:
                        cloud = decode_msg(obj, where=f"{reader.path} {msg.topic}")
                        stamp = int(obj.header.stamp.sec) * NS_PER_S + int(obj.header.stamp.nanosec)
                        frame_id = frame(obj.header.frame_id)
                    writer.add(stamp, msg.log_time_ns, frame_id, cloud)
                    counters.points_kept += cloud.n_points
                    counters.dropped_nonfinite += cloud.n_nonfinite
                    counters.dropped_zero += cloud.n_zero
                elif msg.topic == motion.topic and motion.kind == "odometry":
                    row, parent, child = odometry_row(obj)
                    odom_rows.append(row)
                    odom_frames.append((parent, child))
                if msg.topic == TF_STATIC_TOPIC:
                    tf.add_static(obj)
                elif (
                    msg.topic in (TF_TOPIC, motion.topic)
                    and reader.topics[msg.topic].msgtype in TF_TYPES
                ):
                    tf.add_tf(obj)
            except BagFormatError as err:
                counters.bad(msg.topic, err)
            except (AttributeError, TypeError, ValueError) as err:
                # a message that deserialized but lacks the fields its type promises
                counters.bad(msg.topic, BagFormatError(f"{msg.topic}: malformed message ({err})"))
        writer.close()
    except BaseException:
        writer.abort()
        raise
    if on_progress is not None:
        on_progress(done, total)
    warnings = list(reader.warnings)
    for topic, n in counters.corrupt.items():
        warnings.append(
            f"{n} corrupt message(s) on {topic} skipped (first: {counters.first_error[topic]})"
        )
    if writer.count == 0:
        lt = lidar.topic or ""
        raise MissingDataError(
            f"{reader.path}: no scan of {lt} could be decoded "
            f"({counters.read.get(lt, 0)} read, {counters.corrupt.get(lt, 0)} corrupt)"
            + (f"; {warnings[0]}" if warnings else "")
            + "; check the log or pick another --lidar-topic"
        )
    if counters.dropped_nonfinite or counters.dropped_zero:
        warnings.append(
            f"dropped {counters.dropped_nonfinite} non-finite and {counters.dropped_zero} "
            "(0,0,0) no-return points"
        )
    odom_count = 0
    odom_source = motion.kind
    if motion.kind == "odometry" and odom_rows:
        odom_count = _write_odom_rows(tmp / extracted.ODOM, odom_rows, odom_frames)
    elif motion.kind == "tf":
        cols = tf.derived_odometry()
        odom_count = int(cols["stamp_ns"].shape[0])
        if odom_count:
            _write_odom_cols(tmp / extracted.ODOM, cols, tf.parent, tf.child)
    if odom_count == 0:
        why = (
            motion.reason
            if motion.kind == "none"
            else (f"{motion.topic} had no usable {cfg.tf_parent}->{cfg.tf_child} sample")
        )
        odom_source = "none"
        warnings.append(
            f"no motion source ({why}): odom.parquet not written; scans only. Later stages "
            "that need motion will refuse this bag; pass --odom-topic if the log has one"
        )
    static = tf.static_transforms()
    write_json(tmp / extracted.TF_STATIC, static)
    lidar_record = _choice_dict(lidar)
    if decoder is not None:
        lidar_record["decoded"] = decoder.record()
    return {
        "lidar": lidar_record,
        "motion": {
            **_choice_dict(motion),
            "source": odom_source,
            # TF: the frames the motion was composed over (two for a direct edge)
            **({"tf_chain": tf.chain} if motion.kind == "tf" and tf.chain else {}),
        },
        "message_counts_read": counters.read,
        "extracted": {"scans": writer.count, "odom": odom_count, "tf_static": len(static)},
        "points": {
            "kept": counters.points_kept,
            "dropped_nonfinite": counters.dropped_nonfinite,
            "dropped_zero": counters.dropped_zero,
        },
        "time_range_ns": [counters.t_min, counters.t_max],
        "warnings": warnings,
    }


def _odom_table(cols: dict[str, np.ndarray], parents: list[str], children: list[str]) -> pa.Table:
    s = spec("odom").schema.with_metadata(schema_metadata("odom"))
    arrays: list[pa.Array] = [pa.array(cols["stamp_ns"], pa.int64())]
    arrays += [
        pa.array(np.asarray(cols[c], dtype=np.float64), pa.float64()) for c in ODOM_COLUMNS[1:]
    ]
    arrays += [pa.array(parents, pa.string()), pa.array(children, pa.string())]
    return pa.Table.from_arrays(arrays, schema=s)


def _write_odom_rows(
    path: Path, rows: list[list[float | int]], frames: list[tuple[str, str]]
) -> int:
    data = np.asarray(rows, dtype=np.float64)
    stamps = np.asarray([r[0] for r in rows], dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    cols = {c: data[order, i] for i, c in enumerate(ODOM_COLUMNS)}
    cols["stamp_ns"] = stamps[order]
    parents = [frames[i][0] for i in order]
    children = [frames[i][1] for i in order]
    write_table(path, _odom_table(cols, parents, children))
    return len(rows)


def write_odom_columns(path: Path, cols: dict[str, np.ndarray], parent: str, child: str) -> None:
    """An odometry table (the ``odom`` schema) from columns of equal length."""
    _write_odom_cols(path, cols, parent, child)


def _write_odom_cols(path: Path, cols: dict[str, np.ndarray], parent: str, child: str) -> None:
    n = int(cols["stamp_ns"].shape[0])
    write_table(path, _odom_table(cols, [parent] * n, [child] * n))
