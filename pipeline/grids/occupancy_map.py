"""The occupancy map file (``map/<bag_id>/occupancy.npz``) and its coordinates.

Arrays are indexed ``[iy, ix]``; the centre of cell (iy, ix) is
``origin + (ix + 0.5, iy + 0.5) * resolution`` in the odom frame.

Keys in the npz:
- ``grid``: uint8, 0 free, 100 occupied, 255 unknown;
- ``lethal``: bool, occupied dilated by the inflation radius (and unknown, where
  ``unknown_is_lethal``); A* never enters these cells;
- ``cost``: float32 >= 0, the clearance cost added per metre of travel, inf on lethal;
- ``origin``: float64 (2,), ``resolution``: float64 scalar,
- ``inflation_m``: float64 scalar.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.atomic import write_npz
from pipeline.errors import InputNotFoundError

FREE = 0
OCCUPIED = 100
UNKNOWN = 255


@dataclass
class OccupancyMap:
    grid: np.ndarray
    lethal: np.ndarray
    cost: np.ndarray
    origin: np.ndarray
    resolution: float
    inflation_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid.shape[0]), int(self.grid.shape[1]))

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(…, 2) world xy -> (…, 2) integer (iy, ix); may lie outside the grid."""
        ij = np.floor((np.asarray(xy, dtype=np.float64) - self.origin) / self.resolution)
        return np.asarray(ij[..., ::-1].astype(np.int64))

    def cell_to_world(self, iyx: np.ndarray) -> np.ndarray:
        """(…, 2) (iy, ix) -> (…, 2) world xy of the cell centres."""
        iyx = np.asarray(iyx, dtype=np.float64)
        xy: np.ndarray = self.origin + (iyx[..., ::-1] + 0.5) * self.resolution
        return xy

    def inside(self, iyx: np.ndarray) -> np.ndarray:
        iyx = np.asarray(iyx)
        h, w = self.shape
        return (iyx[..., 0] >= 0) & (iyx[..., 0] < h) & (iyx[..., 1] >= 0) & (iyx[..., 1] < w)

    def save(self, path: Path) -> None:
        write_npz(
            Path(path),
            grid=self.grid.astype(np.uint8),
            lethal=self.lethal.astype(bool),
            cost=self.cost.astype(np.float32),
            origin=np.asarray(self.origin, dtype=np.float64),
            resolution=np.float64(self.resolution),
            inflation_m=np.float64(self.inflation_m),
        )

    @classmethod
    def load(cls, path: Path) -> OccupancyMap:
        path = Path(path)
        if not path.is_file():
            raise InputNotFoundError(f"{path}: no occupancy map; run 'drift-data map' first")
        with np.load(path) as z:
            return cls(
                grid=z["grid"],
                lethal=z["lethal"],
                cost=z["cost"],
                origin=z["origin"],
                resolution=float(z["resolution"]),
                inflation_m=float(z["inflation_m"]),
            )
