"""Vectorised 2D geometry against wall segments: ray casting and distances.

Walls are an (N, 4) array of centre lines ``[x1, y1, x2, y2]``. Every function here is one
broadcast over rays x walls, because the ring camera casts a ray per column every step and a
Python loop over walls would dominate ``env.step()``.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def _ray_wall_parameters(
    origins: np.ndarray, directions: np.ndarray, walls: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``o_k + t * d_k = a_n + s * (b_n - a_n)`` for every ray k and wall n.

    Returns ``(t, s)``, both (K, N), from 2D cross products; parallel pairs get ``t = inf``.
    ``origins`` is (K, 2) or a single (2,) point shared by all rays.
    """
    a = walls[:, :2]
    e = walls[:, 2:] - a  # (N, 2)
    ap = a[None, :, :] - np.asarray(origins, dtype=float).reshape(-1, 1, 2)  # (K or 1, N, 2)
    d = directions[:, None, :]  # (K, 1, 2)
    denom = d[..., 0] * e[None, :, 1] - d[..., 1] * e[None, :, 0]
    num_t = ap[..., 0] * e[None, :, 1] - ap[..., 1] * e[None, :, 0]
    num_s = ap[..., 0] * d[..., 1] - ap[..., 1] * d[..., 0]
    parallel = np.abs(denom) < _EPS
    safe = np.where(parallel, 1.0, denom)
    t = np.where(parallel, np.inf, num_t / safe)
    return t, num_s / safe


def cast_rays(
    origin: np.ndarray, directions: np.ndarray, walls: np.ndarray, max_range: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First wall hit along each ray from ``origin`` with unit ``directions`` (W, 2).

    Keeps, per ray, the smallest ``t > 0`` with ``0 <= s <= 1`` (``o + t d = a + s (b - a)``, see
    ``_ray_wall_parameters``).

    Returns ``(distance, wall_index, s)``: distance in metres (``max_range`` and index -1 where
    nothing is hit), and ``s`` the hit's position along its wall as a fraction of its length.
    """
    # One origin: both ray-dependent cross products are one (W, 2) @ (2, 2N) product, the per-wall
    # one needs no ray at all (the equations of ``_ray_wall_parameters``, in fewer passes over the
    # W x N pairs). Exactly parallel pairs divide by zero and fail every comparison below; unlike
    # there, nearly parallel ones (|d x e| < 1e-12) are solved, which only matters for a ray within
    # ~1e-11 m of a wall's centre line.
    a = walls[:, :2]
    e = walls[:, 2:] - a
    ap = a - np.asarray(origin, dtype=float).reshape(2)
    n = len(walls)
    M = np.empty((2, 2 * n))
    M[0, :n], M[1, :n] = e[:, 1], -e[:, 0]  # denominators d x e
    M[0, n:], M[1, n:] = -ap[:, 1], ap[:, 0]  # numerators of s, ap x d
    products = directions @ M
    num_t = ap[:, 0] * e[:, 1] - ap[:, 1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num_t / products[:, :n]
        s = products[:, n:] / products[:, :n]
    t = np.where((t > _EPS) & (s >= 0.0) & (s <= 1.0) & (t < max_range), t, np.inf)
    idx = np.argmin(t, axis=1)
    rows = np.arange(len(directions))
    dist = t[rows, idx]
    hit = np.isfinite(dist)
    return (
        np.where(hit, dist, max_range),
        np.where(hit, idx, -1),
        np.where(hit, s[rows, idx], 0.0),
    )


def point_segment_distance(points: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point (P, 2) to each wall centre line: (P, N)."""
    a = walls[None, :, :2]
    e = walls[None, :, 2:] - walls[None, :, :2]
    p = points[:, None, :]
    length2 = np.maximum(np.sum(e * e, axis=-1), _EPS)
    s = np.clip(np.sum((p - a) * e, axis=-1) / length2, 0.0, 1.0)
    closest = a + s[..., None] * e
    return np.linalg.norm(p - closest, axis=-1)


def segments_cross(p0: np.ndarray, p1: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """For each segment p0[k] -> p1[k] (K, 2), whether it touches any wall centre line: (K,)."""
    t, s = _ray_wall_parameters(p0, p1 - p0, walls)
    return ((t >= 0.0) & (t <= 1.0) & (s >= 0.0) & (s <= 1.0)).any(axis=1)
