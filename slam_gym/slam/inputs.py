"""Checks of what a SLAM is given each step (odometry, its covariance, poses), shared by the
feature SLAM and the appearance SLAM: each returns the value as a float array or raises a
``ValueError`` naming the argument, before the filter changes."""

from __future__ import annotations

import numpy as np

# Inputs beyond this magnitude (metres, radians, their squares) are no odometry or scan of a
# building: the filter's arithmetic would overflow on them, and its state turn to NaN unnoticed.
MAX_MAGNITUDE = 1e6
# Absolute positions may be geo-referenced (a UTM northing is about 5e6 m); the filter works in
# differences, so only their rounding sets a bound.
MAX_POSITION = 1e9
# A covariance asymmetric by less than this share of its largest entry is rounding (float32).
SYMMETRY_RTOL = 1e-6


def floats(name: str, value) -> np.ndarray:
    """``value`` as a float array, or a ``ValueError`` naming the argument (strings, None,
    complex numbers, ragged lists)."""
    if value is None:
        raise ValueError(f"{name} must be an array of numbers, got None")
    try:
        array = np.asarray(value)
        real = array.dtype.kind != "c"
        if real:
            return array.astype(float, copy=False)  # one conversion: the step's inputs pass here
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of numbers ({exc})") from None
    raise ValueError(f"{name} must be real numbers, got complex")


def checked_pose(name: str, pose) -> np.ndarray:
    """A pose [x, y, theta] as a finite float array (3,) within ``MAX_POSITION``, or a
    ``ValueError`` naming it."""
    pose = floats(name, pose)
    if pose.shape != (3,):
        raise ValueError(f"{name} must be [x, y, theta] of shape (3,), got shape {pose.shape}")
    if not np.isfinite(pose).all() or np.abs(pose).max() > MAX_POSITION:
        raise ValueError(f"{name} must be finite and within {MAX_POSITION:g}, got {pose.tolist()}")
    return pose


def symmetric_psd3(name: str, Q: np.ndarray) -> np.ndarray:
    """The (3, 3) ``Q`` if it is symmetric positive semi-definite: every principal minor >= 0 (to
    a relative 1e-9; on Python floats, since it runs every step). An asymmetry of rounding size
    (below a relative ``SYMMETRY_RTOL``: a covariance computed in float32) is averaged away;
    larger asymmetry, or a negative minor, raises a ``ValueError`` naming ``name``."""
    (a, b, c), (d, e, f), (g, h, i) = Q.tolist()
    scale = max(abs(a), abs(b), abs(c), abs(d), abs(e), abs(f), abs(g), abs(h), abs(i), 1e-300)
    asymmetry = max(abs(b - d), abs(c - g), abs(f - h))
    if asymmetry > SYMMETRY_RTOL * scale:
        raise ValueError(f"{name} must be symmetric")
    if asymmetry:
        Q = 0.5 * (Q + Q.T)
        (a, b, c), (_, e, f), _ = Q.tolist()
    tol = 1e-9 * scale
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    if (min(a, e, i) < -tol or min(a * e - b * b, a * i - c * c, e * i - f * f) < -tol * scale
            or det < -tol * scale * scale):
        raise ValueError(f"{name} must be positive semi-definite")
    return Q


def checked_increment(u, Q, names=("u", "Q")) -> tuple[np.ndarray, np.ndarray]:
    """An odometry increment ``u`` (3,) and its covariance ``Q`` (3, 3) as float arrays: finite,
    within ``MAX_MAGNITUDE``, ``Q`` symmetric positive semi-definite (``symmetric_psd3``); else a
    ``ValueError`` naming the one that is wrong."""
    u, Q = floats(names[0], u), floats(names[1], Q)
    for name, value, shape in ((names[0], u, (3,)), (names[1], Q, (3, 3))):
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"{name} must be finite")
        if np.abs(value).max() > MAX_MAGNITUDE:
            raise ValueError(f"{name} must lie within {MAX_MAGNITUDE:g} (metres, radians)")
    return u, symmetric_psd3(names[1], Q)


def checked_flag(name: str, value) -> bool:
    """A flag as a bool: a bool, 0 or 1 (an int or an integral float: a log read as numbers), or a
    0-d array of one; anything else (a string, an array of several) is a ``TypeError``."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)) and value in (0, 1):
        return bool(value)
    raise TypeError(f"{name} must be a bool, got {type(value).__name__} {value!r}")


def checked_ids(name: str, ids, m: int) -> np.ndarray:
    """Feature ids as int64 (m,): integers (or integral floats), -1 for clutter, else a
    ``ValueError`` naming them."""
    ids = np.asarray(ids)
    if ids.dtype.kind == "f" and np.isfinite(ids).all() and (ids == np.round(ids)).all():
        ids = ids.astype(np.int64)
    if ids.size == 0:
        ids = ids.astype(np.int64)
    if ids.dtype.kind not in "iu" or (ids.size and (ids.min() < -1 or ids.max() > np.iinfo(np.int64).max)):
        raise ValueError(f"{name} must be feature ids (integers >= 0) or -1 for clutter, got {ids.dtype} values")
    ids = ids.astype(np.int64).reshape(-1)
    if len(ids) != m:
        raise ValueError(f"{name} must have one id per observation ({m}), got {len(ids)}")
    return ids
