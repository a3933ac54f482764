"""Seeded random buildings: a grid of rooms of random sizes, one corridor row, and doors.

The doors of a random spanning tree over the rooms (the corridor counts as one room) make every
room reachable; extra doors with probability ``loop_probability`` close loops so paths can cross
themselves. Everything is drawn from ``np.random.default_rng(seed)``: a seed is a building.
"""

from __future__ import annotations

import numpy as np

from slam_gym.world.layout import Layout, Room, wall_with_doors

DOOR_WIDTH = 0.9
_DOOR_MARGIN = 0.35


def random_layout(seed: int, loop_probability: float = 0.25) -> Layout:
    rng = np.random.default_rng(seed)
    n_cols = int(rng.integers(3, 6))
    n_rows = int(rng.integers(3, 5))
    widths = rng.uniform(3.0, 5.0, n_cols)
    heights = rng.uniform(3.0, 4.5, n_rows)
    corridor = int(rng.integers(1, n_rows - 1))
    heights[corridor] = rng.uniform(1.4, 2.0)
    xs = np.concatenate([[0.0], np.cumsum(widths)])
    ys = np.concatenate([[0.0], np.cumsum(heights)])

    def node(col: int, row: int) -> int:
        return n_cols * n_rows if row == corridor else row * n_cols + col

    # Candidate doors: every interior cell boundary that separates two different nodes.
    # ("h", col, row): the horizontal boundary y = ys[row] above cell (col, row - 1).
    candidates = []
    for row in range(1, n_rows):
        for col in range(n_cols):
            candidates.append((("h", col, row), node(col, row - 1), node(col, row)))
    for col in range(1, n_cols):
        for row in range(n_rows):
            if row != corridor:
                candidates.append((("v", col, row), node(col - 1, row), node(col, row)))
    order = rng.permutation(len(candidates))
    parent = list(range(n_cols * n_rows + 1))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    doors = set()
    for k in order:
        key, a, b = candidates[k]
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            doors.add(key)
        elif rng.random() < loop_probability:
            doors.add(key)

    def door_at(length: float) -> tuple[tuple[float, float], ...]:
        lo, hi = _DOOR_MARGIN + DOOR_WIDTH / 2, length - _DOOR_MARGIN - DOOR_WIDTH / 2
        return ((float(rng.uniform(lo, hi)), DOOR_WIDTH),)

    walls: list[list[float]] = []
    for row in range(n_rows + 1):
        for col in range(n_cols):
            x0, x1, y = xs[col], xs[col + 1], ys[row]
            opening = door_at(x1 - x0) if ("h", col, row) in doors else ()
            walls += wall_with_doors(x0, y, x1, y, opening)
    for col in range(n_cols + 1):
        for row in range(n_rows):
            if row == corridor and 0 < col < n_cols:
                continue
            x, y0, y1 = xs[col], ys[row], ys[row + 1]
            opening = door_at(y1 - y0) if ("v", col, row) in doors else ()
            walls += wall_with_doors(x, y0, x, y1, opening)
    rooms = [Room("corridor", xs[0], ys[corridor], xs[-1], ys[corridor + 1])]
    for row in range(n_rows):
        if row == corridor:
            continue
        for col in range(n_cols):
            rooms.append(Room(f"room_{row}_{col}", xs[col], ys[row], xs[col + 1], ys[row + 1]))
    start_x = float(xs[0] + 0.5 * widths[0])
    start_y = float(0.5 * (ys[corridor] + ys[corridor + 1]))
    return Layout(
        walls=np.array(walls, dtype=float),
        rooms=tuple(rooms),
        start=(start_x, start_y, 0.0),
        name=f"random-{seed}",
    )
