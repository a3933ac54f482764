"""The ``local_map`` observation: an egocentric, heading-up top-down grid of what the robot knows.

Exploration agents act on a map built from their own pose estimate (Chaplot et al., "Learning to
Explore using Active Neural SLAM", ICLR 2020, Sec. 3: the egocentric map the policy reads). This
one is built only from the robot's knowledge, never from the ground truth:

- every step, the ring camera's depth along every ``RAY_STRIDE``-th column (the robot's own
  reading, as in the ``ranges`` observation) is laid out from the SLAM's pose *estimate* into a
  memory grid in the map frame: cells along a ray within ``sensor_range`` become *free*, the ray's
  end within that range *obstacle*, and the estimated position joins the *track*;
- the observation crops that memory around the estimated pose, rotated so that the estimated
  heading points up, and adds the SLAM's mapped features (its estimated positions) in that frame.

With ``scales`` above 1 the observation stacks coarser views of the same memory: scale ``k``
has cells ``COARSENING**k`` times larger (a cell is free, obstacle, track or feature if any of the
finer cells it covers is), so the same ``size`` cells reach ``COARSENING**k`` times farther. Active
Neural SLAM's policy reads a local and a global map for the same reason: a frontier beyond the
fine crop is invisible to a policy that sees only the fine crop, and it circles.

So under ``slam="odometry"`` the map drifts with the dead-reckoned estimate (old walls are drawn
where the robot believed it was), under ``slam=None`` (oracle pose) it is exact up to the cells,
and after a relocation the memory stays where it was drawn. The memory grid grows (doubling) to
hold whatever the estimate reaches, so its cost does not depend on the building's size.

With ``frontiers`` on, each view adds a fifth channel, ``frontier`` (``slam_gym.frontiers``,
Yamauchi 1997: the boundary between seen floor and unseen space, where exploring goes next). The
memory keeps a frontier bit, updated around the pose after every scan: free cells that are not
obstacles, are 4-adjacent to an unknown cell (neither free nor obstacle) and have no obstacle
among their 8 neighbours, so that gaps between a wall's sparse ray ends do not read as
frontiers. A coarse cell is a frontier if any finer cell it covers is (pooled like the other
channels), so the coarse views show the frontiers beyond the fine crop: a doorway's coarse cells
hold its frame and would never be frontiers by the rule itself. A policy can learn this boundary
from the free and obstacle channels; drawing it saves the CNN that work (its cost:
``docs/results.md``, environment throughput).

Layout: ``(size, size, C * scales)`` uint8, values 0 or 255, with ``C = len(channels(frontiers))``
(4, or 5 with frontiers); channels ``Ck .. Ck + C - 1`` are scale ``k``'s. Row 0 is the far
ahead edge, the last column the robot's right; the robot stands at the centre (between cells
``size/2 - 1`` and ``size/2``), ``resolution`` metres per cell.
"""

from __future__ import annotations

import numpy as np

from slam_gym import validation as check
from slam_gym.frontiers import frontier_mask

CHANNELS = ("free", "obstacle", "track", "features")
FRONTIER_CHANNEL = "frontier"  # the fifth channel of each view with ``frontiers`` on
RAY_STRIDE = 2  # every 2nd ring-camera column: 128 rays, about one cell apart at 3 m
_INITIAL_CELLS = 128  # the memory's first side length; it doubles when the estimate leaves it
MAX_CELLS = 8192  # the memory's largest side (1.2 km at 0.15 m); what falls beyond is not drawn
COARSENING = 4  # each coarser scale's cells are this many finer cells a side
MAX_SCALES = 3  # coarse grids stay aligned on doubling while COARSENING ** (MAX_SCALES - 1) divides _INITIAL_CELLS // 2


_FREE, _OBSTACLE, _TRACK, _FRONTIER = np.uint8(1), np.uint8(2), np.uint8(4), np.uint8(8)  # bits of a memory cell
# A memory cell's bits -> its (free, obstacle, track, features, frontier) channels, 0 or 255.
_CHANNELS_WITH_FRONTIER_OF = np.array([[255 * ((code >> bit) & 1) for bit in range(3)] + [0, 255 * ((code >> 3) & 1)]
                                       for code in range(16)], np.uint8)
_CHANNELS_OF = np.ascontiguousarray(_CHANNELS_WITH_FRONTIER_OF[:, :4])


def channels(frontiers: bool = False) -> tuple[str, ...]:
    """The channel names of one view: ``CHANNELS``, and ``FRONTIER_CHANNEL`` with ``frontiers``."""
    return CHANNELS + ((FRONTIER_CHANNEL,) if frontiers else ())


class LocalMap:
    """One episode's memory grid and its egocentric crop.

    Parameters
    ----------
    size : cells per side of the observation (even).
    resolution : metres per cell.
    sensor_range : how far along a ray cells are marked (the feature sensor's range, like coverage).
    ray_angles : (R,) the rays' directions relative to the heading (radians).
    scales : how many views, each ``COARSENING`` times coarser than the last (1 to ``MAX_SCALES``).
    frontiers : add each view's ``frontier`` channel (the module docstring).
    """

    def __init__(self, size: int, resolution: float, sensor_range: float, ray_angles: np.ndarray,
                 scales: int = 1, frontiers: bool = False):
        self.size, self.resolution, self.sensor_range = int(size), float(resolution), float(sensor_range)
        self.scales = check.integer("scales", scales, 1, MAX_SCALES)
        self.frontiers = bool(check.flag("frontiers", frontiers))
        angles = np.asarray(ray_angles, dtype=float)
        self._ray_cos, self._ray_sin = np.cos(angles), np.sin(angles)
        # Samples one cell apart along a ray (in cells): a cell a diagonal ray steps over is
        # crossed by its neighbours and by the next scans, which overlap this one almost wholly
        # (over 600 frontier steps half-cell sampling marks 0.06% more cells).
        self._along = np.arange(0.0, self.sensor_range / self.resolution, 1.0)
        centres = self.size / 2 - np.arange(self.size) - 0.5  # cells: forward by row, left by column
        self._forward = np.repeat(centres, self.size)  # (S*S,) cell centres in the robot frame, in cells
        self._left = np.tile(centres, self.size)
        # The crop and the rays reach this far from the pose (m): the memory always holds it.
        self._reach = max((self.size / 2 + 1) * np.sqrt(2.0) * self.resolution, self.sensor_range + self.resolution)
        # A scan changes cells within sensor_range of the pose; their 8 neighbours' frontier bits too.
        self._frontier_reach = int(np.ceil(self.sensor_range / self.resolution)) + 2
        self._corners = np.array([0, self.size - 1, self.size * (self.size - 1), self.size * self.size - 1])
        self.memory = None
        self.coarse: list[np.ndarray] = []

    def reset(self, position) -> None:
        """Clear the memory, centring a new grid on ``position`` (the start estimate)."""
        n = _INITIAL_CELLS
        self.memory = np.zeros((n, n), dtype=np.uint8)  # bits _FREE | _OBSTACLE | _TRACK | _FRONTIER; [row = y, col = x]
        # Scale k's memory: one cell per COARSENING**k fine cells a side, sharing the fine origin.
        self.coarse = [np.zeros((n // COARSENING ** k,) * 2, dtype=np.uint8) for k in range(1, self.scales)]
        self.origin = np.asarray(position, dtype=float)[:2] - 0.5 * n * self.resolution

    def integrate(self, pose, distances: np.ndarray) -> None:
        """Lay the rays' ``distances`` (R,) out from the estimated ``pose`` into the memory."""
        x, y, theta = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = np.cos(theta), np.sin(theta)
        cos = c * self._ray_cos - s * self._ray_sin  # the rays' directions in the map frame
        sin = s * self._ray_cos + c * self._ray_sin
        reach = np.minimum(distances, self.sensor_range)
        hit = distances <= self.sensor_range
        # Every sample lies within sensor_range of the pose, and the crop within _reach of it.
        r = self._reach
        fits = self._fit(x - r, y - r, x + r, y + r)
        n = self.memory.shape[0]
        inv = 1.0 / self.resolution
        col0, row0 = (x - self.origin[0]) * inv, (y - self.origin[1]) * inv
        inside = self._along[None, :] < (reach * inv - 0.5)[:, None]  # stop half a cell short of the wall
        cols = col0 + self._along[None, :] * cos[:, None]
        rows = row0 + self._along[None, :] * sin[:, None]
        end_cols = col0 + distances[hit] * inv * cos[hit]
        end_rows = row0 + distances[hit] * inv * sin[hit]
        for rs, cs, bit in ((rows[inside], cols[inside], _FREE), (end_rows, end_cols, _OBSTACLE),
                            (np.array([row0]), np.array([col0]), _TRACK)):
            if not fits:  # the memory is full: draw only what falls inside its border
                keep = (rs >= 1) & (rs < n - 1) & (cs >= 1) & (cs < n - 1)
                rs, cs = rs[keep], cs[keep]
            self._mark(rs.astype(np.intp), cs.astype(np.intp), bit)
        if self.frontiers:
            self._update_frontiers(int(row0), int(col0))

    def _update_frontiers(self, row: int, col: int) -> None:
        """Recompute the frontier bit of every cell a scan from cell (``row``, ``col``) can have
        changed (its cells, and one ring beyond, whose neighbours they are), and the coarse cells
        holding them."""
        n, reach = self.memory.shape[0], self._frontier_reach
        r0, r1 = max(row - reach, 0), min(row + reach + 1, n)
        c0, c1 = max(col - reach, 0), min(col + reach + 1, n)
        if r0 >= r1 or c0 >= c1:  # the pose is beyond a full memory: nothing was drawn
            return
        # One more ring of context: a cell's frontier bit depends on its 8 neighbours.
        lo_r, lo_c = max(r0 - 1, 0), max(c0 - 1, 0)
        context = self.memory[lo_r:min(r1 + 1, n), lo_c:min(c1 + 1, n)]
        frontier = frontier_cells(context)[r0 - lo_r:r1 - lo_r, c0 - lo_c:c1 - lo_c]
        block = self.memory[r0:r1, c0:c1]
        block &= ~_FRONTIER
        block |= frontier.astype(np.uint8) * _FRONTIER
        for k, grid in enumerate(self.coarse, start=1):
            step = COARSENING ** k
            g0, g1, h0, h1 = r0 // step, (r1 - 1) // step + 1, c0 // step, (c1 - 1) // step + 1
            fine = self.memory[g0 * step:g1 * step, h0 * step:h1 * step] & _FRONTIER
            pooled = fine.reshape(g1 - g0, step, h1 - h0, step).any(axis=(1, 3))
            cells = grid[g0:g1, h0:h1]
            cells &= ~_FRONTIER
            cells |= pooled.astype(np.uint8) * _FRONTIER

    def _mark(self, rows: np.ndarray, cols: np.ndarray, bit: np.uint8) -> None:
        """Set ``bit`` in the fine memory's cells (``rows``, ``cols``) and in the coarse cells
        holding them."""
        n = self.memory.shape[0]
        self.memory.reshape(-1)[rows * n + cols] |= bit
        for k, grid in enumerate(self.coarse, start=1):
            step = COARSENING ** k
            grid.reshape(-1)[(rows // step) * grid.shape[0] + cols // step] |= bit

    def observation(self, pose, features: np.ndarray) -> np.ndarray:
        """The ``(size, size, C * scales)`` uint8 crops around the estimated ``pose``, heading up,
        with the estimated ``features`` (n, 2), map frame."""
        views = [self._crop(self.memory, self.resolution, pose, features)]
        for k, grid in enumerate(self.coarse, start=1):
            views.append(self._crop(grid, self.resolution * COARSENING ** k, pose, features))
        return views[0] if len(views) == 1 else np.concatenate(views, axis=2)

    def _crop(self, memory: np.ndarray, resolution: float, pose, features: np.ndarray) -> np.ndarray:
        """One scale's ``(size, size, C)`` crop of ``memory`` (cells of ``resolution``, sharing
        ``origin``)."""
        x, y, theta = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = np.cos(theta), np.sin(theta)
        n = memory.shape[0]
        col0 = (x - self.origin[0]) / resolution
        row0 = (y - self.origin[1]) / resolution
        cols = col0 + c * self._forward - s * self._left
        rows = row0 + s * self._forward + c * self._left
        if self._holds(n, rows[self._corners], cols[self._corners]):  # the fine crop, unless the memory is full
            codes = memory.ravel()[rows.astype(np.intp) * n + cols.astype(np.intp)]
        else:  # a coarse crop reaches beyond what the memory has grown to: unknown there
            keep = (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
            codes = np.zeros(len(rows), np.uint8)
            codes[keep] = memory[rows[keep].astype(np.intp), cols[keep].astype(np.intp)]
        out = np.take(_CHANNELS_WITH_FRONTIER_OF if self.frontiers else _CHANNELS_OF, codes, axis=0)  # (S*S, C)
        if len(features):
            dx, dy = features[:, 0] - x, features[:, 1] - y
            forward, left = c * dx + s * dy, -s * dx + c * dy
            half = self.size / 2
            r = np.floor(half - forward / resolution).astype(np.intp)
            k = np.floor(half - left / resolution).astype(np.intp)
            keep = (r >= 0) & (r < self.size) & (k >= 0) & (k < self.size)
            out[r[keep] * self.size + k[keep], 3] = 255
        return out.reshape(self.size, self.size, out.shape[1])

    @staticmethod
    def _holds(n: int, rows: np.ndarray, cols: np.ndarray) -> bool:
        """Whether the crop's corner cells (``rows``, ``cols``: the extremes of a rotated square)
        fall inside a memory of ``n`` cells a side."""
        return bool(rows.min() >= 0 and cols.min() >= 0 and rows.max() < n and cols.max() < n)

    def _fit(self, x_lo: float, y_lo: float, x_hi: float, y_hi: float) -> bool:
        """Grow the memory (doubling, centred) until the box falls inside its border (one cell,
        never marked); False if it would need more than ``MAX_CELLS`` a side."""
        n = self.memory.shape[0]
        margin = self.resolution
        while True:
            lo_x, lo_y = self.origin + margin
            span = n * self.resolution - 2 * margin
            if x_lo >= lo_x and y_lo >= lo_y and x_hi < lo_x + span and y_hi < lo_y + span:
                return True
            if n >= MAX_CELLS:
                return False
            self.memory = _grown(self.memory)
            self.coarse = [_grown(grid) for grid in self.coarse]
            self.origin = self.origin - 0.5 * n * self.resolution
            n *= 2


def frontier_cells(codes: np.ndarray) -> np.ndarray:
    """(H, W) bool: the frontier cells (``slam_gym.frontiers``) of memory ``codes`` (bits
    ``_FREE | _OBSTACLE | _TRACK``): free, with no obstacle among their 8 neighbours (nor
    themselves), next to a cell neither free nor obstacle (the module docstring); beyond the
    array's edge counts as known."""
    obstacle = (codes & _OBSTACLE).astype(bool)
    padded = np.zeros((codes.shape[0] + 2, codes.shape[1] + 2), bool)
    padded[1:-1, 1:-1] = obstacle
    across = padded[:, :-2] | padded[:, 1:-1]  # the 3 x 3 dilation, one axis at a time
    across |= padded[:, 2:]
    near_wall = across[:-2] | across[1:-1]
    near_wall |= across[2:]
    return frontier_mask((codes & _FREE).astype(bool), ~(codes & (_FREE | _OBSTACLE)).astype(bool), near_wall)


def _grown(grid: np.ndarray) -> np.ndarray:
    """``grid`` centred in one twice its side (the memory's doubling; a coarse grid's offset is
    its fine one's divided by its coarsening, which ``_INITIAL_CELLS`` keeps whole)."""
    n = grid.shape[0]
    grown = np.zeros((2 * n, 2 * n), dtype=np.uint8)
    grown[n // 2:n // 2 + n, n // 2:n // 2 + n] = grid
    return grown
