"""Procedural outdoor worlds on a 2.5-D grid.

A world is a smooth heightfield plus, per 0.1 m cell, one obstacle interval
``[lo, hi]`` in metres above the local ground (``hi == 0``: no obstacle). One
interval per cell is enough for everything placed here: trunks and walls start
at the ground, canopies, lintels and roofs float above it. Arrays are indexed
``[iy, ix]`` with the cell centre at ``origin + (ix + 0.5, iy + 0.5) * res``,
the same convention as :mod:`pipeline.grids.occupancy_map`.

The world is cut into square tiles; each tile holds one feature class (open
field, tree grove, scattered rocks and bushes, a cluttered patch with a lane
through it, a narrow passage in a long wall, a building with doorways, garden
walls) and a list of gate waypoints that the teleoperated route passes through.

Everything about a world's layout is drawn from its own seed (the dataset seed and
the world index): which classes fill the tiles and where they sit, each tile's
orientation, the per-world object densities and the terrain. Only the start is
fixed in kind: the drive starts in an open field, and the tiles with the challenge
situations (building, corridor, clutter) lie within two tiles of it so that even a
short drive reaches them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipeline.sim.config import SimConfig


class Material:
    """Surface classes; the LiDAR maps each to a reflectivity."""

    GROUND = 0
    TRUNK = 1
    FOLIAGE = 2
    ROCK = 3
    BUSH = 4
    WALL = 5
    BUILDING = 6


# Every feature class a world must contain (the tests check each is present).
FEATURE_CLASSES: tuple[str, ...] = (
    "open",
    "building",
    "corridor",
    "clutter",
    "grove",
    "walls",
    "scatter",
)
# Extra tiles beyond the required ones are drawn from these.
_FILL_CLASSES: tuple[str, ...] = ("open", "grove", "scatter", "clutter", "walls", "corridor")

WALL_THICKNESS_M = 0.3
GATE_CLEAR_M = 1.6  # no scattered object within this distance of a gate waypoint


@dataclass(frozen=True)
class Passage:
    """A narrow gap the route passes through (corridor or doorway)."""

    kind: str  # "corridor" or "doorway"
    center: tuple[float, float]
    width_m: float
    axis: tuple[float, float]  # unit vector along the direction of travel


@dataclass
class World:
    """A generated world; see the module docstring for the grid convention."""

    origin: np.ndarray
    resolution: float
    ground: np.ndarray  # float32 (H, W), metres
    lo: np.ndarray  # float32 (H, W), obstacle bottom above ground
    hi: np.ndarray  # float32 (H, W), obstacle top above ground; 0 = none
    material: np.ndarray  # uint8 (H, W)
    # tile i: its class, gate waypoints (in order of one pass), and (row, col) in the
    # world's tile grid; tile 0 is the open field the drive starts in
    tiles: list[str] = field(default_factory=list)
    gates: list[list[tuple[float, float]]] = field(default_factory=list)
    tile_cells: list[tuple[int, int]] = field(default_factory=list)
    passages: list[Passage] = field(default_factory=list)
    clutter_lanes: list[list[tuple[float, float]]] = field(default_factory=list)
    open_fields: list[tuple[float, float, float, float]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.ground.shape[0]), int(self.ground.shape[1]))

    def obstacle(self) -> np.ndarray:
        """Cells that hold an obstacle at any height (what a LiDAR ray can hit)."""
        return self.hi > 0

    def blocked(self, band_low: float, band_high: float) -> np.ndarray:
        """Cells whose obstacle overlaps the robot's height band above the ground."""
        return (self.hi > band_low) & (self.lo < band_high)

    def cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(…, 2) world xy -> clipped integer (iy, ix)."""
        ij = np.floor((np.asarray(xy, dtype=np.float64) - self.origin) / self.resolution)
        h, w = self.shape
        ix = np.clip(ij[..., 0].astype(np.int64), 0, w - 1)
        iy = np.clip(ij[..., 1].astype(np.int64), 0, h - 1)
        return iy, ix

    def ground_at(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear ground height at (…, 2) world xy."""
        p = (np.asarray(xy, dtype=np.float64) - self.origin) / self.resolution - 0.5
        h, w = self.shape
        x0 = np.clip(np.floor(p[..., 0]), 0, w - 2)
        y0 = np.clip(np.floor(p[..., 1]), 0, h - 2)
        fx = np.clip(p[..., 0] - x0, 0.0, 1.0)
        fy = np.clip(p[..., 1] - y0, 0.0, 1.0)
        ix, iy = x0.astype(np.int64), y0.astype(np.int64)
        g = self.ground
        top = g[iy, ix] * (1 - fx) + g[iy, ix + 1] * fx
        bot = g[iy + 1, ix] * (1 - fx) + g[iy + 1, ix + 1] * fx
        return np.asarray(top * (1 - fy) + bot * fy, dtype=np.float64)


class _Canvas:
    """Rasterizes primitives into a world's obstacle layers (union of intervals)."""

    def __init__(self, world: World) -> None:
        self.w = world
        self.res = world.resolution
        h, w = world.shape
        self.xc = world.origin[0] + (np.arange(w) + 0.5) * self.res
        self.yc = world.origin[1] + (np.arange(h) + 0.5) * self.res

    def _window(
        self, xmin: float, xmax: float, ymin: float, ymax: float
    ) -> tuple[slice, slice, np.ndarray, np.ndarray] | None:
        h, w = self.w.shape
        # keep a one-cell free border so clipped lookups outside the world read "free"
        i0 = max(int(np.floor((xmin - self.w.origin[0]) / self.res)), 1)
        i1 = min(int(np.ceil((xmax - self.w.origin[0]) / self.res)) + 1, w - 1)
        j0 = max(int(np.floor((ymin - self.w.origin[1]) / self.res)), 1)
        j1 = min(int(np.ceil((ymax - self.w.origin[1]) / self.res)) + 1, h - 1)
        if i1 <= i0 or j1 <= j0:
            return None
        return slice(j0, j1), slice(i0, i1), self.xc[i0:i1][None, :], self.yc[j0:j1][:, None]

    def _paint(
        self, sy: slice, sx: slice, mask: np.ndarray, lo: float, hi: float, mat: int
    ) -> None:
        lo_w, hi_w, mat_w = self.w.lo[sy, sx], self.w.hi[sy, sx], self.w.material[sy, sx]
        existing = hi_w > 0
        lo_w[mask] = np.where(existing[mask], np.minimum(lo_w[mask], lo), lo)
        hi_w[mask] = np.maximum(hi_w[mask], hi)
        mat_w[mask] = mat

    def disc(self, cx: float, cy: float, r: float, lo: float, hi: float, mat: int) -> None:
        win = self._window(cx - r, cx + r, cy - r, cy + r)
        if win is None:
            return
        sy, sx, xs, ys = win
        self._paint(sy, sx, (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r, lo, hi, mat)

    def segment(
        self,
        p0: tuple[float, float],
        p1: tuple[float, float],
        thickness: float,
        lo: float,
        hi: float,
        mat: int,
    ) -> None:
        half = thickness / 2
        win = self._window(
            min(p0[0], p1[0]) - half,
            max(p0[0], p1[0]) + half,
            min(p0[1], p1[1]) - half,
            max(p0[1], p1[1]) + half,
        )
        if win is None:
            return
        sy, sx, xs, ys = win
        ax, ay = p0
        dx, dy = p1[0] - ax, p1[1] - ay
        length2 = max(dx * dx + dy * dy, 1e-12)
        t = np.clip(((xs - ax) * dx + (ys - ay) * dy) / length2, 0.0, 1.0)
        d2 = (xs - ax - t * dx) ** 2 + (ys - ay - t * dy) ** 2
        self._paint(sy, sx, d2 <= half * half, lo, hi, mat)

    def rect(
        self, xmin: float, xmax: float, ymin: float, ymax: float, lo: float, hi: float, mat: int
    ) -> None:
        win = self._window(xmin, xmax, ymin, ymax)
        if win is None:
            return
        sy, sx, xs, ys = win
        mask = (xs >= xmin) & (xs <= xmax) & (ys >= ymin) & (ys <= ymax)
        self._paint(sy, sx, mask, lo, hi, mat)


class _Tile:
    """Places primitives in a tile's local frame (centre at 0, gates run west -> east)."""

    def __init__(
        self, canvas: _Canvas, center: np.ndarray, quarter_turns: int, rng: np.random.Generator
    ) -> None:
        self.canvas = canvas
        self.center = center
        c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter_turns % 4]
        self.rot = np.array([[c, -s], [s, c]], dtype=np.float64)
        self.rng = rng

    def to_world(self, p: tuple[float, float] | np.ndarray) -> tuple[float, float]:
        q = self.rot @ np.asarray(p, dtype=np.float64) + self.center
        return (float(q[0]), float(q[1]))

    def axis(self, v: tuple[float, float]) -> tuple[float, float]:
        q = self.rot @ np.asarray(v, dtype=np.float64)
        return (float(q[0]), float(q[1]))

    def disc(self, p: tuple[float, float], r: float, lo: float, hi: float, mat: int) -> None:
        x, y = self.to_world(p)
        self.canvas.disc(x, y, r, lo, hi, mat)

    def wall(
        self,
        p0: tuple[float, float],
        p1: tuple[float, float],
        hi: float,
        mat: int = Material.WALL,
        lo: float = 0.0,
        thickness: float = WALL_THICKNESS_M,
    ) -> None:
        self.canvas.segment(self.to_world(p0), self.to_world(p1), thickness, lo, hi, mat)

    def rect(
        self, xmin: float, xmax: float, ymin: float, ymax: float, lo: float, hi: float, mat: int
    ) -> None:
        corners = np.array([self.to_world((x, y)) for x in (xmin, xmax) for y in (ymin, ymax)])
        self.canvas.rect(
            float(corners[:, 0].min()),
            float(corners[:, 0].max()),
            float(corners[:, 1].min()),
            float(corners[:, 1].max()),
            lo,
            hi,
            mat,
        )


def _ground(cfg: SimConfig, rng: np.random.Generator, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """A smooth heightfield: a few long-wavelength sinusoids in random directions.

    The number of waves and the relief (50-100 % of ``ground_amplitude_m``) are drawn
    per world. Each wave is separable, sin(a(x) + b(y)) = sin a cos b + cos a sin b,
    so it costs two outer products instead of a sine per cell.
    """
    n_waves = int(rng.integers(3, 7))
    lam = rng.uniform(*cfg.ground_wavelength_m, size=n_waves)
    ang = rng.uniform(0, 2 * np.pi, size=n_waves)
    phase = rng.uniform(0, 2 * np.pi, size=n_waves)
    amp = rng.uniform(0.5, 1.0, size=n_waves)
    amp *= cfg.ground_amplitude_m * float(rng.uniform(0.5, 1.0)) / amp.sum()
    g = np.zeros((ys.size, xs.size), dtype=np.float64)
    for a, lm, th, ph in zip(amp, lam, ang, phase, strict=True):
        k = 2 * np.pi / lm
        ax = k * np.cos(th) * xs + ph
        by = k * np.sin(th) * ys
        g += np.outer(a * np.cos(by), np.sin(ax))
        g += np.outer(a * np.sin(by), np.cos(ax))
    return g.astype(np.float32)


def _scatter_points(
    rng: np.random.Generator,
    n: int,
    half: float,
    min_gap: float,
    keep_out: list[tuple[float, float]],
) -> list[tuple[float, float]]:
    """Up to ``n`` points in [-half, half]^2, at least ``min_gap`` apart and from ``keep_out``."""
    cand = rng.uniform(-half, half, size=(n * 6, 2))
    chosen: list[np.ndarray] = [np.asarray(k, dtype=np.float64) for k in keep_out]
    n_keep = len(chosen)
    out: list[tuple[float, float]] = []
    for p in cand:  # a few hundred candidates per tile, not a hot path
        if chosen and np.min(np.hypot(*(np.asarray(chosen) - p).T)) < min_gap:
            continue
        chosen.append(p)
        out.append((float(p[0]), float(p[1])))
        if len(chosen) - n_keep >= n:
            break
    return out


def _dist_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point in (N, 2) ``p`` to the polyline (M, 2) ``line``."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(
        np.einsum("nmk,mk->nm", p[:, None, :] - a[None], ab) / np.sum(ab * ab, axis=1), 0, 1
    )
    proj = a[None] + t[..., None] * ab[None]
    return np.asarray(np.min(np.linalg.norm(p[:, None, :] - proj, axis=2), axis=1))


def _tree(t: _Tile, p: tuple[float, float]) -> None:
    rng = t.rng
    top = float(rng.uniform(4.0, 9.0))
    t.disc(p, float(rng.uniform(1.4, 3.0)), float(rng.uniform(1.8, 3.0)), top, Material.FOLIAGE)
    t.disc(p, float(rng.uniform(0.12, 0.3)), 0.0, top, Material.TRUNK)


def _rock_or_bush(t: _Tile, p: tuple[float, float], radius: float | None = None) -> str:
    rng = t.rng
    if rng.random() < 0.5:
        r = radius if radius is not None else float(rng.uniform(0.25, 0.8))
        t.disc(p, r, 0.0, float(rng.uniform(0.3, 1.1)), Material.ROCK)
        return "rocks"
    r = radius if radius is not None else float(rng.uniform(0.35, 1.0))
    t.disc(p, r, 0.0, float(rng.uniform(0.5, 1.5)), Material.BUSH)
    return "bushes"


def _gate_line(half: float) -> list[tuple[float, float]]:
    return [(-half, 0.0), (half, 0.0)]


def _build_open(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    half = cfg.tile_m / 2
    # a lone tree or two near the edge, so the field is not featureless
    for _ in range(int(t.rng.integers(0, 3))):
        _tree(
            t,
            (
                float(t.rng.uniform(-half + 2, half - 2)),
                float(t.rng.choice([-1, 1]) * (half - 2.5)),
            ),
        )
        w.counts["trees"] = w.counts.get("trees", 0) + 1
    a, b = t.to_world((-half + 3, -half + 3)), t.to_world((half - 3, half - 3))
    w.open_fields.append((min(a[0], b[0]), max(a[0], b[0]), min(a[1], b[1]), max(a[1], b[1])))
    return [
        (-half + 3.0, float(t.rng.uniform(-4, 4))),
        (0.0, float(t.rng.uniform(-6, 6))),
        (half - 3.0, 0.0),
    ]


def _build_grove(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    half = cfg.tile_m / 2
    gates = _gate_line(half - 2.0)
    for p in _scatter_points(t.rng, cfg.trees_per_grove, half - 1.0, 3.2, gates):
        _tree(t, p)
        w.counts["trees"] = w.counts.get("trees", 0) + 1
    for p in _scatter_points(t.rng, cfg.trees_per_grove // 3, half - 1.0, 2.5, gates):
        w.counts["bushes"] = w.counts.get("bushes", 0) + (_rock_or_bush(t, p) == "bushes")
    return gates


def _build_scatter(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    half = cfg.tile_m / 2
    gates = [(-half + 2.0, -3.0), (half - 2.0, 3.0)]
    for p in _scatter_points(t.rng, cfg.scatter_objects, half - 1.0, 2.6, gates):
        if t.rng.random() < 0.25:
            _tree(t, p)
            kind = "trees"
        else:
            kind = _rock_or_bush(t, p)
        w.counts[kind] = w.counts.get(kind, 0) + 1
    return gates


def _build_clutter(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    """A dense patch of rocks and bushes with one winding lane left clear."""
    rng = t.rng
    patch = min(9.0, cfg.tile_m / 2 - 2.0)
    xs = np.linspace(-patch - 1.5, patch + 1.5, 6)
    ys = np.concatenate([[0.0], rng.uniform(-4.0, 4.0, size=4), [0.0]])
    lane = np.stack([xs, ys], axis=1)
    lane_half = float(rng.uniform(0.95, 1.25))
    centers = rng.uniform(-patch, patch, size=(cfg.clutter_objects * 4, 2))
    radii = rng.uniform(0.25, 0.6, size=len(centers))
    keep = _dist_to_polyline(centers, lane) > lane_half + radii
    placed = 0
    for (cx, cy), r in zip(centers[keep], radii[keep], strict=True):
        if placed >= cfg.clutter_objects:
            break
        kind = _rock_or_bush(t, (float(cx), float(cy)), radius=float(r))
        w.counts[kind] = w.counts.get(kind, 0) + 1
        placed += 1
    w.counts["clutter_objects"] = w.counts.get("clutter_objects", 0) + placed
    gates = [(float(x), float(y)) for x, y in lane]
    w.clutter_lanes.append([t.to_world(g) for g in gates])
    return gates


def _build_corridor(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    """A long wall across the tile whose only gap is a walled passage narrower than 2 m."""
    rng = t.rng
    half = cfg.tile_m / 2
    width = float(rng.uniform(*cfg.passage_width_m))
    length = float(rng.uniform(6.0, 10.0))
    height = float(rng.uniform(1.6, 2.6))
    off = float(rng.uniform(-4.0, 4.0))
    # the passage runs along local x; its clear width is between the walls' inner faces
    yc = width / 2 + WALL_THICKNESS_M / 2
    x0, x1 = -length / 2, length / 2
    t.wall((x0, off + yc), (x1, off + yc), height)
    t.wall((x0, off - yc), (x1, off - yc), height)
    # the barrier, with its ends short of the tile edge so tiles stay connected around it
    t.wall((0.0, off + yc), (0.0, half - 3.0), height)
    t.wall((0.0, off - yc), (0.0, -half + 3.0), height)
    w.passages.append(Passage("corridor", t.to_world((0.0, off)), width, t.axis((1.0, 0.0))))
    w.counts["walls"] = w.counts.get("walls", 0) + 4
    # a gate mid-passage: the way round the barrier can cost less than the tight passage
    return [(x0 - 4.0, off), (x0 - 0.5, off), (0.0, off), (x1 + 0.5, off), (x1 + 4.0, off)]


def _build_building(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    """A roofed building with doorways in its west and east walls and one inner wall."""
    rng = t.rng
    bw = float(rng.uniform(10.0, min(16.0, cfg.tile_m - 8.0)))
    bd = float(rng.uniform(8.0, min(12.0, cfg.tile_m - 8.0)))
    height = float(rng.uniform(3.0, 5.0))
    hx, hy = bw / 2, bd / 2
    doors = [float(rng.uniform(-hy + 1.5, hy - 1.5)) for _ in range(3)]
    widths = [float(rng.uniform(*cfg.doorway_width_m)) for _ in range(3)]
    t.rect(-hx, hx, -hy, hy, height - 0.25, height, Material.BUILDING)  # roof slab
    t.wall((-hx, hy), (hx, hy), height, Material.BUILDING)
    t.wall((-hx, -hy), (hx, -hy), height, Material.BUILDING)
    for x, dy, dw in zip((-hx, 0.0, hx), doors, widths, strict=True):
        # walls are capsules: stop them half a thickness short so the opening is dw wide
        jamb = dw / 2 + WALL_THICKNESS_M / 2
        t.wall((x, -hy), (x, dy - jamb), height, Material.BUILDING)
        t.wall((x, dy + jamb), (x, hy), height, Material.BUILDING)
        # the lintel: blocks rays above the door, not the robot
        t.wall((x, dy - dw / 2), (x, dy + dw / 2), height, Material.BUILDING, lo=cfg.lintel_m)
        w.passages.append(Passage("doorway", t.to_world((x, dy)), dw, t.axis((1.0, 0.0))))
    w.counts["buildings"] = w.counts.get("buildings", 0) + 1
    gates: list[tuple[float, float]] = [(-hx - 3.5, doors[0])]
    for x, dy in zip((-hx, 0.0, hx), doors, strict=True):
        gates += [(x - 1.0, dy), (x + 1.0, dy)]
    gates.append((hx + 3.5, doors[2]))
    return gates


def _build_walls(w: World, t: _Tile, cfg: SimConfig) -> list[tuple[float, float]]:
    rng = t.rng
    half = cfg.tile_m / 2
    gates = _gate_line(half - 2.0)
    n = int(rng.integers(3, 6))
    for p in _scatter_points(rng, n, half - 5.0, 6.0, gates):
        ang = float(rng.uniform(0, np.pi))
        length = float(rng.uniform(4.0, 10.0))
        d = np.array([np.cos(ang), np.sin(ang)]) * length / 2
        p0, p1 = (p[0] - d[0], p[1] - d[1]), (p[0] + d[0], p[1] + d[1])
        t.wall(p0, p1, float(rng.uniform(0.8, 2.0)))
        if rng.random() < 0.5:  # an L-shaped corner
            q = np.array([-d[1], d[0]]) * float(rng.uniform(0.4, 0.9))
            t.wall(p1, (p1[0] + q[0], p1[1] + q[1]), float(rng.uniform(0.8, 2.0)))
        w.counts["walls"] = w.counts.get("walls", 0) + 1
    return gates


_BUILDERS = {
    "open": _build_open,
    "grove": _build_grove,
    "scatter": _build_scatter,
    "clutter": _build_clutter,
    "corridor": _build_corridor,
    "building": _build_building,
    "walls": _build_walls,
}


# the classes whose tiles hold the challenge situations (passages < 2 m, dense clutter)
CHALLENGE_CLASSES: tuple[str, ...] = ("building", "corridor", "clutter")
DENSITY_RANGE = (0.7, 1.35)  # per-world factor on trees and scattered objects
# clutter is only ever made denser: below the default a patch stops being dense enough
CLUTTER_DENSITY_RANGE = (1.5, 2.0)


def layout(cfg: SimConfig, rng: np.random.Generator) -> list[tuple[str, tuple[int, int]]]:
    """The world's tiles as (class, (row, col)), the open start tile first.

    The start cell is random; the challenge classes go, in random order but a narrow
    passage first, on random cells within two tiles of it (nearest first); the other
    required classes and a
    per-world mix of fill classes take the remaining cells at random.
    """
    n = int(cfg.world_size_m // cfg.tile_m)
    cells = [(r, c) for r in range(n) for c in range(n)]
    start = cells[int(rng.integers(len(cells)))]
    rest = [c for c in cells if c != start]
    rng.shuffle(rest)  # type: ignore[arg-type]

    def ring(c: tuple[int, int]) -> int:
        return max(abs(c[0] - start[0]), abs(c[1] - start[1]))

    near = sorted(rest, key=ring)  # stable: random order within each ring
    # the nearest of them holds a passage narrower than 2 m (building or corridor)
    narrow = str(rng.choice(["building", "corridor"]))
    challenge = [k for k in CHALLENGE_CLASSES if k != narrow]
    rng.shuffle(challenge)
    challenge.insert(0, narrow)
    placed: dict[tuple[int, int], str] = {start: "open"}
    for kind, cell in zip(challenge, near, strict=False):
        placed[cell] = kind
    free = [c for c in rest if c not in placed]
    others = [k for k in FEATURE_CLASSES if k not in placed.values()]
    for kind, cell in zip(others, free, strict=False):
        placed[cell] = kind
    free = [c for c in rest if c not in placed]
    # how much of each fill class this world has is drawn per world as well
    mix = rng.dirichlet(np.full(len(_FILL_CLASSES), 3.0))
    for cell in free:
        placed[cell] = str(_FILL_CLASSES[int(rng.choice(len(_FILL_CLASSES), p=mix))])
    return [("open", start)] + [(placed[c], c) for c in cells if c != start]


def generate_world(cfg: SimConfig, index: int) -> World:
    """Build world ``index`` of the dataset defined by ``cfg`` (deterministic)."""
    rng = np.random.default_rng([cfg.seed, index, 0x5EED])
    res = cfg.resolution_m
    n_cells = round(cfg.world_size_m / res)
    origin = np.zeros(2, dtype=np.float64)
    xs = origin[0] + (np.arange(n_cells) + 0.5) * res
    ys = origin[1] + (np.arange(n_cells) + 0.5) * res
    world = World(
        origin=origin,
        resolution=res,
        ground=_ground(cfg, rng, xs, ys),
        lo=np.zeros((n_cells, n_cells), dtype=np.float32),
        hi=np.zeros((n_cells, n_cells), dtype=np.float32),
        material=np.zeros((n_cells, n_cells), dtype=np.uint8),
    )
    # this world's object densities
    dens = rng.uniform(*DENSITY_RANGE, size=2)
    wcfg = dataclasses.replace(
        cfg,
        trees_per_grove=max(round(cfg.trees_per_grove * dens[0]), 4),
        scatter_objects=max(round(cfg.scatter_objects * dens[1]), 4),
        clutter_objects=round(cfg.clutter_objects * rng.uniform(*CLUTTER_DENSITY_RANGE)),
    )
    canvas = _Canvas(world)
    n_tiles = int(cfg.world_size_m // cfg.tile_m)
    margin = (cfg.world_size_m - n_tiles * cfg.tile_m) / 2
    for kind, (row, col) in layout(cfg, rng):
        center = np.array([margin + (col + 0.5) * cfg.tile_m, margin + (row + 0.5) * cfg.tile_m])
        # each tile's gates run along a random one of the four directions
        tile = _Tile(canvas, center, int(rng.integers(4)), rng)
        gates = _BUILDERS[kind](world, tile, wcfg)
        world.tiles.append(kind)
        world.gates.append([tile.to_world(g) for g in gates])
        world.tile_cells.append((row, col))
    return world
