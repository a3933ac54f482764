"""Point features on the walls, each carrying a bar (orientation angle, length).

The first paper (Kahn & Mazor 2002, sec. II and V) gives every feature "an angle of orientation
and length" so that recognition does not rely on identities; distinct bars "correspond to walls
and corners": corners have length near zero. Here:

* corners: one feature per free angular sector at each wall junction whose opening differs
  from a straight wall (inner and outer corners, door jambs); bar length 0, bar angle the
  sector bisector (mod pi);
* markers: points along each wall face at a jittered spacing, with a bar of random world
  orientation (mod pi) and length in [0.1, 0.6] m, like posters on the wall.

Features sit just off the wall face (``offset`` from the centre line), so a wall hides the
features on its far side. How much of the bar an observation carries is the sensor's business
(``feature_distinctiveness``, see ``slam_gym.sensors.feature_sensor``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam_gym.angles import wrap_half

CORNER, MARKER = 0, 1


@dataclass(frozen=True)
class FeatureSet:
    """Ground-truth features: positions (F, 2), bar angle (F,) in [-pi/2, pi/2), bar length (F,),
    kind (F,) CORNER or MARKER."""

    positions: np.ndarray
    bar_angle: np.ndarray
    bar_length: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)


def _junction_directions(walls: np.ndarray, tol: float = 1e-6) -> dict[tuple[int, int], list[float]]:
    """Directions (rad) of the walls leaving each junction point (keys: point on a 1e-6 grid)."""
    junctions: dict[tuple[int, int], list[float]] = {}
    key = lambda x, y: (round(x / tol), round(y / tol))  # noqa: E731
    for x1, y1, x2, y2 in walls:
        junctions.setdefault(key(x1, y1), []).append(math.atan2(y2 - y1, x2 - x1))
        junctions.setdefault(key(x2, y2), []).append(math.atan2(y1 - y2, x1 - x2))
    # An endpoint that lies inside another wall (a T junction) sees that wall both ways. Each
    # junction is tested against the walls whose bounding box holds it (a few), not all of them.
    x1, y1, x2, y2 = (walls[:, k] for k in range(4))
    ex, ey = x2 - x1, y2 - y1
    order = np.argsort(np.minimum(x1, x2))
    lo_sorted = np.minimum(x1, x2)[order]
    hi_x = np.maximum(x1, x2)
    lo_y, hi_y = np.minimum(y1, y2), np.maximum(y1, y2)
    for k, dirs in junctions.items():
        px, py = k[0] * tol, k[1] * tol
        candidates = order[: np.searchsorted(lo_sorted, px + tol, side="right")]
        candidates = candidates[(hi_x[candidates] >= px - tol) & (lo_y[candidates] <= py + tol)
                                & (hi_y[candidates] >= py - tol)]
        for w in np.sort(candidates):  # in wall order, with Python floats: the same sums as one by one
            wx1, wy1, wex, wey = float(x1[w]), float(y1[w]), float(ex[w]), float(ey[w])
            length2 = wex * wex + wey * wey
            s = ((px - wx1) * wex + (py - wy1) * wey) / length2
            if 1e-9 < s < 1 - 1e-9 and abs((px - wx1) * wey - (py - wy1) * wex) / math.sqrt(length2) < tol:
                a = math.atan2(wey, wex)
                dirs += [a, a + math.pi]
    return junctions


def corner_features(walls: np.ndarray, offset: float, min_turn: float = 0.35) -> list[tuple]:
    out = []
    for (kx, ky), dirs in _junction_directions(walls).items():
        px, py = kx * 1e-6, ky * 1e-6
        dirs = np.sort(np.mod(dirs, 2 * np.pi))  # directions on [0, 2 pi) to sort, not a heading
        dirs = dirs[np.concatenate([[True], np.diff(dirs) > 1e-6])]
        gaps = np.diff(np.concatenate([dirs, [dirs[0] + 2 * np.pi]]))
        for start, width in zip(dirs, gaps):
            if abs(width - np.pi) < min_turn:
                continue
            bisector = start + width / 2
            reach = offset / max(math.sin(width / 2), 0.5) if width < 2 * np.pi - 1e-6 else offset
            out.append((px + reach * math.cos(bisector), py + reach * math.sin(bisector), bisector, 0.0))
    return out


def marker_features(
    walls: np.ndarray,
    offset: float,
    spacing: float,
    rng: np.random.Generator,
    bounds: tuple[float, float, float, float],
    end_margin: float = 0.3,
) -> list[tuple]:
    xmin, ymin, xmax, ymax = bounds
    out = []
    for x1, y1, x2, y2 in walls:
        length = math.hypot(x2 - x1, y2 - y1)
        ux, uy = (x2 - x1) / length, (y2 - y1) / length
        for side in (1.0, -1.0):
            nx, ny = -uy * side, ux * side
            pos = end_margin + rng.uniform(0.0, spacing)
            while pos < length - end_margin:
                px, py = x1 + ux * pos + nx * offset, y1 + uy * pos + ny * offset
                if xmin < px < xmax and ymin < py < ymax:  # outer faces are never seen
                    out.append((px, py, rng.uniform(-np.pi / 2, np.pi / 2), rng.uniform(0.1, 0.6)))
                pos += rng.uniform(0.6 * spacing, 1.4 * spacing)
    return out


def make_features(
    walls: np.ndarray,
    bounds: tuple[float, float, float, float],
    offset: float,
    marker_spacing: float,
    rng: np.random.Generator,
) -> FeatureSet:
    corners = corner_features(walls, offset)
    markers = marker_features(walls, offset, marker_spacing, rng, bounds)
    rows = np.array(corners + markers, dtype=float).reshape(-1, 4)
    kind = np.array([CORNER] * len(corners) + [MARKER] * len(markers), dtype=np.int8)
    return FeatureSet(
        positions=rows[:, :2].copy(),
        bar_angle=wrap_half(rows[:, 2]),
        bar_length=rows[:, 3].copy(),
        kind=kind,
    )
