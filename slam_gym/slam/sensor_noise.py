"""The sensor noise R of a scan's [range, bearing] observations: one covariance (2, 2) shared by
every observation (the simulated sensor's), or one per observation (m, 2, 2) (a real sensor whose
noise grows with range, or a log that records it).

Every consumer of R (individual and joint compatibility, JCBB, the EKF update, feature
initialisation, relocation) takes either form; the functions here are the only place that tells
them apart, and a shared R keeps the cheaper path (a cached block diagonal, scalar gates).
"""

from __future__ import annotations

import math

import numpy as np

_RB_CACHE: dict = {}


def repeated_block_diag(k: int, R: np.ndarray) -> np.ndarray:
    """blockdiag(R, ..., R) (k blocks), cached: the sensor noise is the same scan after scan."""
    key = (k, R.tobytes())
    Rb = _RB_CACHE.get(key)
    if Rb is None:
        if len(_RB_CACHE) > 256:
            _RB_CACHE.clear()
        Rb = np.kron(np.eye(k), R)
        Rb.flags.writeable = False
        _RB_CACHE[key] = Rb
    return Rb


def block_diag_stack(blocks: np.ndarray) -> np.ndarray:
    """(k, a, b) stack -> (k*a, k*b) block-diagonal matrix."""
    k, a, b = blocks.shape
    out = np.zeros((k, a, k, b))
    ar = np.arange(k)
    out[ar, :, ar, :] = blocks
    return out.reshape(k * a, k * b)


# A variance beyond this (m^2, rad^2) is no sensor's: the filter's arithmetic would overflow on it.
MAX_VARIANCE = 1e6


def checked(R, m: int) -> np.ndarray:
    """``R`` as a float array: (2, 2), or (m, 2, 2) with one covariance per observation (collapsed
    to (2, 2) when all are equal). Raises ``ValueError`` unless each is finite, within
    ``MAX_VARIANCE``, symmetric and positive definite."""
    R = np.asarray(R, dtype=float)
    if R.shape == (2, 2):
        # One covariance for the scan (the environment's every step): four floats checked directly.
        (a, b), (c, d) = R.tolist()
        if not all(math.isfinite(v) and abs(v) <= MAX_VARIANCE for v in (a, b, c, d)):
            raise ValueError(f"R must be finite and within {MAX_VARIANCE:g}")
        if abs(b - c) > 1e-15 + 1e-9 * abs(c):
            raise ValueError("R must be symmetric")
        if not (a > 0.0 and a * d - b * c > 0.0):
            raise ValueError("R must be positive definite")
        return R
    if R.shape != (m, 2, 2):
        raise ValueError(f"R must have shape (2, 2) or one (2, 2) per observation ({m}, 2, 2), got {R.shape}")
    if not np.isfinite(R).all() or np.abs(R).max(initial=0.0) > MAX_VARIANCE:
        raise ValueError(f"R must be finite and within {MAX_VARIANCE:g}")
    stack = R.reshape(-1, 2, 2)
    if not np.allclose(stack[:, 0, 1], stack[:, 1, 0], rtol=1e-9, atol=1e-15):
        raise ValueError("R must be symmetric")
    if not ((stack[:, 0, 0] > 0.0) & (stack[:, 0, 0] * stack[:, 1, 1] - stack[:, 0, 1] * stack[:, 1, 0] > 0.0)).all():
        raise ValueError("R must be positive definite")
    if R.ndim == 3 and m and (R == R[0]).all():
        return R[0]
    return R


def is_shared(R: np.ndarray) -> bool:
    """Whether ``R`` is one covariance for every observation."""
    return R.ndim == 2


def rows(R: np.ndarray, index) -> np.ndarray:
    """The noise of observations ``index`` (any numpy index into the scan)."""
    return R if R.ndim == 2 else R[index]


def stack(R: np.ndarray, m: int) -> np.ndarray:
    """(m, 2, 2): one covariance per observation (a read-only broadcast of a shared one)."""
    return np.broadcast_to(R, (m, 2, 2)) if R.ndim == 2 else R


def entries(R: np.ndarray):
    """(r00, r01, r11): R's entries (r01 the mean of the off-diagonal pair) as floats for a shared
    R, else as (m, 1) columns, so that ``s + r`` broadcasts over (m, n) observation-feature tables."""
    if R.ndim == 2:
        return float(R[0, 0]), 0.5 * float(R[0, 1] + R[1, 0]), float(R[1, 1])
    return R[:, 0, 0, None], 0.5 * (R[:, 0, 1] + R[:, 1, 0])[:, None], R[:, 1, 1, None]


def at_pairings(a, obs, feats):
    """The entries at the pairings (``obs`` (k,), ``feats`` (k,)) of a table computed from R's
    ``entries``: (n,) per feature or (m, n) per observation and feature, a float or (m, 1) per
    observation."""
    if np.ndim(a) == 0:
        return a
    if a.shape[-1] == 1 and a.ndim == 2:
        return a[obs, 0]
    return a[feats] if a.ndim == 1 else a[obs, feats]


def block_diagonal(R: np.ndarray, k: int) -> np.ndarray:
    """blockdiag(R_1, ..., R_k) (2k, 2k) of k observations (``R`` already their rows)."""
    return repeated_block_diag(k, R) if R.ndim == 2 else block_diag_stack(R)


def add_block_diagonals(S: np.ndarray, R: np.ndarray, obs: np.ndarray) -> None:
    """Add to each of K innovation covariances ``S`` (K, 2h, 2h) the noise of its observations
    ``obs`` (K, h), in place."""
    K, h = obs.shape
    if R.ndim == 2:
        S += repeated_block_diag(h, R)
        return
    blocks = S.reshape(K, h, 2, h, 2)
    k = np.arange(h)
    # advanced indices split by a slice go first: the selection is (h, K, 2, 2)
    blocks[:, k, :, k, :] += np.swapaxes(R[obs], 0, 1)
