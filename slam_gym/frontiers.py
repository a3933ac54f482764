"""Frontier cells of an occupancy grid (Yamauchi, "A frontier-based approach for autonomous
exploration", CIRA 1997): seen free floor that borders unseen space, where exploring goes next.
The one definition behind the ``local_map`` observation's frontier channel and the frontier
explorer's and goal follower's plans."""

from __future__ import annotations

import numpy as np


def frontier_mask(free: np.ndarray, unknown: np.ndarray, blocked: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: cells ``free`` and not ``blocked`` with an ``unknown`` cell among their four
    neighbours; beyond the grid's edge counts as known."""
    near = np.zeros_like(unknown, dtype=bool)
    near[1:] = unknown[:-1]
    near[:-1] |= unknown[1:]
    near[:, 1:] |= unknown[:, :-1]
    near[:, :-1] |= unknown[:, 1:]
    near &= free
    if blocked is not None:
        near &= ~blocked
    return near
