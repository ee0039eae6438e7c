"""The Husky-like robot: a pure-pursuit driver on the route, limits, terrain attitude, odometry.

The driver (the simulated teleoperator) commands ``cmd_vel`` from a lookahead
point on the route, slows down in tight places, and on the route's swerve
stretches throws the stick full left and right; the base follows the command
within its acceleration and yaw-rate limits. Odometry integrates the measured
wheel speed and yaw rate with a per-drive scale error and a random-walk yaw-rate
bias, so it drifts away from the ground truth while agreeing with it at the first
stamp.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipeline.sim.config import SimConfig
    from pipeline.sim.route import Clearance, Route
    from pipeline.sim.world import World

TURN_IN_PLACE_RAD = np.pi / 2  # a target further round than this is turned to on the spot
CLEARANCE_SLOW_M = 1.1  # below this clearance the driver slows to narrow_speed
STOP_DIST_M = 1.5  # start braking this far before the route's end


@dataclass
class Drive:
    """One drive sampled at ``odom_hz``: ground truth (world frame), commands, odometry.

    ``odom_*`` are in the odom frame, whose origin is the true start pose.
    """

    t: np.ndarray  # (T,) seconds since start
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray  # base_link on the ground
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    v: np.ndarray  # true forward speed
    w: np.ndarray  # true yaw rate
    v_cmd: np.ndarray
    w_cmd: np.ndarray
    odom_x: np.ndarray
    odom_y: np.ndarray
    odom_yaw: np.ndarray
    odom_v: np.ndarray
    odom_w: np.ndarray

    @property
    def start(self) -> tuple[float, float, float, float]:
        """The true start pose (x, y, z, yaw) in the world: the odom frame's origin."""
        return float(self.x[0]), float(self.y[0]), float(self.z[0]), float(self.yaw[0])

    def truth_in_odom(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ground-truth x, y, z, yaw expressed in the odom frame."""
        x0, y0, z0, yaw0 = self.start
        c, s = np.cos(yaw0), np.sin(yaw0)
        dx, dy = self.x - x0, self.y - y0
        return c * dx + s * dy, -s * dx + c * dy, self.z - z0, _wrap(self.yaw - yaw0)


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi)


def start_yaw(route: Route) -> float:
    """The initial heading: the route's first direction, snapped to a quarter turn.

    A quarter-turn start keeps the odom-frame occupancy grid an exact rotation of
    the world grid (no resampling error in the map's ground truth).
    """
    d = route.xy[min(10, len(route.xy) - 1)] - route.xy[0]
    heading = float(np.arctan2(d[1], d[0])) if np.hypot(*d) > 0 else 0.0
    return float(np.round(heading / (np.pi / 2)) * (np.pi / 2))


def attitude(
    world: World, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll of a base resting on the ground (REP-103: pitch > 0 is nose down)."""
    e = 0.3  # half the wheelbase-ish baseline over which the slope is felt
    gx = (world.ground_at(np.stack([x + e, y], -1)) - world.ground_at(np.stack([x - e, y], -1))) / (
        2 * e
    )
    gy = (world.ground_at(np.stack([x, y + e], -1)) - world.ground_at(np.stack([x, y - e], -1))) / (
        2 * e
    )
    forward = gx * np.cos(yaw) + gy * np.sin(yaw)
    left = -gx * np.sin(yaw) + gy * np.cos(yaw)
    return -np.arctan(forward), np.arctan(left)


def drive(
    world: World, route: Route, clearance: Clearance, cfg: SimConfig, rng: np.random.Generator
) -> Drive:
    """Drive ``route`` for ``cfg.duration_s`` s (a Python loop per time step, not per point)."""
    dt = 1.0 / cfg.odom_hz
    n = round(cfg.duration_s * cfg.odom_hz) + 1
    path = route.xy
    seg = np.hypot(*np.diff(path, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    path_clear = clearance.at(path)
    ds = float(np.median(seg)) if len(seg) else 0.1
    look_n = max(round(cfg.lookahead_m / ds), 1)
    window = max(round(2.0 / ds), 4)

    out = {k: np.zeros(n) for k in ("x", "y", "yaw", "v", "w", "v_cmd", "w_cmd")}
    x, y = float(path[0, 0]), float(path[0, 1])
    yaw = start_yaw(route)
    v = w = 0.0
    i_near = 0
    swerve = route.swerve if route.swerve is not None else np.zeros(len(path), dtype=bool)
    t_swerve: float | None = None
    for k in range(n):
        hi = min(i_near + window, len(path))
        d2 = (path[i_near:hi, 0] - x) ** 2 + (path[i_near:hi, 1] - y) ** 2
        i_near += int(np.argmin(d2))
        j = min(i_near + look_n, len(path) - 1)
        tx, ty = path[j, 0] - x, path[j, 1] - y
        alpha = float(_wrap(np.array(np.arctan2(ty, tx) - yaw)))
        dist = max(float(np.hypot(tx, ty)), 1e-6)
        remaining = float(arc[-1] - arc[i_near])
        # the operator's speed: cruise, slower in tight places and before the end
        ahead = path_clear[i_near : min(i_near + 3 * look_n, len(path))]
        v_des = cfg.narrow_speed_mps if ahead.min() < CLEARANCE_SLOW_M else cfg.cruise_speed_mps
        v_des = min(
            v_des, cfg.max_speed_mps, np.sqrt(2 * cfg.max_decel_mps2 * max(remaining - 0.2, 0.0))
        )
        if remaining < 0.15:
            v_cmd, w_cmd = 0.0, 0.0
        elif abs(alpha) > TURN_IN_PLACE_RAD:
            v_cmd, w_cmd = 0.0, float(np.sign(alpha)) * cfg.max_yaw_rate_rps
        else:
            kappa = 2.0 * np.sin(alpha) / dist
            # keep the commanded turn within the yaw-rate limit by slowing down, as a driver does
            if abs(kappa) * v_des > cfg.max_yaw_rate_rps:
                v_des = cfg.max_yaw_rate_rps / abs(kappa)
            v_cmd, w_cmd = float(v_des), float(v_des * kappa)
            if swerve[i_near]:
                # a hard swerve: full stick left and right, pursuit keeps the mean on the route
                if t_swerve is None:
                    t_swerve = k * dt
                phase = np.sin(2 * np.pi * (k * dt - t_swerve) / cfg.swerve_period_s)
                w_cmd = float(
                    np.clip(
                        w_cmd + np.sign(phase) * cfg.max_yaw_rate_rps,
                        -cfg.max_yaw_rate_rps,
                        cfg.max_yaw_rate_rps,
                    )
                )
            else:
                t_swerve = None
        out["v_cmd"][k], out["w_cmd"][k] = v_cmd, w_cmd
        v += float(np.clip(v_cmd - v, -cfg.max_decel_mps2 * dt, cfg.max_accel_mps2 * dt))
        w += float(np.clip(w_cmd - w, -cfg.max_yaw_accel_rps2 * dt, cfg.max_yaw_accel_rps2 * dt))
        v = float(np.clip(v, 0.0, cfg.max_speed_mps))
        w = float(np.clip(w, -cfg.max_yaw_rate_rps, cfg.max_yaw_rate_rps))
        # the stored twist is the one applied over [t_k, t_k+1)
        out["x"][k], out["y"][k], out["yaw"][k], out["v"][k], out["w"][k] = x, y, yaw, v, w
        # midpoint integration of the unicycle
        ym = yaw + 0.5 * w * dt
        x += v * np.cos(ym) * dt
        y += v * np.sin(ym) * dt
        yaw = float(_wrap(np.array(yaw + w * dt)))

    t = np.arange(n) * dt
    xs, ys, yaws = out["x"], out["y"], out["yaw"]
    z = world.ground_at(np.stack([xs, ys], axis=-1))
    pitch, roll = attitude(world, xs, ys, yaws)

    # odometry: wheel-slip scale error and a yaw-rate bias that wanders (a cheap IMU)
    scale = 1.0 + rng.normal(0.0, cfg.odom_scale_sigma)
    bias = rng.normal(0.0, cfg.yaw_bias_sigma_rps) + np.cumsum(
        rng.normal(0.0, cfg.yaw_bias_walk_rps_sqrt_s * np.sqrt(dt), size=n)
    )
    v_meas = out["v"] * scale + rng.normal(0.0, cfg.odom_speed_noise_mps, size=n) * (out["v"] > 0)
    w_meas = out["w"] + bias + rng.normal(0.0, cfg.odom_yaw_rate_noise_rps, size=n)
    oyaw = np.concatenate([[0.0], np.cumsum(w_meas[:-1] * dt)])
    mid = oyaw[:-1] + 0.5 * w_meas[:-1] * dt
    ox = np.concatenate([[0.0], np.cumsum(v_meas[:-1] * np.cos(mid) * dt)])
    oy = np.concatenate([[0.0], np.cumsum(v_meas[:-1] * np.sin(mid) * dt)])
    return Drive(
        t=t,
        x=xs,
        y=ys,
        z=z,
        yaw=yaws,
        pitch=pitch,
        roll=roll,
        v=out["v"],
        w=out["w"],
        v_cmd=out["v_cmd"],
        w_cmd=out["w_cmd"],
        odom_x=ox,
        odom_y=oy,
        odom_yaw=_wrap(oyaw),
        odom_v=v_meas,
        odom_w=w_meas,
    )
