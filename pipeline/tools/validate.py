"""``drift-data validate``: check a dataset folder against the data contract.

Each check adds one line per (file, problem) to a :class:`ValidationReport`; the
command prints them and exits 8 when there is any. The checks read one shard at a
time, so memory stays bounded by the largest shard.

Beyond the data contract, a dataset must be able to compare planners (DESIGN §9): an
empty train or test split, a test split of fewer than
:attr:`AdequacySettings.min_test_places` places, or one without a single sample whose
straight line to the goal collides, is a problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.config import from_section
from pipeline.errors import PipelineError
from pipeline.mining.metrics import CRITERIA, ChallengeThresholds, Mode
from pipeline.shards.adequacy import (
    ADEQUACY_KEY,
    PLACE_M,
    AdequacyAccumulator,
    add_table,
    label_lookup,
)
from pipeline.shards.info import (
    STAT_FEATURES,
    DatasetInfo,
    StatsAccumulator,
    load_adequacy,
    load_stats,
)
from pipeline.shards.layout import (
    CHALLENGE,
    INFO_PATH,
    MIN_TEST_PLACES,
    REBUILD,
    SPLITS,
    STATS_PATH,
    STATS_SPLIT,
)
from pipeline.shards.reader import table_arrays
from pipeline.tools import dataset as ds
from schemas import SchemaVersionError, check_version, spec

if TYPE_CHECKING:
    from pathlib import Path

    from drift.metrics import MetricsConfig

HORIZON = 16
MAX_ARC_M = 15.0  # DESIGN §4: labels are cut at 15 m of arc
N_FRAMES = 3  # DESIGN §3: the last C_l = 3 scans
DEFAULT_BLOCK_M = 50.0  # DESIGN §4: split.block_m
# Relative slack on arc lengths and on the even spacing of resampled waypoints.
SPACING_TOL = 0.05
# A "jump": a chord longer than this many times the path's median chord. Waypoints evenly
# spaced by arc length have chords up to the arc step and shorter ones across bends, so a
# winding path (an A* label weaving through clutter, a driven path with a reversal)
# legitimately has chords well below its mean; only a chord far above the typical one
# means a waypoint out of place.
JUMP_RATIO = 2.0
# An absolute slack (m) for float32 rounding of waypoint coordinates.
SPACING_ATOL_M = 1e-3
GOAL_ATOL_M = 1e-3
# stats.json is recomputed in float64; float32 storage and summation order stay well inside.
STATS_RTOL = 1e-4
STATS_ATOL = 1e-5
MAX_ROWS_LISTED = 5
NO_BLOCK = -1
#: a note when one bag holds more than this share of the test places (DESIGN §9)
MAX_BAG_SHARE = 0.6
#: what to change when the test split is too small to rank planners
MORE_PLACES = (
    "drive longer or more routes, lower split.block_m (more, smaller test blocks), or add worlds"
)
EMPTY_FIX = {
    "test": "raise split.test_fraction or lower split.block_m (with split.by: bag, list "
    "split.test_bags)",
    "train": "lower split.test_fraction or set split.ensure_both: true",
}

# Fixed-size float list columns and their lengths.
FIXED_LISTS: dict[str, int] = {
    "vel_hist": 20,
    "goal_far": 2,
    "goal_local": 2,
    "traj_gt": 32,
    "traj_expert": 32,
    "expert_dt": 16,
}
SCALAR_FLOATS: tuple[str, ...] = ("width_m", "clutter", "expert_jerk", "length_ratio")


@dataclass
class ValidationReport:
    """What ``validate`` found: problems (fail), notes (checks that could not run)."""

    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    rows: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


def _rows(mask: np.ndarray) -> str:
    idx = np.flatnonzero(mask)
    shown = ", ".join(str(i) for i in idx[:MAX_ROWS_LISTED])
    more = f" and {len(idx) - MAX_ROWS_LISTED} more" if len(idx) > MAX_ROWS_LISTED else ""
    return f"{len(idx)} row(s) (rows {shown}{more})"


@dataclass(frozen=True)
class SplitSettings:
    """How the split was made, for the disjointness check.

    Attributes:
        by: ``block`` or ``bag``; None: info.json ``split.by``, else ``block``.
        block_m: block size; None: info.json ``split.block_m``, else 50 m.
        labels: a ``labels/`` root whose ``<bag_id>/labels.parquet`` give each sample's
            ``anchor_pose`` when the shards lack the anchor columns.
        fallback: ``by``/``block_m`` used when neither the field nor info.json has one
            (the ``split`` section of params.yaml).
    """

    by: str | None = None
    block_m: float | None = None
    labels: Path | None = None
    fallback: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class AdequacySettings:
    """The bar a dataset must clear to compare planners (DESIGN §9).

    Attributes:
        min_test_places: fewest distinct places (1 m cells of the anchor position, per
            bag) the test split may hold (``--min-test-places``; default 100). Lower
            it only for a small test dataset.
        min_test_line_hits: fewest test samples whose straight line to ``goal_local``
            collides (the §6 test); without any, avoidance cannot show.
        metrics: the metric constants the collisions are scored by (params ``metrics``).
    """

    min_test_places: int = MIN_TEST_PLACES
    min_test_line_hits: int = 1
    metrics: MetricsConfig | None = None


class _Validator:
    def __init__(
        self,
        root: Path,
        thresholds: ChallengeThresholds,
        split: SplitSettings,
        adequacy: AdequacySettings,
    ) -> None:
        self.root = root
        self.th = thresholds
        self.split = split
        self.bar = adequacy
        self.label_poses = label_lookup(split.labels) if split.labels is not None else None
        self.adequacy = AdequacyAccumulator(adequacy.metrics)
        self.test_posed = True
        self.report = ValidationReport()
        self.schema = spec(ds.SAMPLES).schema
        self.stats = StatsAccumulator(STAT_FEATURES)
        self.anchors: dict[str, list[np.ndarray]] = {}
        self.ids: dict[str, set[str]] = {}
        self.bags: dict[str, set[str]] = {}
        self.anchor_bags: dict[str, list[np.ndarray]] = {}
        self.train_paths: list[np.ndarray] = []
        self.have_anchor = True
        self.challenge_metrics: dict[str, list[np.ndarray]] = {}
        self.challenge_record: dict[str, Any] = {}

    def problem(self, msg: str) -> None:
        self.report.problems.append(msg)

    # --- per file -------------------------------------------------------------------
    def check_file(self, split: str, path: Path) -> None:
        where = f"{split}/{path.name}"
        try:
            pf = pq.ParquetFile(path)
        except (OSError, pa.ArrowException) as err:
            self.problem(f"{where}: not a readable Parquet file ({err})")
            return
        try:
            check_version(ds.SAMPLES, pf.schema_arrow.metadata, where)
        except SchemaVersionError as err:
            self.problem(str(err))
            return
        table = pf.read()
        self.report.rows[split] = self.report.rows.get(split, 0) + table.num_rows
        if not self.check_schema(where, table):
            return
        self.check_identity(split, where, table)
        self.check_values(where, table)
        self.check_shapes(where, table)
        self.check_waypoints(where, table)
        self.collect(split, table, where)

    def check_schema(self, where: str, table: pa.Table) -> bool:
        """Columns and types; False when a column is so wrong that value checks cannot run."""
        fatal = False
        names = set(table.column_names)
        for f in self.schema:
            if f.name not in names:
                self.problem(f"{where}: column '{f.name}' is missing")
                fatal = True
                continue
            found = table.schema.field(f.name).type
            if not found.equals(f.type):
                self.problem(f"{where}: column '{f.name}' has type {found}, expected {f.type}")
                width = FIXED_LISTS.get(f.name)
                if width is not None and (pa.types.is_list(found) or pa.types.is_large_list(found)):
                    lengths = pc.list_value_length(table.column(f.name)).to_numpy(
                        zero_copy_only=False
                    )
                    bad = np.nan_to_num(lengths.astype(np.float64), nan=width) != width
                    if bad.any():
                        self.problem(
                            f"{where}: '{f.name}' has a length other than {width} in {_rows(bad)}"
                        )
                fatal = True
            elif not f.nullable and table.column(f.name).null_count:
                mask = table.column(f.name).is_null().to_numpy(zero_copy_only=False)
                self.problem(f"{where}: '{f.name}' is null in {_rows(mask)}")
        extra = names - {f.name for f in self.schema} - set(ds.ANCHOR_COLUMNS)
        if extra:
            self.problem(f"{where}: unexpected columns {sorted(extra)}")
        return not fatal

    def check_identity(self, split: str, where: str, table: pa.Table) -> None:
        splits = table.column("split").to_numpy(zero_copy_only=False)
        bad = splits != split
        if bad.any():
            self.problem(f"{where}: 'split' is not '{split}' in {_rows(bad)}")
        ids = table.column("sample_id").to_pylist()
        seen = self.ids.setdefault(split, set())
        dup = [i for i in ids if i in seen]
        if len(set(ids)) != len(ids) or dup:
            self.problem(f"{where}: duplicate sample_id values in split '{split}'")
        seen.update(ids)
        self.bags.setdefault(split, set()).update(table.column("bag_id").to_pylist())

    def check_values(self, where: str, table: pa.Table) -> None:
        for name in (*FIXED_LISTS, "lidar_xyz", *SCALAR_FLOATS):
            col = table.column(name).combine_chunks()
            if name in SCALAR_FLOATS:
                vals = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)
                bad = col.is_valid().to_numpy(zero_copy_only=False) & ~np.isfinite(vals)
            else:
                flat = np.asarray(
                    pc.list_flatten(col).to_numpy(zero_copy_only=False), dtype=np.float64
                )
                parents = pc.list_parent_indices(col).to_numpy(zero_copy_only=False)
                bad = np.zeros(len(col), dtype=bool)
                bad[parents[~np.isfinite(flat)]] = True
            if bad.any():
                self.problem(f"{where}: '{name}' holds NaN or inf in {_rows(bad)}")
        has_expert = table.column("traj_expert").is_valid().to_numpy(zero_copy_only=False)
        has_dt = table.column("expert_dt").is_valid().to_numpy(zero_copy_only=False)
        if (has_expert != has_dt).any():
            self.problem(
                f"{where}: 'traj_expert' and 'expert_dt' are not null together in "
                f"{_rows(has_expert != has_dt)}"
            )

    def check_shapes(self, where: str, table: pa.Table) -> None:
        n_xyz = pc.list_value_length(table.column("lidar_xyz")).to_numpy(zero_copy_only=False)
        n_frame = pc.list_value_length(table.column("lidar_frame")).to_numpy(zero_copy_only=False)
        bad = (n_xyz % 3 != 0) | (n_xyz // 3 != n_frame)
        if bad.any():
            self.problem(
                f"{where}: 'lidar_xyz' is not 3 x len('lidar_frame') values in {_rows(bad)}"
            )
        empty = n_frame == 0
        if empty.any():
            self.problem(f"{where}: no LiDAR points in {_rows(empty)}")
        frame_col = table.column("lidar_frame").combine_chunks()
        frames = pc.list_flatten(frame_col).to_numpy(zero_copy_only=False)
        parents = pc.list_parent_indices(frame_col).to_numpy(zero_copy_only=False)
        bad = np.zeros(table.num_rows, dtype=bool)
        bad[parents[frames >= N_FRAMES]] = True
        if bad.any():
            self.problem(f"{where}: 'lidar_frame' outside 0..{N_FRAMES - 1} in {_rows(bad)}")

    def _check_path(self, where: str, name: str, xy: np.ndarray) -> None:
        valid = np.isfinite(xy).all(axis=(1, 2))
        path = np.concatenate([np.zeros((len(xy), 1, 2)), xy], axis=1)
        seg = np.linalg.norm(np.diff(path, axis=1), axis=2)
        arc = seg.sum(axis=1)
        long = valid & (arc > MAX_ARC_M * (1 + SPACING_TOL) + SPACING_ATOL_M)
        if long.any():
            self.problem(
                f"{where}: '{name}' is longer than {MAX_ARC_M:g} m of arc in {_rows(long)}"
            )
        # resampled evenly by arc length: no chord exceeds the arc step (at most the 15 m
        # cut / 16), and none stands far above the path's typical chord
        step_cap = MAX_ARC_M / HORIZON * (1 + SPACING_TOL) + SPACING_ATOL_M
        typical = np.median(seg, axis=1) * JUMP_RATIO + SPACING_ATOL_M
        jump = valid & ((seg.max(axis=1) > step_cap) | (seg.max(axis=1) > typical))
        if jump.any():
            self.problem(
                f"{where}: '{name}' waypoints are not evenly spaced by arc length (a jump) "
                f"in {_rows(jump)}"
            )

    def check_waypoints(self, where: str, table: pa.Table) -> None:
        gt = ds.fixed_column(table, "traj_gt", 2 * HORIZON).reshape(-1, HORIZON, 2)
        self._check_path(where, "traj_gt", gt)
        expert = ds.fixed_column(table, "traj_expert", 2 * HORIZON).reshape(-1, HORIZON, 2)
        has = np.isfinite(expert).all(axis=(1, 2))
        self._check_path(where, "traj_expert", np.where(has[:, None, None], expert, 0.0))
        goal = ds.fixed_column(table, "goal_local", 2)
        off = np.linalg.norm(goal - gt[:, -1], axis=1) > GOAL_ATOL_M
        if off.any():
            self.problem(
                f"{where}: 'goal_local' is not the last 'traj_gt' waypoint in {_rows(off)}"
            )
        dt = ds.fixed_column(table, "expert_dt", HORIZON)
        has_dt = np.isfinite(dt).all(axis=1)
        bad = has_dt & ((dt[:, 0] < 0) | (np.diff(dt, axis=1) < 0).any(axis=1))
        if bad.any():
            self.problem(f"{where}: 'expert_dt' is negative or decreasing in {_rows(bad)}")

    def _anchor_pose(self, where: str, table: pa.Table) -> np.ndarray | None:
        """(rows, 3) anchor poses from the shard's columns or the labels; None if neither."""
        if all(c in table.column_names for c in ds.ANCHOR_COLUMNS):
            return np.stack([ds.float_column(table, c) for c in ds.ANCHOR_COLUMNS], axis=1)
        if self.label_poses is None:
            return None
        ids, poses, _ = self.label_poses
        sid = np.asarray(table.column("sample_id").to_pylist(), dtype=str)
        at = np.clip(np.searchsorted(ids, sid), 0, max(len(ids) - 1, 0))
        found = (ids[at] == sid) if len(ids) else np.zeros(len(sid), dtype=bool)
        if not found.all():
            self.problem(f"{where}: no label in {self.split.labels} for {_rows(~found)}")
        out = np.full((len(sid), 3), np.nan)
        out[found] = poses[at[found]]
        return out

    def collect(self, split: str, table: pa.Table, where: str) -> None:
        if split == CHALLENGE:
            for m in SCALAR_FLOATS:
                self.challenge_metrics.setdefault(m, []).append(ds.float_column(table, m))
        if split not in ("train", "test"):
            return
        pose = self._anchor_pose(where, table)
        n_xyz = pc.list_value_length(table.column("lidar_xyz")).to_numpy(zero_copy_only=False)
        if split == "test" and not (n_xyz % 3).any():  # else check_shapes has a problem
            self.test_posed &= pose is not None and bool(np.isfinite(pose[:, :2]).all())
            add_table(self.adequacy, split, table, anchor_pose=pose)
        if pose is not None:
            self.anchors.setdefault(split, []).append(pose)
            self.anchor_bags.setdefault(split, []).append(
                np.asarray(table.column("bag_id").to_pylist(), dtype=object)
            )
            if split == "train":
                gt = ds.fixed_column(table, "traj_gt", 2 * HORIZON).reshape(-1, HORIZON, 2)
                c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])
                world = np.stack(
                    [
                        pose[:, :1] + c * gt[..., 0] - s * gt[..., 1],
                        pose[:, 1:2] + s * gt[..., 0] + c * gt[..., 1],
                    ],
                    axis=-1,
                )
                self.train_paths.append(world)
        else:
            self.have_anchor = False
        if split == STATS_SPLIT:
            # the same arrays the shard stage feeds its accumulator
            arrays = table_arrays(table.select(list(STAT_FEATURES)))
            for name in STAT_FEATURES:
                value = arrays[name]
                if name == "lidar_xyz":
                    value = np.concatenate(value) if value else np.zeros((0, 3))
                self.stats.update(name, np.asarray(value, dtype=np.float64))

    # --- dataset level --------------------------------------------------------------
    def check_info(self, raw: dict[str, Any]) -> None:
        where = INFO_PATH
        try:
            info = DatasetInfo.from_dict(raw, where)
        except PipelineError as err:
            self.problem(str(err))
            return
        for split in SPLITS:
            found = self.report.rows.get(split, 0)
            listed = info.counts.get(split)
            if split == CHALLENGE and listed is None and self.challenge_record:
                # mined inside a DVC pipeline: the count lives in challenge/info.json
                listed = self.challenge_record.get("count")
            if listed is None and found == 0:
                continue
            if listed != found:
                self.problem(f"{where}: counts.{split} is {listed}, the shards hold {found} rows")
            on_disk = [f"{split}/{p.name}" for p in ds.split_files(self.root, split)]
            if split in info.shards and sorted(info.shards[split]) != on_disk:
                self.problem(
                    f"{where}: shards.{split} lists {sorted(info.shards[split])}, "
                    f"the folder holds {on_disk}"
                )
            size = sum((self.root / f).stat().st_size for f in on_disk)
            if split in info.bytes and info.bytes[split] != size:
                self.problem(
                    f"{where}: bytes.{split} is {info.bytes[split]}, the shards take {size}: "
                    f"they were rewritten after '{REBUILD}' made them"
                )
        seen = set().union(*self.bags.values()) if self.bags else set()
        unknown = seen - set(info.bag_ids)
        if unknown:
            self.problem(f"{where}: bag_ids lacks {sorted(unknown)} found in the shards")
        samples = spec(ds.SAMPLES)
        if info.schema_version.split(".")[0] != samples.version.split(".")[0]:
            self.problem(
                f"{where}: schema_version {info.schema_version} is incompatible with "
                f"{samples.version}; rebuild with '{samples.rebuild}'"
            )

    def _setting(self, info: dict[str, Any], key: str, default: Any) -> Any:
        explicit = getattr(self.split, key)
        if explicit is not None:
            return explicit
        split_info = info.get("split")
        if isinstance(split_info, dict) and split_info.get(key) is not None:
            return split_info[key]
        return self.split.fallback.get(key, default)

    def check_split(self, info: dict[str, Any]) -> None:
        train_bags, test_bags = self.bags.get("train", set()), self.bags.get("test", set())
        if self._setting(info, "by", "block") == "bag":
            both = train_bags & test_bags
            if both:
                self.problem(f"the split is by bag, but bags {sorted(both)} are in train and test")
            return
        if not self.have_anchor:
            self.report.notes.append(
                "spatial split not checked: the shards lack the anchor's map pose "
                f"(columns {', '.join(ds.ANCHOR_COLUMNS)}); pass --labels LABELS_DIR"
            )
            return
        if "train" not in self.anchors or "test" not in self.anchors:
            return
        block = float(self._setting(info, "block_m", DEFAULT_BLOCK_M))
        bag_rows = {k: np.concatenate(self.anchor_bags[k]) for k in ("train", "test")}
        _, codes = np.unique(
            np.concatenate([bag_rows["train"], bag_rows["test"]]).astype(str), return_inverse=True
        )
        n_train = len(bag_rows["train"])
        train_bag, test_bag = codes[:n_train], codes[n_train:]
        train_pose = np.concatenate(self.anchors["train"])
        test_pose = np.concatenate(self.anchors["test"])
        test_keys = np.setdiff1d(_block_keys(test_bag, test_pose[:, :2], block), [NO_BLOCK])
        inside = np.asarray(np.isin(_block_keys(train_bag, train_pose[:, :2], block), test_keys))
        if inside.any():
            self.problem(
                f"train anchors lie in test blocks ({block:g} m) in {_rows(inside)} of train"
            )
        paths = np.concatenate(self.train_paths)
        path_keys = _block_keys(np.repeat(train_bag[:, None], HORIZON, axis=1), paths, block)
        enters = np.asarray(np.isin(path_keys, test_keys).any(axis=1))
        if enters.any():
            self.problem(f"train labels enter test blocks in {_rows(enters)} of train")

    def check_challenge(self) -> None:
        ch, test = self.ids.get(CHALLENGE), self.ids.get("test")
        if ch is None:
            return
        record = self.challenge_record
        source = str(record.get("source_split", "test")) if record else "test"
        extra = ch - (self.ids.get(source) or test or set())
        if extra:
            self.problem(f"challenge/: {len(extra)} sample_id(s) not in the {source} split")
        if not record or not self.challenge_metrics:
            return
        where = f"{CHALLENGE}/{ds.SUBSET_RECORD}"
        try:
            thresholds = {k: float(v) for k, v in dict(record.get("thresholds") or {}).items()}
            rule = from_section(
                ChallengeThresholds, thresholds, mode=str(record.get("mode", Mode.ANY.value))
            )
        except (PipelineError, TypeError, ValueError) as err:
            self.problem(f"{where}: unreadable thresholds or mode ({err})")
            return
        values = {m: np.concatenate(v) for m, v in self.challenge_metrics.items()}
        fired = []
        for c in CRITERIA:
            v = values[c.metric]
            thr = rule.threshold(c.metric)
            with np.errstate(invalid="ignore"):  # null (NaN) never fires
                fired.append(v < thr if c.op == "<" else v > thr)
        stack = np.stack(fired)
        meets = np.asarray(stack.any(axis=0) if rule.mode == Mode.ANY else stack.all(axis=0))
        if not meets.all():
            self.problem(
                f"challenge/: {_rows(~meets)} do not meet the recorded rule "
                f"(mode {rule.mode}, thresholds {record.get('thresholds')})"
            )

    def check_stats(self) -> None:
        where = STATS_PATH
        if STATS_SPLIT not in self.report.rows:
            self.report.notes.append(f"{where}: not compared, no {STATS_SPLIT} split")
            return
        try:
            listed = load_stats(self.root / STATS_PATH)
        except PipelineError as err:
            self.problem(str(err))
            return
        for name, mine in self.stats.result().items():
            theirs = listed.get(name)
            if theirs is None:
                self.problem(f"{where}: no entry for '{name}'")
                continue
            scale = np.maximum(np.abs(np.asarray(mine.min)), np.abs(np.asarray(mine.max)))
            scale = np.nan_to_num(scale)
            for key in ("mean", "std", "min", "max"):
                a = np.asarray(getattr(theirs, key), dtype=np.float64)
                b = np.asarray(getattr(mine, key), dtype=np.float64)
                if a.shape != b.shape:
                    self.problem(
                        f"{where}: {name}.{key} has {a.size} channel(s), the data has {b.size}"
                    )
                    break
                close = np.allclose(
                    a,
                    b,
                    rtol=STATS_RTOL,
                    atol=STATS_ATOL * (1 + float(scale.max())),
                    equal_nan=True,
                )
                if not close:
                    self.problem(
                        f"{where}: {name}.{key} is {np.round(a, 6).tolist()}, the "
                        f"{STATS_SPLIT} shards give {np.round(b, 6).tolist()}"
                    )
            if theirs.count != mine.count:
                self.problem(
                    f"{where}: {name}.count is {theirs.count}, the {STATS_SPLIT} shards give "
                    f"{mine.count}"
                )

    def check_adequacy(self) -> None:
        """Empty splits, too few test places, no line-hit test sample (DESIGN §9)."""
        for name in ("train", "test"):
            if not self.report.rows.get(name):
                self.problem(
                    f"{name}/: the {name} split is empty; {EMPTY_FIX[name]} in params.yaml, "
                    "then re-run 'drift-data label' and 'drift-data shard'"
                )
        if not self.report.rows.get("test"):
            return
        mine = self.adequacy.result(["test"])["splits"]["test"]
        if mine["samples"] != self.report.rows["test"]:
            return  # some test shard could not be read; that is already a problem
        stored = self._stored_adequacy()
        places, source = mine["places"], "the test shards"
        if places is None and isinstance(stored, dict):
            places, source = stored.get("places"), f"{STATS_PATH} {ADEQUACY_KEY}"
        if places is None:
            self.report.notes.append(
                "test places not counted: the shards lack the anchor's map pose (columns "
                f"{', '.join(ds.ANCHOR_COLUMNS)}) and {STATS_PATH} has no {ADEQUACY_KEY}; "
                "pass --labels LABELS_DIR"
            )
        elif int(places) < self.bar.min_test_places:
            self.problem(
                f"test split holds {places} places ({PLACE_M:g} m cells of the anchor per bag, "
                f"from {source}), under the minimum of {self.bar.min_test_places}: "
                f"{MORE_PLACES} (--min-test-places lowers the bar for a small test dataset)"
            )
        hits = int(mine["line"]["hits"])
        if hits < self.bar.min_test_line_hits:
            self.problem(
                f"test split has {hits} line-hit sample(s) (the straight line to goal_local "
                f"collides in {hits} of {mine['samples']}), under the minimum of "
                f"{self.bar.min_test_line_hits}: it cannot show avoidance; drive closer to "
                "obstacles or through clutter, add worlds with obstacles near the route, or "
                "lower split.block_m"
            )
        top = mine["largest_bag"]
        share = top["places_share"] if top else None
        if share is not None and mine["bags"] > 1 and share > MAX_BAG_SHARE:
            self.report.notes.append(
                f"test split: bag {top['bag_id']} holds {100 * share:.0f} % of the test places "
                f"(over {100 * MAX_BAG_SHARE:.0f} %); the ranking leans on one world"
            )
        if isinstance(stored, dict):
            self._compare_stored(stored, mine)

    def _stored_adequacy(self) -> dict[str, Any] | None:
        """The test entry of stats.json's adequacy record (None, with a note, if absent)."""
        try:
            record = load_adequacy(self.root / STATS_PATH)
        except PipelineError:
            return None  # check_stats reports an unreadable stats.json
        if record is None:
            self.report.notes.append(
                f"{STATS_PATH}: no {ADEQUACY_KEY} record (DESIGN §9); rebuild with '{REBUILD}' "
                "to record it"
            )
            return None
        entry = dict(record.get("splits") or {}).get("test")
        return entry if isinstance(entry, dict) else None

    def _compare_stored(self, stored: dict[str, Any], mine: dict[str, Any]) -> None:
        keys: list[tuple[str, Any, Any]] = [
            ("samples", stored.get("samples"), mine["samples"]),
            ("anchors", stored.get("anchors"), mine["anchors"]),
            ("line.hits", dict(stored.get("line") or {}).get("hits"), mine["line"]["hits"]),
        ]
        if mine["places"] is not None and self.test_posed:
            keys.append(("places", stored.get("places"), mine["places"]))
        for key, theirs, ours in keys:
            if theirs != ours:
                self.problem(
                    f"{STATS_PATH}: {ADEQUACY_KEY}.splits.test.{key} is {theirs}, the test "
                    f"shards give {ours}; rebuild with '{REBUILD}'"
                )


def validate_dataset(
    root: Path,
    thresholds: ChallengeThresholds | None = None,
    split: SplitSettings | None = None,
    adequacy: AdequacySettings | None = None,
) -> ValidationReport:
    """Check every shard and the meta files of a dataset.

    Args:
        root: the dataset folder.
        thresholds: the challenge section (the rule the challenge split must meet).
        split: how the split was made (defaults from info.json, else blocks of 50 m).
        adequacy: the bar for comparing planners (default: 100 test places, 1 line hit).

    Returns:
        The report; ``report.ok`` is False when anything is wrong.
    """
    root = ds.require_dataset(root)
    v = _Validator(
        root,
        thresholds or ChallengeThresholds(),
        split or SplitSettings(),
        adequacy or AdequacySettings(),
    )
    info: dict[str, Any] = {}
    try:
        info = ds.read_json(root / INFO_PATH)
    except PipelineError as err:  # a missing or unreadable info.json is a finding
        v.problem(str(err))
    record_path = root / CHALLENGE / ds.SUBSET_RECORD
    if record_path.is_file():
        try:
            v.challenge_record = ds.read_json(record_path)
        except PipelineError as err:
            v.problem(str(err))
    elif isinstance(info.get(CHALLENGE), dict):
        v.challenge_record = dict(info[CHALLENGE])
    any_split = False
    for name in SPLITS:
        files = ds.split_files(root, name)
        any_split |= bool(files)
        for path in files:
            v.check_file(name, path)
    if not any_split:
        v.problem(f"{root}: no shards in any of {', '.join(SPLITS)}")
    if info:
        v.check_info(info)
    v.check_split(info)
    v.check_challenge()
    v.check_stats()
    if any_split:
        v.check_adequacy()
    return v.report


def _block_keys(bag: np.ndarray, xy: np.ndarray, block_m: float) -> np.ndarray:
    """One int64 key per (bag, block column, block row); blocks are per bag (its own map).

    A point without a finite position gets ``NO_BLOCK``, which is never a test block.
    """
    finite = np.isfinite(xy).all(axis=-1)
    k = np.floor(np.where(finite[..., None], xy, 0.0) / block_m).astype(np.int64) + (1 << 20)
    keys = (bag.astype(np.int64) << 42) | (k[..., 0] << 21) | k[..., 1]
    return np.where(finite, keys, NO_BLOCK)
