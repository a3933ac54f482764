"""Checks of what a SLAM is given each step (odometry, its covariance, poses), shared by the
feature SLAM and the appearance SLAM: each returns the value as a float array or raises a
``ValueError`` naming the argument, before the filter changes."""

from __future__ import annotations

import numpy as np

# Inputs beyond this magnitude (metres, radians, their squares) are no odometry or scan of a
# building: the filter's arithmetic would overflow on them, and its state turn to NaN unnoticed.
MAX_MAGNITUDE = 1e6


def floats(name: str, value) -> np.ndarray:
    """``value`` as a float array, or a ``ValueError`` naming the argument (strings, None,
    complex numbers, ragged lists)."""
    if value is None:
        raise ValueError(f"{name} must be an array of numbers, got None")
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real numbers, got complex")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of numbers ({exc})") from None


def checked_pose(name: str, pose) -> np.ndarray:
    """A pose [x, y, theta] as a finite float array (3,) within ``MAX_MAGNITUDE``, or a
    ``ValueError`` naming it."""
    pose = floats(name, pose)
    if pose.shape != (3,) or not np.isfinite(pose).all() or np.abs(pose).max() > MAX_MAGNITUDE:
        raise ValueError(f"{name} must be a finite [x, y, theta] of shape (3,) within {MAX_MAGNITUDE:g}, "
                         f"got shape {pose.shape}")
    return pose


def check_covariance3(name: str, Q: np.ndarray) -> None:
    """A ``ValueError`` naming ``name`` unless the (3, 3) ``Q`` is symmetric and positive
    semi-definite: every principal minor >= 0 (to a relative 1e-9; on Python floats, since it
    runs every step)."""
    (a, b, c), (d, e, f), (g, h, i) = Q.tolist()
    scale = max(abs(a), abs(b), abs(c), abs(e), abs(f), abs(i), 1e-300)
    tol = 1e-9 * scale
    if abs(b - d) > tol or abs(c - g) > tol or abs(f - h) > tol:
        raise ValueError(f"{name} must be symmetric")
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    if (min(a, e, i) < -tol or min(a * e - b * b, a * i - c * c, e * i - f * f) < -tol * scale
            or det < -tol * scale * scale):
        raise ValueError(f"{name} must be positive semi-definite")


def checked_increment(u, Q, names=("u", "Q")) -> tuple[np.ndarray, np.ndarray]:
    """An odometry increment ``u`` (3,) and its covariance ``Q`` (3, 3) as float arrays: finite,
    within ``MAX_MAGNITUDE``, ``Q`` symmetric positive semi-definite; else a ``ValueError``
    naming the one that is wrong."""
    u, Q = floats(names[0], u), floats(names[1], Q)
    for name, value, shape in ((names[0], u, (3,)), (names[1], Q, (3, 3))):
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"{name} must be finite")
        if np.abs(value).max() > MAX_MAGNITUDE:
            raise ValueError(f"{name} must lie within {MAX_MAGNITUDE:g} (metres, radians)")
    check_covariance3(names[1], Q)
    return u, Q
