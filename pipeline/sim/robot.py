"""The Husky-like robot: a pure-pursuit driver on the route, limits, terrain attitude, odometry.

The driver (the simulated teleoperator) commands ``cmd_vel`` from a lookahead
point on the route, holds the route's pace for each stretch (0.3-1.2 m/s by
default), slows down in tight places, halts and waits at the route's stops, and
on the route's swerve stretches throws the stick full left and right; the base
follows the command within its acceleration and yaw-rate limits. Odometry integrates the measured
wheel speed and yaw rate with a per-drive scale error and a random-walk yaw-rate
bias, so it drifts away from the ground truth while agreeing with it at the first
stamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipeline.sim.config import SimConfig
    from pipeline.sim.route import Clearance, Route
    from pipeline.sim.world import World

TURN_IN_PLACE_RAD = np.pi / 2  # a target further round than this is turned to on the spot
CLEARANCE_SLOW_M = 1.1  # below this clearance the driver slows to narrow_speed
STOP_REACHED_M = 0.3  # at a route stop once this close and (almost) still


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
    """Drive ``route`` for ``cfg.duration_s`` s (a Python loop per time step, not per point).

    The operator holds the route's cruise speed for the stretch (slower in tight
    places, in turns and before the end), brakes to a halt at the route's stops
    and waits there, then drives on.
    """
    dt = 1.0 / cfg.odom_hz
    n = round(cfg.duration_s * cfg.odom_hz) + 1
    path = route.xy
    n_path = len(path)
    seg = np.hypot(*np.diff(path, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    ds = float(np.median(seg)) if len(seg) else 0.1
    look_n = max(round(cfg.lookahead_m / ds), 1)
    window = max(round(2.0 / ds), 4)
    # the speed the operator wants at each route point: the stretch's cruise speed,
    # capped where the clearance within the next 3 lookaheads is tight
    cruise = route.speed if route.speed is not None else np.full(n_path, cfg.cruise_speed_mps)
    tight = np.concatenate([[0], np.cumsum(clearance.at(path) < CLEARANCE_SLOW_M)])
    ahead = np.minimum(np.arange(n_path) + 3 * look_n, n_path)
    tight_ahead = tight[ahead] > tight[:n_path]
    v_want = np.minimum(np.where(tight_ahead, cfg.narrow_speed_mps, cruise), cfg.max_speed_mps)
    v_want_l = v_want.tolist()
    arc_l = arc.tolist()
    px, py = path[:, 0], path[:, 1]
    px_l, py_l = px.tolist(), py.tolist()
    swerve_l = (route.swerve if route.swerve is not None else np.zeros(n_path, bool)).tolist()
    stops = list(route.stops)
    brake = 0.8 * cfg.max_decel_mps2  # the driver brakes a little short of the limit

    xs_o, ys_o, yaw_o = np.zeros(n), np.zeros(n), np.zeros(n)
    v_o, w_o, vc_o, wc_o = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    x, y = px_l[0], py_l[0]
    yaw = start_yaw(route)
    v = w = 0.0
    i_near = 0
    t_swerve: float | None = None
    hold_until: float | None = None
    wmax, two_pi, pi = cfg.max_yaw_rate_rps, 2 * math.pi, math.pi
    dv_up, dv_dn = cfg.max_accel_mps2 * dt, cfg.max_decel_mps2 * dt
    dw = cfg.max_yaw_accel_rps2 * dt
    for k in range(n):
        tk = k * dt
        hi = min(i_near + window, n_path)
        d2 = (px[i_near:hi] - x) ** 2 + (py[i_near:hi] - y) ** 2
        i_near += int(d2.argmin())
        j = min(i_near + look_n, n_path - 1)
        tx, ty = px_l[j] - x, py_l[j] - y
        alpha = (math.atan2(ty, tx) - yaw + pi) % two_pi - pi
        dist = max(math.hypot(tx, ty), 1e-6)
        remaining = arc_l[-1] - arc_l[i_near]
        v_des = min(v_want_l[i_near], math.sqrt(2 * cfg.max_decel_mps2 * max(remaining - 0.2, 0.0)))
        if hold_until is not None and tk >= hold_until:
            hold_until = None
            stops.pop(0)
        if hold_until is None and stops:
            to_stop = arc_l[stops[0][0]] - arc_l[i_near]
            if to_stop < STOP_REACHED_M and v < 0.02:
                hold_until = tk + stops[0][1]
            else:
                v_des = min(v_des, math.sqrt(2 * brake * max(to_stop - 0.05, 0.0)))
        if remaining < 0.15 or hold_until is not None:
            v_cmd, w_cmd = 0.0, 0.0
        elif abs(alpha) > TURN_IN_PLACE_RAD:
            v_cmd, w_cmd = 0.0, math.copysign(wmax, alpha)
        else:
            kappa = 2.0 * math.sin(alpha) / dist
            # keep the commanded turn within the yaw-rate limit by slowing down, as a driver does
            if abs(kappa) * v_des > wmax:
                v_des = wmax / abs(kappa)
            v_cmd, w_cmd = v_des, v_des * kappa
            if swerve_l[i_near]:
                # a hard swerve: full stick left and right, pursuit keeps the mean on the route
                if t_swerve is None:
                    t_swerve = tk
                phase = math.sin(two_pi * (tk - t_swerve) / cfg.swerve_period_s)
                stick = 0.0 if phase == 0 else math.copysign(wmax, phase)
                w_cmd = min(max(w_cmd + stick, -wmax), wmax)
            else:
                t_swerve = None
        vc_o[k], wc_o[k] = v_cmd, w_cmd
        v += min(max(v_cmd - v, -dv_dn), dv_up)
        w += min(max(w_cmd - w, -dw), dw)
        v = min(max(v, 0.0), cfg.max_speed_mps)
        w = min(max(w, -wmax), wmax)
        # the stored twist is the one applied over [t_k, t_k+1)
        xs_o[k], ys_o[k], yaw_o[k], v_o[k], w_o[k] = x, y, yaw, v, w
        # midpoint integration of the unicycle
        ym = yaw + 0.5 * w * dt
        x += v * math.cos(ym) * dt
        y += v * math.sin(ym) * dt
        yaw = (yaw + w * dt + pi) % two_pi - pi
    out = {"x": xs_o, "y": ys_o, "yaw": yaw_o, "v": v_o, "w": w_o, "v_cmd": vc_o, "w_cmd": wc_o}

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
