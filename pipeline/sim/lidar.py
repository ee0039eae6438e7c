"""A Velodyne VLP-16 ray-cast against a :class:`~pipeline.sim.world.World`, vectorized.

Every ray of a sweep (16 x 1800 at 0.2 deg) is marched at once in numpy; the
only Python loop is over march steps, each of which advances all live rays.
A ray far from anything jumps by a distance field: the horizontal distance to
the nearest obstacle cell whose top reaches above the highest level the ray
stays over during the jump, so rays above low clutter or under open sky take
long strides. Near an obstacle a ray checks a block of fine samples against
the cells' height intervals. The ground, a smooth heightfield, is intersected
separately on a coarser sample grid with linear refinement of the crossing.

Points are in the sensor frame at their own firing time, as the velodyne driver
publishes them: each column is cast from the sensor pose at its firing time, so
the robot's motion during the sweep shows in the cloud as well as in the
per-point ``time`` (seconds since the sweep start, which is the header stamp).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from pipeline.sim.world import Material

if TYPE_CHECKING:
    from pipeline.sim.config import SimConfig
    from pipeline.sim.world import World

GROUND_STEP_M = 1.0
FINE_BLOCK = 8  # samples per fine block
FINE_STEP_CELLS = 1.0  # fine sample spacing, in cells (obstacles are >= 2 cells thick)
MAX_MARCH_ITER = 4000
PAD_CELLS = 40  # free border: more than a fine block past the world's edge, in cells
INTENSITY_NOISE = 3.0
# heights above the lowest ground that get their own distance field
JUMP_LEVELS_M = (0.6, 1.2, 2.0, 3.0, 5.0)
# reflectivity per material, on the 0-255 scale of the driver's intensity
_REFLECTIVITY = {
    Material.GROUND: 18.0,
    Material.TRUNK: 35.0,
    Material.FOLIAGE: 22.0,
    Material.ROCK: 55.0,
    Material.BUSH: 28.0,
    Material.WALL: 80.0,
    Material.BUILDING: 95.0,
}
REFLECTIVITY = np.array([_REFLECTIVITY[m] for m in sorted(_REFLECTIVITY)], dtype=np.float32)


def point_dtype(padded: bool) -> np.dtype:
    """The PointCloud2 point layout: x, y, z, intensity (f32), ring (u16), time (f32).

    Unpadded it is 22 bytes, as ROS 2's velodyne_pointcloud packs it; padded it is
    32 bytes (the PCL-aligned layout of the ROS 1 driver).
    """
    return np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 12, 16, 18] if not padded else [0, 4, 8, 16, 20, 24],
            "itemsize": 22 if not padded else 32,
        }
    )


@dataclass
class Scan:
    """One sweep, points in firing order (column-major, rings ascending)."""

    points: np.ndarray  # structured, point_dtype
    n_columns: int


class Lidar:
    """A VLP-16 bound to one world (precomputes the world's distance fields)."""

    def __init__(self, world: World, cfg: SimConfig) -> None:
        self.world = world
        self.cfg = cfg
        self.res = world.resolution
        self.el = np.radians(np.asarray(cfg.elevations_deg, dtype=np.float64))
        self.n_cols = round(360.0 / cfg.azimuth_step_deg)
        # a free border wider than a fine block lets lookups skip bounds checks
        pad = PAD_CELLS
        obstacle = np.pad(world.obstacle(), pad)
        ground = np.pad(world.ground, pad, mode="edge").astype(np.float32)
        top = np.where(obstacle, ground + np.pad(world.hi, pad), -np.inf).astype(np.float32)
        bottom = np.where(obstacle, ground + np.pad(world.lo, pad), np.inf).astype(np.float32)
        self.ph, self.pw = obstacle.shape
        self.origin = world.origin - pad * self.res
        self.inside_min = world.origin
        self.inside_max = world.origin + np.array(world.shape[::-1]) * self.res
        # distance fields per height level: a ray above a level only has to keep clear of
        # cells whose top reaches above it, so it may jump much further than the plain field
        base = float(world.ground.min())
        self.levels = np.array([-np.inf, *(base + h for h in JUMP_LEVELS_M)])
        self.n_cells = obstacle.size
        self.dist_stack = np.concatenate(
            [
                (ndimage.distance_transform_edt(~(top > lv)) * self.res).astype(np.float32).ravel()
                for lv in self.levels
            ]
        )
        self.flat_top = top.ravel()
        self.flat_bottom = bottom.ravel()
        self.flat_ground = ground.ravel()
        self.flat_mat = np.pad(world.material, pad).ravel()
        self.top_max = float(np.max(top))
        self.ground_min = float(world.ground.min())
        self.ground_max = float(world.ground.max())

    def _cell_clipped(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix = np.clip(((x - self.origin[0]) / self.res).astype(np.int64), 0, self.pw - 1)
        iy = np.clip(((y - self.origin[1]) / self.res).astype(np.int64), 0, self.ph - 1)
        return np.asarray(iy * self.pw + ix)

    def cast(
        self,
        origin: np.ndarray,
        heading: np.ndarray,
        tan_el: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal hit distance and material per (column, ring); inf where nothing is hit.

        Args:
            origin: (C, 3) sensor position in the world per column.
            heading: (C,) world azimuth of each column.
            tan_el: (C, K) tangent of each ray's elevation in the world (tilt included).

        Returns:
            ``(r, material)``, both (C, K).
        """
        cfg = self.cfg
        c_n, k_n = tan_el.shape
        dx, dy = np.cos(heading), np.sin(heading)
        ox, oy, oz = origin[:, 0], origin[:, 1], origin[:, 2]
        r_cap = cfg.max_range_m * np.cos(self.el)[None, :] * np.ones((c_n, 1))

        # ground: march every ring only as far as it could still meet the terrain
        r_g = np.full((c_n, k_n), np.inf)
        with np.errstate(divide="ignore"):
            reach = np.where(
                tan_el < 0,
                (oz[:, None] - self.ground_min) / -tan_el,
                (self.ground_max - oz[:, None]) / tan_el,
            )
        reach = np.clip(np.where(reach > 0, reach, 0.0), 0.0, r_cap)
        n_g = int(np.ceil(reach.max() / GROUND_STEP_M)) + 1 if reach.size else 1
        rs = np.arange(n_g) * GROUND_STEP_M
        gcell = self._cell_clipped(
            ox[:, None] + rs[None] * dx[:, None], oy[:, None] + rs[None] * dy[:, None]
        )
        hg = self.flat_ground[gcell].astype(np.float64)
        for k in range(k_n):
            n_k = int(np.ceil(reach[:, k].max() / GROUND_STEP_M)) + 1
            if n_k < 2:
                continue
            f = oz[:, None] + rs[None, :n_k] * tan_el[:, k : k + 1] - hg[:, :n_k]
            below = f <= 0
            first = np.argmax(below, axis=1)
            hit = below[np.arange(c_n), first] & (first > 0)
            i1 = first[hit]
            f0, f1 = f[hit, i1 - 1], f[hit, i1]
            r_g[hit, k] = rs[i1 - 1] + GROUND_STEP_M * f0 / (f0 - f1)

        with np.errstate(divide="ignore"):
            escape = np.where(tan_el > 0, (self.top_max - oz[:, None]) / tan_el, np.inf)
        limit = np.minimum(np.minimum(r_g, r_cap), escape).ravel().astype(np.float32)
        n_rays = c_n * k_n
        r_hit = np.full(n_rays, np.inf, dtype=np.float32)
        hit_cell = np.zeros(n_rays, dtype=np.int64)
        # march every ray on its own: each jumps as far as its own height allows. The state
        # of live rays is kept compacted, positions in cell units of the padded grid.
        ray_col = np.repeat(np.arange(c_n), k_n)
        inv = 1.0 / self.res
        idx = np.flatnonzero(limit > 0)
        cx = ((ox - self.origin[0]) * inv)[ray_col][idx].astype(np.float32)
        cy = ((oy - self.origin[1]) * inv)[ray_col][idx].astype(np.float32)
        cdx = (dx * inv)[ray_col][idx].astype(np.float32)
        cdy = (dy * inv)[ray_col][idx].astype(np.float32)
        rz = oz[ray_col][idx].astype(np.float32)
        rt = tan_el.ravel()[idx].astype(np.float32)
        lim = limit[idx]
        r = np.zeros(idx.size, dtype=np.float32)
        step = FINE_STEP_CELLS * self.res
        js = (np.arange(FINE_BLOCK) * step).astype(np.float32)
        res = np.float32(self.res)
        levels = self.levels.astype(np.float32)
        pw = np.int32(self.pw)
        lo_c = (self.inside_min - self.origin) * inv
        hi_c = (self.inside_max - self.origin) * inv
        for _ in range(MAX_MARCH_ITER):
            if idx.size == 0:
                break
            px, py = cx + r * cdx, cy + r * cdy
            cell = py.astype(np.int32) * pw + px.astype(np.int32)
            z = rz + r * rt
            # the highest level below the ray; a falling ray may only jump until it reaches it
            lvl = np.searchsorted(levels, z, side="right") - 1
            jump = self.dist_stack[lvl * self.n_cells + cell] - res
            falling = np.flatnonzero(rt < 0)
            jump[falling] = np.minimum(
                jump[falling], (z[falling] - levels[lvl[falling]]) / -rt[falling]
            )
            far = jump > 1.5 * res
            # a jump never passes an obstacle cell: its nearest point is >= d - res/sqrt(2) away
            r = np.where(far, r + jump, r)
            near = np.flatnonzero(~far)
            done = np.zeros(idx.size, dtype=bool)
            if near.size:
                rj = r[near, None] + js[None]
                cells = (cy[near, None] + rj * cdy[near, None]).astype(np.int32) * pw
                cells += (cx[near, None] + rj * cdx[near, None]).astype(np.int32)
                zj = rz[near, None] + rj * rt[near, None]
                hit = (zj >= self.flat_bottom[cells]) & (zj <= self.flat_top[cells])
                hit &= rj < lim[near, None]
                first = np.argmax(hit, axis=1)
                got = np.flatnonzero(hit[np.arange(near.size), first])
                r_hit[idx[near[got]]] = rj[got, first[got]]
                hit_cell[idx[near[got]]] = cells[got, first[got]]
                done[near[got]] = True
                r[near] += np.float32(FINE_BLOCK * step)
            px, py = cx + r * cdx, cy + r * cdy
            # nothing stands outside the world; its ground was intersected above
            alive = ~done & (r < lim) & (px >= lo_c[0]) & (px <= hi_c[0])
            alive &= (py >= lo_c[1]) & (py <= hi_c[1])
            if not alive.all():
                idx, cx, cy, cdx, cdy = idx[alive], cx[alive], cy[alive], cdx[alive], cdy[alive]
                rz, rt, lim, r = rz[alive], rt[alive], lim[alive], r[alive]
        r_obs = r_hit.astype(np.float64).reshape(c_n, k_n)
        mat = self.flat_mat[hit_cell].reshape(c_n, k_n)
        ground_first = r_g < r_obs
        out = np.where(ground_first, r_g, r_obs)
        mat = np.where(ground_first, Material.GROUND, mat).astype(np.uint8)
        out[out > r_cap] = np.inf
        return out, mat

    def sweep(self, poses: np.ndarray, rng: np.random.Generator) -> Scan:
        """Simulate one sweep; see :meth:`sweeps`."""
        return self.sweeps([poses], rng)[0]

    def sweeps(self, poses: list[np.ndarray], rng: np.random.Generator) -> list[Scan]:
        """Simulate several sweeps in one vectorized cast (amortizes the march's per-step cost).

        Args:
            poses: per sweep, a (C, 6) base pose per firing column: x, y, z, yaw, pitch,
                roll in the world.
            rng: noise source (drawn sweep by sweep, so batching does not change results).

        Returns:
            One :class:`Scan` per sweep (no-returns and dropouts removed).
        """
        cfg = self.cfg
        c_n = self.n_cols
        az1 = -2 * np.pi * np.arange(c_n) / c_n  # the head spins clockwise seen from above
        az = np.tile(az1, len(poses))
        x, y, z, yaw, pitch, roll = np.concatenate(poses).T
        origin = np.stack(
            [
                x + cfg.lidar_x_m * np.cos(yaw),
                y + cfg.lidar_x_m * np.sin(yaw),
                z + cfg.lidar_height_m,
            ],
            axis=1,
        )
        cos_el, sin_el = np.cos(self.el)[None], np.sin(self.el)[None]
        # small-angle tilt of each ray by the base's pitch and roll
        s = sin_el - cos_el * (
            pitch[:, None] * np.cos(az)[:, None] - roll[:, None] * np.sin(az)[:, None]
        )
        s = np.clip(s, -0.99, 0.99)
        r_h, mat = self.cast(origin, yaw + az, s / np.sqrt(1 - s * s))
        out = []
        for b in range(len(poses)):
            rows = slice(b * c_n, (b + 1) * c_n)
            out.append(self._points(r_h[rows], mat[rows], az1, rng))
        return out

    def _points(
        self, r_h: np.ndarray, mat: np.ndarray, az: np.ndarray, rng: np.random.Generator
    ) -> Scan:
        cfg = self.cfg
        c_n = self.n_cols
        rng3 = r_h / np.cos(self.el)[None]
        rng3 = rng3 + rng.normal(0.0, cfg.range_noise_m, size=rng3.shape)
        p_drop = cfg.dropout + cfg.far_dropout * np.clip(rng3 / cfg.max_range_m, 0, 1)
        keep = np.isfinite(rng3) & (rng3 >= cfg.min_range_m) & (rng3 <= cfg.max_range_m)
        keep &= rng.random(rng3.shape) >= p_drop
        ci, ki = np.nonzero(keep)  # row-major: column by column, rings ascending
        rr = rng3[ci, ki]
        el = self.el[ki]
        a = az[ci]
        pts = np.zeros(ci.size, dtype=point_dtype(cfg.padded_points))
        pts["x"] = rr * np.cos(el) * np.cos(a)
        pts["y"] = rr * np.cos(el) * np.sin(a)
        pts["z"] = rr * np.sin(el)
        inten = REFLECTIVITY[mat[ci, ki]] * (1.0 - 0.5 * rr / cfg.max_range_m)
        pts["intensity"] = np.clip(inten + rng.normal(0.0, INTENSITY_NOISE, size=ci.size), 0, 255)
        pts["ring"] = ki.astype(np.uint16)
        pts["time"] = (ci / c_n / cfg.rate_hz).astype(np.float32)
        return Scan(points=pts, n_columns=c_n)
