"""How good a SLAM estimate is against ground truth: pose error, pose NEES (cartesian and of the
invariant error), map RMS error.

Pure math on arrays; the environment reports these in ``info`` every step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from slam_gym import se2
from slam_gym.angles import wrap_angle


def pose_error(estimate, truth) -> np.ndarray:
    """[dx, dy, dtheta] of ``estimate`` minus ``truth`` (x, y, theta), heading difference wrapped."""
    return np.array([estimate[0] - truth[0], estimate[1] - truth[1], float(wrap_angle(estimate[2] - truth[2]))])


def nees(error: np.ndarray, covariance: np.ndarray) -> float:
    """Normalised estimation error squared e^T P^-1 e (Bar-Shalom et al. 2001, sec. 5.4): chi-square
    with dim(e) degrees of freedom when the SLAM is consistent. 0.0 when the covariance is zero
    (an oracle or a start pose) or singular, or when the value is not finite."""
    if not np.count_nonzero(covariance):
        return 0.0
    # LAPACK's general solve (what np.linalg.solve calls) without numpy's wrapper overhead.
    _, _, x, singular = _dgesv(covariance, error)
    value = 0.0 if singular else float(error @ x)
    return value if math.isfinite(value) else 0.0


def invariant_nees(estimate, truth, covariance) -> float:
    """The pose NEES of the right-invariant error (Barrau and Bonnabel 2015, the error the
    default ``FeatureEKF`` keeps Gaussian): ``xi = Log(X_est X_true^-1)``, the rotation and
    translation that carry the true pose to the estimate, in exponential coordinates, against the
    covariance expressed in them, ``T^-1 P T^-T`` with ``T^-1 = [[1, 0, y], [0, 1, -x], [0, 0, 1]]``
    at the estimate (``delta_q = xi_q + xi_theta J q``, ``FeatureEKF``).

    Under a large heading error the cartesian ``nees`` of a consistent filter blows up: the map
    and the robot turned together about a point sit on an arc, whose radial offset
    (1 - cos dtheta) x distance the cartesian covariance, thin across its long axis, does not
    hold (the "banana" distribution, Long et al., RSS 2012). In exponential coordinates that turn
    is linear in dtheta, so this NEES stays chi-square with 3 degrees of freedom. For small
    errors the two agree. 0.0 where ``nees`` gives 0.0."""
    xi = se2.log(se2.compose(np.asarray(estimate, float), se2.inverse(np.asarray(truth, float))))
    T_inv = np.array([[1.0, 0.0, estimate[1]], [0.0, 1.0, -estimate[0]], [0.0, 0.0, 1.0]])
    return nees(xi, T_inv @ np.asarray(covariance, float) @ T_inv.T)


def n_duplicates(true_ids) -> int:
    """Mapped rows whose true feature another row already stands for: rows with an id >= 0 minus
    the distinct ids among them (-1: a row born from clutter, never a duplicate)."""
    if true_ids is None:
        return 0
    ids = np.asarray(true_ids)
    ids = ids[ids >= 0]
    return int(len(ids) - np.count_nonzero(np.bincount(ids))) if len(ids) else 0


def map_rmse(positions: np.ndarray, true_positions: np.ndarray) -> float:
    """RMS distance (m) between estimated and true positions (n, 2) over the rows with a true
    position (NaN rows: features born from clutter); 0.0 when there is none."""
    mapped = np.isfinite(true_positions[:, 0])
    if not np.count_nonzero(mapped):
        return 0.0
    diff = positions[mapped] - true_positions[mapped]
    return math.sqrt(float(np.vdot(diff, diff)) / len(diff))
