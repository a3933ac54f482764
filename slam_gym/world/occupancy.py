"""A raster of the building: free space, the part the robot can reach, and what has been seen.

Cells are ``resolution`` metres square. A cell is *free* when its centre is clear of every wall
face, and *reachable* when the robot's circumscribed disc fits there and the cell connects to the
start pose through such cells (4-connectivity, ``scipy.ndimage.label``); without a start pose, the
largest such region is reachable. Reachable cells are the denominator of coverage and the support
of random kidnap poses.

Only whether a cell's clearance exceeds the wall radius (free) and the wall radius plus the
robot's (passable) matters, so the grid is built in tiles, each against the walls that come within
that margin of it: the cost grows with the cells and the walls near each, not their product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from slam_gym.world.geometry import point_segment_distance

_TILE = 64  # cells per side of a tile (6.4 m at 0.1 m)


@dataclass(frozen=True)
class OccupancyGrid:
    origin: tuple[float, float]
    resolution: float
    free: np.ndarray  # (rows, cols) bool, row = y index
    reachable: np.ndarray  # (rows, cols) bool

    @classmethod
    def build(
        cls,
        walls: np.ndarray,
        bounds: tuple[float, float, float, float],
        start: tuple[float, float] | None,
        wall_radius: float,
        robot_radius: float,
        resolution: float = 0.1,
    ) -> "OccupancyGrid":
        xmin, ymin, xmax, ymax = bounds
        cols = int(np.ceil((xmax - xmin) / resolution))
        rows = int(np.ceil((ymax - ymin) / resolution))
        cx = xmin + (np.arange(cols) + 0.5) * resolution
        cy = ymin + (np.arange(rows) + 0.5) * resolution
        margin = wall_radius + robot_radius
        clearance = np.full((rows, cols), np.inf)  # inf: no wall within the margin
        lo_x, hi_x = np.minimum(walls[:, 0], walls[:, 2]), np.maximum(walls[:, 0], walls[:, 2])
        lo_y, hi_y = np.minimum(walls[:, 1], walls[:, 3]), np.maximum(walls[:, 1], walls[:, 3])
        for r0 in range(0, rows, _TILE):
            for c0 in range(0, cols, _TILE):
                tx, ty = cx[c0:c0 + _TILE], cy[r0:r0 + _TILE]
                near = ((lo_x <= tx[-1] + margin) & (hi_x >= tx[0] - margin)
                        & (lo_y <= ty[-1] + margin) & (hi_y >= ty[0] - margin))
                if not near.any():
                    continue
                gx, gy = np.meshgrid(tx, ty)
                centres = np.stack([gx.ravel(), gy.ravel()], axis=1)
                d = point_segment_distance(centres, walls[near]).min(axis=1)
                clearance[r0:r0 + _TILE, c0:c0 + _TILE] = d.reshape(len(ty), len(tx))
        free = clearance > wall_radius
        passable = clearance > margin
        labels, n = ndimage.label(passable)
        grid = cls((xmin, ymin), resolution, free, np.zeros_like(free))
        if start is None:  # the largest region the robot fits in
            sizes = np.bincount(labels.ravel())[1:] if n else np.zeros(0)
            start_label = int(np.argmax(sizes)) + 1 if len(sizes) else 0
        else:
            r, c = grid.cell_of(np.asarray(start, dtype=float)[None, :])
            start_label = labels[r[0], c[0]]
        reachable = (labels == start_label) if start_label > 0 else np.zeros_like(free)
        return cls((xmin, ymin), resolution, free, reachable)

    def reachable_point_near(self, point) -> tuple[float, float]:
        """The centre of the reachable cell nearest ``point`` (ValueError when none is)."""
        rows, cols = np.nonzero(self.reachable)
        if len(rows) == 0:
            raise ValueError("no cell of the building is large enough for the robot")
        centres = self.cell_centres(rows, cols)
        k = int(np.argmin(np.hypot(centres[:, 0] - point[0], centres[:, 1] - point[1])))
        return float(centres[k, 0]), float(centres[k, 1])

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) indices of points (P, 2), clipped into the grid."""
        rows, cols = self.free.shape
        c = np.floor((points[:, 0] - self.origin[0]) / self.resolution).astype(np.intp)
        r = np.floor((points[:, 1] - self.origin[1]) / self.resolution).astype(np.intp)
        return np.clip(r, 0, rows - 1), np.clip(c, 0, cols - 1)

    def cell_centres(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return np.stack(
            [self.origin[0] + (cols + 0.5) * self.resolution, self.origin[1] + (rows + 0.5) * self.resolution],
            axis=1,
        )

    @property
    def cell_area(self) -> float:
        return self.resolution**2
