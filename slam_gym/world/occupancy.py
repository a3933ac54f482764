"""A raster of the building: free space, the part the robot can reach, and what has been seen.

Cells are ``resolution`` metres square. A cell is *free* when its centre is clear of every wall
face, and *reachable* when the robot's circumscribed disc fits there and the cell connects to the
start pose through such cells (4-connectivity, ``scipy.ndimage.label``). Reachable cells are the
denominator of coverage and the support of random kidnap poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from slam_gym.world.geometry import point_segment_distance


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
        start: tuple[float, float],
        wall_radius: float,
        robot_radius: float,
        resolution: float = 0.1,
    ) -> "OccupancyGrid":
        xmin, ymin, xmax, ymax = bounds
        cols = int(np.ceil((xmax - xmin) / resolution))
        rows = int(np.ceil((ymax - ymin) / resolution))
        cx = xmin + (np.arange(cols) + 0.5) * resolution
        cy = ymin + (np.arange(rows) + 0.5) * resolution
        gx, gy = np.meshgrid(cx, cy)
        centres = np.stack([gx.ravel(), gy.ravel()], axis=1)
        clearance = np.empty(len(centres))
        for lo in range(0, len(centres), 8192):  # bounded memory on big buildings
            clearance[lo : lo + 8192] = point_segment_distance(centres[lo : lo + 8192], walls).min(axis=1)
        clearance = clearance.reshape(rows, cols)
        free = clearance > wall_radius
        passable = clearance > wall_radius + robot_radius
        labels, _ = ndimage.label(passable)
        grid = cls((xmin, ymin), resolution, free, np.zeros_like(free))
        r, c = grid.cell_of(np.asarray(start, dtype=float)[None, :])
        start_label = labels[r[0], c[0]]
        reachable = (labels == start_label) if start_label > 0 else np.zeros_like(free)
        return cls((xmin, ymin), resolution, free, reachable)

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
