"""An occupancy grid built from the ``ranges`` ring laid out from the pose estimate, and
breadth-first path search on it: the map the frontier explorer and the goal follower plan on.

Yamauchi, "A frontier-based approach for autonomous exploration" (CIRA 1997): cells are
unknown, free (a ray passed through) or occupied (a ray ended there); robots plan over free cells
kept a clearance away from occupied ones.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from slam_gym import validation as check
from slam_gym.frontiers import frontier_mask

UNKNOWN, FREE, OCCUPIED = 0, 1, 2
MAX_CELLS = 4096  # a side; 16 M cells of one byte


class EvidenceGrid:
    """A square grid of ``extent`` metres at ``resolution`` metres per cell, centred on the first
    pose it is given (what falls outside is clipped onto the border).

    Parameters
    ----------
    resolution : metres per cell.
    sensor_range : how far along a ray cells are marked free, and up to which a ray's end is occupied.
    clearance : planning keeps this many metres from occupied cells (``blocked``).
    extent : the grid's side in metres (at most ``MAX_CELLS`` cells).
    """

    def __init__(self, resolution: float = 0.2, sensor_range: float = 3.0, clearance: float = 0.25,
                 extent: float = 80.0):
        self.resolution = check.number("resolution", resolution, 0.0, low_open=True)
        self.sensor_range = check.number("sensor_range", sensor_range, 0.0, low_open=True)
        self.clearance = check.number("clearance", clearance, 0.0)
        self.extent = check.number("extent", extent, 0.0, low_open=True)
        if self.extent / self.resolution > MAX_CELLS:
            raise ValueError(f"extent / resolution = {self.extent / self.resolution:.0f} cells a side; at most {MAX_CELLS}")
        self.reset()

    def reset(self) -> None:
        n = int(self.extent / self.resolution)
        self.grid = np.zeros((n, n), dtype=np.int8)  # UNKNOWN, FREE or OCCUPIED
        self.origin = None

    def cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the cells holding the (N, 2) map-frame ``points``, clipped to the grid."""
        ij = np.floor((points - self.origin) / self.resolution).astype(np.intp)
        n = self.grid.shape[0]
        return np.clip(ij[:, 1], 0, n - 1), np.clip(ij[:, 0], 0, n - 1)

    def cell(self, point) -> tuple[int, int]:
        rows, cols = self.cells(np.asarray(point, dtype=float)[None, :2])
        return int(rows[0]), int(cols[0])

    def centres(self, cells) -> list[np.ndarray]:
        """The map-frame centres of ``cells``, a sequence of (row, col)."""
        return [self.origin + (np.array([c, r]) + 0.5) * self.resolution for r, c in cells]

    def integrate(self, pose: np.ndarray, ranges: np.ndarray) -> None:
        """Mark one ring reading taken at ``pose`` (x, y, theta): ray ``k`` points along
        theta + 2 pi k / K; occupied cells stay occupied."""
        if self.origin is None:
            self.origin = pose[:2] - self.extent / 2
        k = len(ranges)
        angles = pose[2] + 2 * np.pi * np.arange(k) / k
        reach = np.minimum(ranges, self.sensor_range)
        steps = np.arange(0.0, self.sensor_range, self.resolution * 0.5)
        along = steps[None, :]
        inside = along < (reach[:, None] - self.resolution * 0.5)
        pts = pose[:2] + np.stack([np.cos(angles)[:, None] * along, np.sin(angles)[:, None] * along], -1)
        r, c = self.cells(pts[inside])
        free = self.grid[r, c] != OCCUPIED
        self.grid[r[free], c[free]] = FREE
        hit = ranges < self.sensor_range
        ends = pose[:2] + np.stack([np.cos(angles[hit]), np.sin(angles[hit])], -1) * ranges[hit, None]
        r, c = self.cells(ends)
        self.grid[r, c] = OCCUPIED

    def blocked(self) -> np.ndarray:
        """Cells within ``round(clearance / resolution)`` (at least one) 4-connected steps of an
        occupied cell: a city-block margin of about ``clearance``."""
        from scipy import ndimage

        inflate = max(1, int(round(self.clearance / self.resolution)))
        return ndimage.binary_dilation(self.grid == OCCUPIED, iterations=inflate)

    def passable_from(self, start: tuple[int, int], blocked: np.ndarray | None = None) -> np.ndarray:
        """Cells a path from ``start`` may cross: seen floor (free) not ``blocked`` (default
        ``self.blocked()``), and any cell not occupied within the clearance margin plus one cell of
        ``start``, so that a robot inside the margin (a bump or a turn brings it there, a plan
        never does) has a way out onto clear floor."""
        blocked = self.blocked() if blocked is None else blocked
        passable = (self.grid == FREE) & ~blocked
        reach = max(1, int(round(self.clearance / self.resolution))) + 1
        n_rows, n_cols = self.grid.shape
        r0, c0 = max(start[0] - reach, 0), max(start[1] - reach, 0)
        r1, c1 = min(start[0] + reach + 1, n_rows), min(start[1] + reach + 1, n_cols)
        rows, cols = np.ogrid[r0:r1, c0:c1]
        near = np.abs(rows - start[0]) + np.abs(cols - start[1]) <= reach
        passable[r0:r1, c0:c1] |= near & (self.grid[r0:r1, c0:c1] != OCCUPIED)
        return passable

    def frontier(self, blocked: np.ndarray | None = None) -> np.ndarray:
        """Frontier cells: free, not ``blocked`` (default ``self.blocked()``), and 4-adjacent to an
        unknown cell (Yamauchi 1997)."""
        blocked = self.blocked() if blocked is None else blocked
        return frontier_mask(self.grid == FREE, self.grid == UNKNOWN, blocked)


def breadth_first(start: tuple[int, int], passable: np.ndarray, stop=None,
                  window: int | None = None) -> tuple[dict, tuple[int, int] | None]:
    """Breadth-first search over 4-connected ``passable`` cells from ``start`` (which need not be
    passable); with ``window``, only cells at most that many rows and columns from ``start``.

    Returns the parent of every reached cell (``start``'s is None) and the first cell for which
    ``stop(cell)`` is true, where the search ends (None when no reached cell is).
    """
    n_rows, n_cols = passable.shape
    parent = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if stop is not None and stop(cell):
            return parent, cell
        r, c = cell
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if (0 <= nxt[0] < n_rows and 0 <= nxt[1] < n_cols and nxt not in parent and passable[nxt]
                    and (window is None or (abs(nxt[0] - start[0]) <= window and abs(nxt[1] - start[1]) <= window))):
                parent[nxt] = cell
                queue.append(nxt)
    return parent, None


def path_to(parent: dict, goal: tuple[int, int]) -> list[tuple[int, int]]:
    """The cells from the search's start to ``goal`` (a reached cell), start first."""
    cells = []
    while goal is not None:
        cells.append(goal)
        goal = parent[goal]
    return cells[::-1]
