"""A Velodyne VLP-16 ray-cast against a :class:`~pipeline.sim.world.World`, vectorized.

The sensor sits level on the base at ``(lidar_x_m, 0, lidar_height_m)``. Each beam's
unit direction in the sensor frame, from its azimuth and ring elevation, is turned
by the base's full attitude (ZYX Euler: yaw, pitch, roll, as the ground truth) into
the world, and cast from the tilted lever arm's end as a straight 3-D ray. Its
point is the true 3-D range times the sensor-frame direction, so a cloud is rigid
under any tilt.

Every ray of a sweep (16 x 1800 at 0.2 deg) is marched at once in numpy; the
only Python loop is over march steps, each of which advances all live rays.
A ray far from anything jumps by a distance field: the horizontal distance to
the nearest obstacle cell whose top reaches above the highest level the ray
stays over during the jump, so rays above low clutter or under open sky take
long strides; a ray that stays below the next level (under a roof or a canopy)
may also jump by the field of the cells that reach down to that level. Near an
obstacle a ray checks a block of fine samples against the cells' height
intervals, and the first sample inside is refined to the exact entry into the
cell. The ground, a smooth heightfield, is intersected separately on a coarser
sample grid with linear refinement of the crossing.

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
# the lowest level (below any ground) and the jump factor of rays that do not fall: finite,
# so (z - level) * factor stays finite in float32
FLOOR_M = -1.0e4
NO_CAP = 1.0e30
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
        self.levels = np.array([FLOOR_M, *(base + h for h in JUMP_LEVELS_M)])
        self.n_cells = obstacle.size
        # per band between two levels, the same for the cells that also reach down into the
        # band: a ray that stays within the band (under a roof or a canopy) may jump that far
        # (both in one lookup: real and imaginary part)
        above = [top > lv for lv in self.levels]
        plain = [self._jump_field(m) for m in above]
        # (the top band reaches up to the sky: its field is the plain one)
        band = [
            self._coarse_jump_field(m & (bottom <= up))
            for m, up in zip(above[:-1], self.levels[1:], strict=True)
        ]
        self.jumps = np.empty(len(self.levels) * obstacle.size, dtype=np.complex64)
        self.jumps.real = np.concatenate(plain)
        self.jumps.imag = np.concatenate([*band, plain[-1]])
        # bottom and top in one lookup: real and imaginary part
        self.flat_bt = np.empty(bottom.size, dtype=np.complex64)
        self.flat_bt.real, self.flat_bt.imag = bottom.ravel(), top.ravel()
        self.flat_ground = ground.ravel()
        self.flat_mat = np.pad(world.material, pad).ravel()
        self.top_max = float(np.max(top))
        self.ground_min = float(world.ground.min())
        self.ground_max = float(world.ground.max())

    def _jump_field(self, mask: np.ndarray) -> np.ndarray:
        """The distance to the nearest ``mask`` cell less one cell, flat (metres, float32)."""
        if not mask.any():
            # nothing to keep clear of: any jump (the world's diagonal outlasts every ray)
            return np.full(mask.size, np.hypot(*mask.shape) * self.res, dtype=np.float32)
        d = ndimage.distance_transform_edt(~mask) * self.res - self.res
        return np.asarray(d, dtype=np.float32).ravel()

    def _coarse_jump_field(self, mask: np.ndarray) -> np.ndarray:
        """:meth:`_jump_field` on a grid of 2 x 2 cells (a quarter of the work), a lower bound.

        A point of a fine cell and any ``mask`` cell inside a coarse cell at centre distance
        ``d`` are at least ``d - sqrt(2) * 2 res`` apart.
        """
        if not mask.any():
            return self._jump_field(mask)
        h, w = mask.shape
        fine = np.pad(mask, ((0, h % 2), (0, w % 2)))
        coarse = np.any(fine.reshape(fine.shape[0] // 2, 2, fine.shape[1] // 2, 2), axis=(1, 3))
        d = ndimage.distance_transform_edt(~coarse) * (2 * self.res) - 2 * np.sqrt(2) * self.res
        d = np.repeat(np.repeat(np.asarray(d, dtype=np.float32), 2, axis=0), 2, axis=1)
        return np.ascontiguousarray(d[:h, :w]).ravel()

    def _ground(
        self,
        origin: np.ndarray,
        dx: np.ndarray,
        dy: np.ndarray,
        tan_el: np.ndarray,
        r_cap: np.ndarray,
    ) -> np.ndarray:
        """Horizontal distance at which each ray first meets the ground; inf where it does not.

        The ground is sampled every ``GROUND_STEP_M`` (crossing refined linearly) only over
        the stretch where the ray's height lies within the ground's range, all rays at once.
        """
        c_n, k_n = tan_el.shape
        col = np.repeat(np.arange(c_n), k_n)
        z0 = origin[col, 2]
        t = tan_el.ravel()
        cap = r_cap.ravel()
        with np.errstate(divide="ignore", invalid="ignore"):
            ra = (self.ground_min - z0) / t
            rb = (self.ground_max - z0) / t
        level = t == 0
        r_in = np.where(level, 0.0, np.maximum(np.minimum(ra, rb), 0.0))
        r_out = np.where(level, cap, np.minimum(np.maximum(ra, rb), cap))
        # the sample before the stretch is above the ground, the one after below (or past cap)
        i0 = np.maximum(np.floor(r_in / GROUND_STEP_M) - 1, 0)
        meets = r_out >= r_in
        i1 = np.ceil(np.where(meets, r_out, 0.0) / GROUND_STEP_M)
        n = np.where(meets, i1 - i0 + 1, 0).astype(np.int64)
        rays = np.flatnonzero(n >= 2)
        r_g = np.full(c_n * k_n, np.inf)
        if rays.size == 0:
            return r_g.reshape(c_n, k_n)
        n = n[rays]
        end = np.cumsum(n)
        start = end - n
        owner = np.repeat(np.arange(rays.size), n)
        # sample index of each sample: its ray's first index plus its place in the run
        ii = np.arange(int(end[-1])) - (start - i0[rays])[owner]
        rr = ii * GROUND_STEP_M
        inv = 1.0 / self.res
        cr = col[rays]
        ix = ((origin[cr, 0] - self.origin[0]) * inv)[owner] + rr * (dx.ravel()[rays] * inv)[owner]
        iy = ((origin[cr, 1] - self.origin[1]) * inv)[owner] + rr * (dy.ravel()[rays] * inv)[owner]
        cell = np.clip(iy.astype(np.int64), 0, self.ph - 1) * self.pw
        cell += np.clip(ix.astype(np.int64), 0, self.pw - 1)
        f = z0[rays][owner] + rr * t[rays][owner] - self.flat_ground[cell]
        # the first sample at or below the ground, per ray (runs are contiguous)
        pos = np.flatnonzero(f <= 0)
        who = owner[pos]
        first = np.ones(pos.size, dtype=bool)
        first[1:] = who[1:] != who[:-1]
        pos, who = pos[first], who[first]
        ok = pos > start[who]
        pos, who = pos[ok], who[ok]
        f0, f1 = f[pos - 1], f[pos]
        r_g[rays[who]] = rr[pos - 1] + GROUND_STEP_M * f0 / (f0 - f1)
        return r_g.reshape(c_n, k_n)

    def cast(
        self,
        origin: np.ndarray,
        heading: np.ndarray,
        tan_el: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal hit distance and material per (column, ring); inf where nothing is hit.

        Each ray is the straight 3-D line ``origin + r * (cos h, sin h, tan e)`` for horizontal
        distance ``r``, so its 3-D range is ``r * sqrt(1 + tan_el**2)``.

        Args:
            origin: (C, 3) sensor position in the world per column.
            heading: (C,) world azimuth of each column, or (C, K) of each ray.
            tan_el: (C, K) tangent of each ray's elevation in the world (tilt included).

        Returns:
            ``(r, material)``, both (C, K).
        """
        cfg = self.cfg
        c_n, k_n = tan_el.shape
        heading = np.asarray(heading, dtype=np.float64)
        if heading.ndim == 1:
            heading = heading[:, None]
        heading = np.broadcast_to(heading, (c_n, k_n))
        dx, dy = np.cos(heading), np.sin(heading)
        ox, oy, oz = origin[:, 0], origin[:, 1], origin[:, 2]
        # the range limit is on the 3-D range, r is horizontal
        r_cap = cfg.max_range_m / np.sqrt(1.0 + tan_el * tan_el)

        r_g = self._ground(origin, dx, dy, tan_el, r_cap)
        with np.errstate(divide="ignore"):
            escape = np.where(tan_el > 0, (self.top_max - oz[:, None]) / tan_el, np.inf)
        limit = np.minimum(np.minimum(r_g, r_cap), escape).ravel()
        n_rays = c_n * k_n
        r_hit = np.full(n_rays, np.inf, dtype=np.float32)
        hit_cell = np.zeros(n_rays, dtype=np.int64)
        # march every ray on its own: each jumps as far as its own height allows. The state
        # of live rays is kept compacted, positions in cell units of the padded grid.
        inv = 1.0 / self.res
        shape = (c_n, k_n)
        t_flat = tan_el.ravel()
        dxr, dyr = dx.ravel(), dy.ravel()
        oxr = np.broadcast_to(ox[:, None], shape).ravel()
        oyr = np.broadcast_to(oy[:, None], shape).ravel()
        # rays: x, y and their steps per metre in cells, height, slope (float32)
        ray = np.stack(
            [
                (oxr - self.origin[0]) * inv,
                (oyr - self.origin[1]) * inv,
                dxr * inv,
                dyr * inv,
                np.broadcast_to(oz[:, None], shape).ravel(),
                t_flat,
            ]
        ).astype(np.float32)
        # nothing stands outside the world (its ground was intersected above): a ray is done
        # where it leaves the world's box
        lo, hi = self.inside_min, self.inside_max
        with np.errstate(divide="ignore", invalid="ignore"):
            for o_ax, d, a in ((oxr, dxr, 0), (oyr, dyr, 1)):
                leave = np.where(d > 0, hi[a] - o_ax, lo[a] - o_ax) / d
                limit = np.minimum(limit, np.where(d != 0, leave, np.inf))
        idx = np.flatnonzero(limit > 0)
        t_live = ray[5, idx]
        # a falling ray may only jump until it reaches the level below it
        # (finite: a rising ray exactly on a level then gets 0, a fine block, never nan)
        # and, to keep to its band, a rising one until it reaches the level above
        cap = np.float32(NO_CAP)
        with np.errstate(divide="ignore"):
            fall = np.minimum(np.where(t_live < 0, -1.0 / t_live, cap), cap)
            rise = np.minimum(np.where(t_live > 0, 1.0 / t_live, cap), cap)
        # live state: the ray's constants, its limit and level factors, one row each
        state = np.concatenate(
            [ray[:, idx], limit[None, idx].astype(np.float32), fall[None], rise[None]]
        )
        r = np.zeros(idx.size, dtype=np.float32)
        step = np.float32(FINE_STEP_CELLS * self.res)
        far_m = np.float32(1.5 * self.res)
        js = np.arange(FINE_BLOCK, dtype=np.float32) * step
        block_m = np.float32(FINE_BLOCK) * step
        levels = self.levels.astype(np.float32)
        upper = levels[1:]
        # the level above each band (the top band's is out of reach)
        tops = np.append(upper, np.float32(-FLOOR_M))
        pw = np.int32(self.pw)
        n_cells = self.n_cells
        for _ in range(MAX_MARCH_ITER):
            if idx.size == 0:
                break
            cx, cy, cdx, cdy, rz, rt, lim, fall_f, rise_f = state
            cell = (cy + r * cdy).astype(np.int32) * pw
            cell += (cx + r * cdx).astype(np.int32)
            z = rz + r * rt
            # the highest level below the ray; a falling ray may only jump until it reaches it
            lvl = np.searchsorted(upper, z, side="right")
            dist = np.take(self.jumps, lvl * n_cells + cell)
            in_band = np.minimum(dist.imag, (np.take(tops, lvl) - z) * rise_f)
            jump = np.maximum(dist.real, in_band)
            jump = np.minimum(jump, (z - np.take(levels, lvl)) * fall_f)
            far = jump > far_m
            # a jump never passes an obstacle cell: its nearest point is >= d - res/sqrt(2) away
            r = np.where(far, r + jump, r)
            near = np.flatnonzero(~far)
            if near.size:
                ncx, ncy, ncdx, ncdy, nrz, nrt, nlim = state[:7, near]
                rj = r[near, None] + js
                cells = (ncy[:, None] + rj * ncdy[:, None]).astype(np.int32) * pw
                cells += (ncx[:, None] + rj * ncdx[:, None]).astype(np.int32)
                zj = nrz[:, None] + rj * nrt[:, None]
                bt = np.take(self.flat_bt, cells)
                hit = (zj >= bt.real) & (zj <= bt.imag) & (rj < nlim[:, None])
                first = np.argmax(hit, axis=1)
                got = np.flatnonzero(hit[np.arange(near.size), first])
                r[near] += block_m
                if got.size:
                    ids = idx[near[got]]
                    r_hit[ids] = rj[got, first[got]]
                    hit_cell[ids] = cells[got, first[got]]
                    r[near[got]] = np.inf
            alive = r < lim
            if not alive.all():
                state, r, idx = state[:, alive], r[alive], idx[alive]
        got = np.flatnonzero(np.isfinite(r_hit))
        r_fine, cell_fine = self._refine(r_hit[got], hit_cell[got], step, ray[:, got])
        r_obs = np.full(n_rays, np.inf)
        r_obs[got] = r_fine
        r_obs = r_obs.reshape(c_n, k_n)
        mat_flat = np.zeros(n_rays, dtype=np.uint8)
        mat_flat[got] = self.flat_mat[cell_fine]
        mat = mat_flat.reshape(c_n, k_n)
        ground_first = r_g < r_obs
        out = np.where(ground_first, r_g, r_obs)
        mat = np.where(ground_first, Material.GROUND, mat).astype(np.uint8)
        out[out > r_cap] = np.inf
        return out, mat

    def _refine(
        self,
        r1: np.ndarray,
        cell1: np.ndarray,
        step: np.float32,
        ray: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact entry of each ray into the obstacle first sampled inside at ``r1``.

        The sample one fine step before ``r1`` is free, and a fine step is at most one cell
        along each axis, so the ray crosses at most one x and one y cell border in between:
        the segment splits into at most three pieces, each within one cell, and the entry is
        the first point of a piece where the ray lies within that cell's interval [lo, hi].

        Args:
            r1: (N,) first sample inside an obstacle, horizontal metres.
            cell1: (N,) its flat cell.
            step: the fine sample spacing, metres.
            ray: (6, N) the rays' x, y, their steps per metre (cells), height and slope.

        Returns:
            ``(r, cell)``: horizontal entry distance (float64) and the flat cell it enters
            (``r1`` and the march's ``cell1`` where rounding hides the entry).
        """
        cx, cy, cdx, cdy, rz, rt = ray.astype(np.float64)
        b = r1.astype(np.float64)
        a = np.maximum(b - float(step), 0.0)
        # the cell borders crossed in (a, b): where floor(position) changes
        with np.errstate(divide="ignore", invalid="ignore"):
            fa, fb = np.floor(cx + a * cdx), np.floor(cx + b * cdx)
            tx = np.where(fa != fb, (np.maximum(fa, fb) - cx) / cdx, b)
            fa, fb = np.floor(cy + a * cdy), np.floor(cy + b * cdy)
            ty = np.where(fa != fb, (np.maximum(fa, fb) - cy) / cdy, b)
        t1 = np.clip(np.minimum(tx, ty), a, b)
        t2 = np.clip(np.maximum(tx, ty), a, b)
        # a level ray gets a vanishing slope: its z interval in r is then all or nothing
        inv_t = 1.0 / np.where(rt == 0, 1e-30, rt)
        pw = self.pw
        r_out = b
        cell_out = cell1
        found = np.zeros(b.shape, dtype=bool)
        for s, e in ((a, t1), (t1, t2), (t2, b)):
            m = 0.5 * (s + e)
            cell = (np.floor(cy + m * cdy) * pw + np.floor(cx + m * cdx)).astype(np.int64)
            bt = np.take(self.flat_bt, cell)
            lo, hi = bt.real.astype(np.float64), bt.imag.astype(np.float64)
            # the part of the line within [lo, hi] in z, as an interval of r (free cells:
            # lo > hi, nothing)
            with np.errstate(invalid="ignore", over="ignore"):
                u, v = (lo - rz) * inv_t, (hi - rz) * inv_t
            enter = np.maximum(s, np.minimum(u, v))
            ok = (enter <= np.minimum(e, np.maximum(u, v))) & (lo <= hi) & (e > s) & ~found
            r_out = np.where(ok, enter, r_out)
            cell_out = np.where(ok, cell, cell_out)
            found |= ok
        return r_out, cell_out

    def sweep(self, poses: np.ndarray, rng: np.random.Generator) -> Scan:
        """Simulate one sweep; see :meth:`sweeps`."""
        return self.sweeps([poses], rng)[0]

    def sweeps(self, poses: list[np.ndarray], rng: np.random.Generator) -> list[Scan]:
        """Simulate several sweeps in one vectorized cast (amortizes the march's per-step cost).

        The sensor is mounted level on the base at ``(lidar_x_m, 0, lidar_height_m)``; the
        base's attitude is ZYX Euler (REP-103, as the ground truth's quaternions), so beam
        ``d`` of the sensor frame points along ``Rz(yaw) Ry(pitch) Rx(roll) d`` in the world,
        from ``base + Rz Ry Rx (lidar_x_m, 0, lidar_height_m)``. Each beam is cast along that
        3-D ray and its point is written as ``range * d``: the cloud is rigid under any tilt.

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
        az = np.tile(az1, len(poses))[:, None]
        x, y, z, yaw, pitch, roll = (a[:, None] for a in np.concatenate(poses).T)
        cp, sp = np.cos(pitch), np.sin(pitch)
        cr, sr = np.cos(roll), np.sin(roll)
        # beam directions in the sensor (= base) frame, (C, K) per component
        u = np.cos(self.el)[None] * np.cos(az)
        v = np.cos(self.el)[None] * np.sin(az)
        w = np.broadcast_to(np.sin(self.el)[None], u.shape)
        # Ry(pitch) Rx(roll): the tilt; the yaw only turns the heading
        v1, w1 = v * cr - w * sr, v * sr + w * cr
        u2, w2 = u * cp + w1 * sp, w1 * cp - u * sp
        horiz = np.maximum(np.hypot(u2, v1), 1e-12)
        lx, lz = cfg.lidar_x_m, cfg.lidar_height_m
        # the lever arm (lx, 0, lz) through the same rotation
        ax, ay, az_ = lx * cp + lz * cr * sp, -lz * sr, lz * cr * cp - lx * sp
        origin = np.concatenate(
            [
                x + ax * np.cos(yaw) - ay * np.sin(yaw),
                y + ax * np.sin(yaw) + ay * np.cos(yaw),
                z + az_,
            ],
            axis=1,
        )
        r_h, mat = self.cast(origin, yaw + np.arctan2(v1, u2), w2 / horiz)
        rng3 = r_h / horiz  # 3-D range along the unit beam
        out = []
        for b in range(len(poses)):
            rows = slice(b * c_n, (b + 1) * c_n)
            out.append(self._points(rng3[rows], mat[rows], az1, rng))
        return out

    def _points(
        self, rng3: np.ndarray, mat: np.ndarray, az: np.ndarray, rng: np.random.Generator
    ) -> Scan:
        cfg = self.cfg
        c_n = self.n_cols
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
