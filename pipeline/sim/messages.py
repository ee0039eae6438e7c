"""ROS 2 message objects of the simulated Husky (built from rosbags' Humble typestore)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

# PointField datatypes (sensor_msgs/PointField)
_FLOAT32 = 7
_UINT16 = 4
POSE_VARIANCE = (0.01, 0.01, 1e6, 1e6, 1e6, 0.03)  # x y z roll pitch yaw: planar EKF
TWIST_VARIANCE = (0.002, 1e6, 1e6, 1e6, 1e6, 0.004)


def quat_from_euler(
    roll: np.ndarray | float, pitch: np.ndarray | float, yaw: np.ndarray | float
) -> np.ndarray:
    """(…, 4) quaternions x, y, z, w of ZYX Euler angles."""
    roll, pitch, yaw = np.asarray(roll), np.asarray(pitch), np.asarray(yaw)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def _cov(diag: tuple[float, ...]) -> np.ndarray:
    c = np.zeros(36, dtype=np.float64)
    c[::7] = diag
    return c


class MessageFactory:
    """Builds the messages; one instance per typestore."""

    def __init__(self, store: Typestore) -> None:
        self.t: dict[str, Any] = dict(store.types)
        self._pose_cov = _cov(POSE_VARIANCE)
        self._twist_cov = _cov(TWIST_VARIANCE)

    def header(self, stamp_ns: int, frame_id: str) -> object:
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        return self.t["std_msgs/msg/Header"](
            stamp=self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
        )

    def _vec(self, x: float, y: float, z: float) -> object:
        return self.t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def _quat(self, q: np.ndarray) -> object:
        return self.t["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        )

    def transform(
        self, stamp_ns: int, parent: str, child: str, xyz: tuple[float, float, float], q: np.ndarray
    ) -> object:
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](
                translation=self._vec(*xyz), rotation=self._quat(q)
            ),
        )

    def tf(self, transforms: list[object]) -> object:
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def odometry(
        self, stamp_ns: int, x: float, y: float, yaw: float, vx: float, wz: float
    ) -> object:
        q = quat_from_euler(np.float64(0.0), np.float64(0.0), np.float64(yaw))
        pose = self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=self._quat(q),
        )
        twist = self.t["geometry_msgs/msg/Twist"](
            linear=self._vec(vx, 0.0, 0.0), angular=self._vec(0.0, 0.0, wz)
        )
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, "odom"),
            child_frame_id="base_link",
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose, covariance=self._pose_cov
            ),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=self._twist_cov
            ),
        )

    def twist(self, vx: float, wz: float) -> object:
        return self.t["geometry_msgs/msg/Twist"](
            linear=self._vec(vx, 0.0, 0.0), angular=self._vec(0.0, 0.0, wz)
        )

    def pointcloud(self, stamp_ns: int, frame_id: str, points: np.ndarray) -> object:
        """An unorganized cloud (height 1) from a structured array of ``point_dtype``."""
        pf = self.t["sensor_msgs/msg/PointField"]
        names = points.dtype.names or ()
        fields = [
            pf(
                name=n,
                offset=int(points.dtype.fields[n][1]),  # type: ignore[index]
                datatype=_UINT16 if n == "ring" else _FLOAT32,
                count=1,
            )
            for n in names
        ]
        step = int(points.dtype.itemsize)
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, frame_id),
            height=1,
            width=int(points.size),
            fields=fields,
            is_bigendian=False,
            point_step=step,
            row_step=step * int(points.size),
            data=np.ascontiguousarray(points).view(np.uint8).reshape(-1),
            is_dense=True,
        )
