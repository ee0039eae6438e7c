"""``drift plan``: plans for chosen samples, written as an .mcap for Foxglove.

Per sample, in frame ``base_link`` (the anchor's local frame):

- ``/drift/cloud`` sensor_msgs/PointCloud2: the model's input cloud (x, y, z float32);
- ``/drift/plan`` nav_msgs/Path: the planned waypoints, origin first;
- ``/drift/gt`` nav_msgs/Path: the A* ground truth (for ``--extract``: the robot's own
  driven path), origin first;
- ``/drift/goal`` visualization_msgs/Marker: a sphere at the local goal;
- ``/tf`` tf2_msgs/TFMessage: ``odom`` → ``base_link`` at the anchor's pose, where the
  row knows it (``--extract`` anchors; the dataset's shards do not store the pose, so
  their samples stay in ``base_link`` alone).

Each sample has its own log time: its ``stamp_ns``, moved on by 10 ms past the sample
before where several goals share an anchor's stamp (they overlapped before). Header
stamps equal the log time, so that the TF lookups of a viewer match.

Messages are CDR-serialized with the rosbags typestore and written with ``ros2msg``
schemas by the mcap writer, so any ROS 2 tool or Foxglove can read them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from drift.data import SPLITS, ShardDataset, batch_to, collate_with_ids
from drift.errors import DataError, DataNotFoundError
from drift.evaluate import EvalConfig, data_config_for, plot_grid
from drift.extract_samples import ExtractSampleConfig, samples_from_extract
from drift.models.registry import planner_from_checkpoint
from drift.train import resolve_device

if TYPE_CHECKING:
    from collections.abc import Sequence

    from drift.metrics import MetricsConfig

FRAME = "base_link"
ODOM_FRAME = "odom"
TOPICS = {
    "cloud": "/drift/cloud",
    "plan": "/drift/plan",
    "gt": "/drift/gt",
    "goal": "/drift/goal",
    "tf": "/tf",
}
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
PATH_TYPE = "nav_msgs/msg/Path"
MARKER_TYPE = "visualization_msgs/msg/Marker"
TF_TYPE = "tf2_msgs/msg/TFMessage"
#: log-time gap between samples that share an anchor stamp
SAMPLE_GAP_NS = 10_000_000
_FLOAT32 = 7  # sensor_msgs/PointField FLOAT32


def find_samples(shards: Path, ids: Sequence[str], cfg: Any) -> list[tuple[ShardDataset, int]]:
    """Locate each sample id in whichever split holds it."""
    found: dict[str, tuple[ShardDataset, int]] = {}
    for split in SPLITS:
        if not any((Path(shards) / split).glob("*.parquet")):
            continue
        ds = ShardDataset(shards, split, cfg)
        pos = {sid: i for i, sid in enumerate(ds.sample_ids())}
        for sid in ids:
            if sid in pos and sid not in found:
                found[sid] = (ds, pos[sid])
    missing = [s for s in ids if s not in found]
    if missing:
        raise DataError(
            f"{shards}: no sample with id {', '.join(missing)}; ids are the 'sample_id' "
            "column of the shards (e.g. from per_sample.parquet of 'drift eval')"
        )
    return [found[s] for s in ids]


def _stamp(ns: int) -> Any:
    from rosbags.typesys.stores.ros2_humble import builtin_interfaces__msg__Time as Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ns: int, frame: str = FRAME) -> Any:
    from rosbags.typesys.stores.ros2_humble import std_msgs__msg__Header as Header

    return Header(stamp=_stamp(ns), frame_id=frame)


def _quat(yaw: float) -> Any:
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Quaternion as Quaternion

    return Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


def goal_marker(goal: np.ndarray, ns: int) -> Any:
    """A red 0.4 m sphere at the (2,) local goal, in ``base_link``."""
    from rosbags.typesys.stores.ros2_humble import builtin_interfaces__msg__Duration as Duration
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Point as Point
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Pose as Pose
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Vector3 as Vector3
    from rosbags.typesys.stores.ros2_humble import sensor_msgs__msg__CompressedImage as Image
    from rosbags.typesys.stores.ros2_humble import std_msgs__msg__ColorRGBA as Color
    from rosbags.typesys.stores.ros2_humble import visualization_msgs__msg__Marker as Marker
    from rosbags.typesys.stores.ros2_humble import visualization_msgs__msg__MeshFile as MeshFile

    g = np.asarray(goal, dtype=np.float64).reshape(2)
    return Marker(
        header=_header(ns),
        ns="goal",
        id=0,
        type=Marker.SPHERE,
        action=Marker.ADD,
        pose=Pose(position=Point(x=float(g[0]), y=float(g[1]), z=0.0), orientation=_quat(0.0)),
        scale=Vector3(x=0.4, y=0.4, z=0.4),
        color=Color(r=0.84, g=0.15, b=0.16, a=1.0),
        lifetime=Duration(sec=0, nanosec=0),
        frame_locked=False,
        points=[],
        colors=[],
        texture_resource="",
        texture=Image(header=_header(ns), format="", data=np.zeros(0, dtype=np.uint8)),
        uv_coordinates=[],
        text="",
        mesh_resource="",
        mesh_file=MeshFile(filename="", data=np.zeros(0, dtype=np.uint8)),
        mesh_use_embedded_materials=False,
    )


def anchor_tf(pose: np.ndarray, ns: int) -> Any:
    """``odom`` → ``base_link`` at the anchor's (x, y, yaw)."""
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Transform as Transform
    from rosbags.typesys.stores.ros2_humble import (
        geometry_msgs__msg__TransformStamped as TransformStamped,
    )
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Vector3 as Vector3
    from rosbags.typesys.stores.ros2_humble import tf2_msgs__msg__TFMessage as TFMessage

    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    edge = TransformStamped(
        header=_header(ns, ODOM_FRAME),
        child_frame_id=FRAME,
        transform=Transform(translation=Vector3(x=x, y=y, z=0.0), rotation=_quat(yaw)),
    )
    return TFMessage(transforms=[edge])


def log_times(stamps: Sequence[int]) -> list[int]:
    """Each sample's log time: its stamp, or 10 ms past the one before where that is
    later (``stamps`` in ascending order)."""
    out: list[int] = []
    for ns in stamps:
        out.append(max(int(ns), out[-1] + SAMPLE_GAP_NS) if out else int(ns))
    return out


def cloud_msg(xyz: np.ndarray, ns: int) -> Any:
    """A dense, little-endian x/y/z float32 PointCloud2."""
    from rosbags.typesys.stores.ros2_humble import sensor_msgs__msg__PointCloud2 as PointCloud2
    from rosbags.typesys.stores.ros2_humble import sensor_msgs__msg__PointField as PointField

    pts = np.ascontiguousarray(xyz, dtype="<f4").reshape(-1, 3)
    fields = [
        PointField(name=n, offset=4 * i, datatype=_FLOAT32, count=1) for i, n in enumerate("xyz")
    ]
    return PointCloud2(
        header=_header(ns),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(pts),
        data=pts.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def path_msg(traj: np.ndarray, ns: int) -> Any:
    """A nav_msgs/Path through the origin and the (M, 2) waypoints, headings along it."""
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Point as Point
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Pose as Pose
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__PoseStamped as PoseStamped
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__Quaternion as Quaternion
    from rosbags.typesys.stores.ros2_humble import nav_msgs__msg__Path as PathMsg

    pts = np.vstack([[0.0, 0.0], np.asarray(traj, dtype=np.float64)])
    d = np.diff(pts, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.concatenate([yaw, yaw[-1:]])
    poses = [
        PoseStamped(
            header=_header(ns),
            pose=Pose(
                position=Point(x=float(p[0]), y=float(p[1]), z=0.0),
                orientation=Quaternion(
                    x=0.0, y=0.0, z=float(np.sin(a / 2)), w=float(np.cos(a / 2))
                ),
            ),
        )
        for p, a in zip(pts, yaw, strict=True)
    ]
    return PathMsg(header=_header(ns), poses=poses)


def write_mcap(path: Path, anchors: Sequence[dict[str, Any]]) -> None:
    """Write cloud, plan, GT, goal marker (and TF where ``anchor_pose`` is given) per
    sample (dicts with stamp_ns, points, plan, gt, and optionally goal, anchor_pose)."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    from pipeline.atomic import atomic_path

    store = get_typestore(Stores.ROS2_HUMBLE)
    kinds = {
        "cloud": CLOUD_TYPE,
        "plan": PATH_TYPE,
        "gt": PATH_TYPE,
        "goal": MARKER_TYPE,
        "tf": TF_TYPE,
    }
    ordered = sorted(anchors, key=lambda a: (int(a["stamp_ns"]), str(a.get("sample_id", ""))))
    with atomic_path(Path(path)) as tmp, tmp.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="drift plan")
        schemas: dict[str, int] = {}
        chans = {}
        for key, typ in kinds.items():
            if typ not in schemas:
                text, _ = store.generate_msgdef(typ, ros_version=2)
                schemas[typ] = w.register_schema(name=typ, encoding="ros2msg", data=text.encode())
            chans[key] = w.register_channel(
                topic=TOPICS[key], message_encoding="cdr", schema_id=schemas[typ]
            )
        times = log_times([int(a["stamp_ns"]) for a in ordered])
        for seq, (a, ns) in enumerate(zip(ordered, times, strict=True)):
            msgs = {
                "cloud": cloud_msg(a["points"], ns),
                "plan": path_msg(a["plan"], ns),
                "gt": path_msg(a["gt"], ns),
            }
            if a.get("goal") is not None:
                msgs["goal"] = goal_marker(a["goal"], ns)
            if a.get("anchor_pose") is not None:
                msgs["tf"] = anchor_tf(a["anchor_pose"], ns)
            for key in ("tf", "cloud", "plan", "gt", "goal"):
                if key in msgs:
                    data = bytes(store.serialize_cdr(msgs[key], kinds[key]))
                    w.add_message(chans[key], log_time=ns, data=data, publish_time=ns, sequence=seq)
        w.finish()


def plan(
    ckpt: Path,
    shards: Path | None,
    ids: Sequence[str],
    out: Path,
    cfg: EvalConfig,
    mcfg: MetricsConfig,
    png: Path | None = None,
    extracts: Sequence[Path] = (),
    extract_cfg: ExtractSampleConfig | None = None,
) -> list[dict[str, Any]]:
    """Plan dataset samples (``shards`` + ``ids``) or the anchors of extract folders with
    checkpoint ``ckpt``; write the .mcap (and a PNG)."""
    if not extracts and (shards is None or not ids):
        raise DataError("nothing to plan; pass --dataset SHARDS --samples ID,ID or --extract DIR")
    if not extracts and shards is not None and not Path(shards).is_dir():
        raise DataNotFoundError(f"{shards}: shards directory not found; pass the dataset folder")
    device = resolve_device(cfg.device)
    if cfg.threads > 0 and device.type == "cpu":
        torch.set_num_threads(cfg.threads)
    planner, meta = planner_from_checkpoint(ckpt, device)
    if cfg.refine:  # bend the plans away from each sample's own obstacle points
        from drift.models.reference import Refined

        planner = Refined(planner, cfg.refinement)
    dcfg = data_config_for(meta, mcfg)
    if extracts:
        from pipeline.io.extracted import SCANS

        # an extract/<bag_id>/ folder, or a root of them (as register and label take)
        folders = [
            f
            for e in map(Path, extracts)
            for f in (
                [e] if (e / SCANS).is_file() or not e.is_dir()
                else sorted(p for p in e.iterdir() if (p / SCANS).is_file()) or [e]
            )
        ]  # fmt: skip
        rows = [r for e in folders for r in samples_from_extract(e, extract_cfg, dcfg)]
    elif shards is not None:
        rows = [ds[i] for ds, i in find_samples(shards, ids, dcfg)]
    else:  # unreachable: checked above
        rows = []
    batch, sids = collate_with_ids(rows)
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    with torch.no_grad():
        pred = (
            planner.sample(
                batch_to(batch, device), sampler=cfg.sampler, steps=cfg.steps, generator=gen
            )
            .cpu()
            .numpy()
        )
    anchors = [
        {
            "sample_id": sid,
            "stamp_ns": r["stamp_ns"],
            "points": r["points"],
            "obstacles": r["obstacles"],
            "plan": p,
            "gt": r["traj"],
            "goal": r["goal"],
            "anchor_pose": r.get("anchor_pose"),
        }
        for sid, r, p in zip(sids, rows, pred, strict=True)
    ]
    write_mcap(out, anchors)
    if png is not None:
        res = {
            "ids": sids,
            "points": [a["points"] for a in anchors],
            "obst": [a["obstacles"] for a in anchors],
            "gt": np.stack([a["gt"] for a in anchors]),
            "pred": pred,
            "goal": np.stack([a["goal"] for a in anchors]),
        }
        plot_grid(res, Path(png), len(anchors), f"{meta.get('model')} plans")
    return anchors
