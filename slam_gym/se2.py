"""SE(2) poses: the one compose / inverse / between of the package, and the Lie-group operations
the pose-graph solvers need, vectorised over a leading axis.

A pose is the row ``(x, y, theta)``: the rigid motion that maps points of the body frame into the
world frame, ``p_world = R(theta) @ p_body + (x, y)``. Tangent vectors are ``(rho_x, rho_y, omega)``
in the same order, and perturbations act on the right, ``X (+) xi = X * Exp(xi)``, which is the
chart GTSAM's ``Pose2.retract`` / ``Pose2.localCoordinates`` use (full Expmap/Logmap, checked
against gtsam 4.3 in ``tests/test_posegraph_gtsam.py``).

Every function takes arrays of shape ``(..., 3)`` and returns the same leading shape. The group
operations do not wrap the heading (a pose and its heading plus 2 pi are the same element); callers
that keep a heading for display or comparison wrap it with :func:`slam_gym.angles.wrap_angle`.
"""

from __future__ import annotations

import math

import numpy as np

from slam_gym.angles import wrap_angle

# The closed forms below are written with half angles (1 - cos t = 2 sin^2(t/2)) so they do not
# cancel; series are needed only to avoid 0/0, and at |t| < 1e-2 their truncation error is < 1e-16.
_SMALL_ANGLE = 1e-2
# (t - sin t) / t^2 cancels unavoidably (relative error ~ 6 eps / t^2), so its series is used up to
# 0.1, where the first dropped term (t^9 / 39916800) is ~2e-17.
_SMALL_ANGLE_F2 = 1e-1


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` (b expressed in the frame of a)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            a[..., 2] + b[..., 2],
        ],
        axis=-1,
    )


def compose_jacobians(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (3x3 each) of ``compose(a, b)`` with respect to ``a`` and to ``b``, in the
    coordinates (x, y, theta) of the poses themselves (first-order covariance propagation of
    odometry: ``P' = F_a P F_a^T + F_b Q F_b^T``)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    f_a = np.array([[1.0, 0.0, -s * b[0] - c * b[1]], [0.0, 1.0, c * b[0] - s * b[1]], [0.0, 0.0, 1.0]])
    f_b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return f_a, f_b


def inverse(a: np.ndarray) -> np.ndarray:
    """``a^-1``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            -c * a[..., 0] - s * a[..., 1],
            s * a[..., 0] - c * a[..., 1],
            -a[..., 2],
        ],
        axis=-1,
    )


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b``: b seen from a (the predicted relative pose of an edge a -> b)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, b[..., 2] - a[..., 2]], axis=-1)


def _half_cot_terms(theta: np.ndarray) -> np.ndarray:
    """``(theta/2) * cot(theta/2)``, the diagonal of V(theta)^-1, stable at theta = 0."""
    t2 = theta * theta
    small = np.abs(theta) < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    half = 0.5 * safe
    direct = half * np.cos(half) / np.sin(half)
    series = 1.0 - t2 / 12.0 - t2 * t2 / 720.0
    return np.where(small, series, direct)


def _sinc_terms(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin(t)/t`` and ``(1 - cos t)/t``, the entries of V(theta), stable at theta = 0."""
    t2 = theta * theta
    small = np.abs(theta) < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(safe) / safe)
    b = np.where(
        small, theta * (0.5 - t2 / 24.0 + t2 * t2 / 720.0), 2.0 * np.sin(0.5 * safe) ** 2 / safe
    )
    return a, b


def _sinc_scalar(t: float) -> tuple[float, float]:
    """``_sinc_terms`` of one angle, with math rather than numpy (``exp_translation_matrix`` is
    called once per EKF update, where numpy's per-call cost on a scalar dominates)."""
    t2 = t * t
    if abs(t) < _SMALL_ANGLE:
        return 1.0 - t2 / 6.0 + t2 * t2 / 120.0, t * (0.5 - t2 / 24.0 + t2 * t2 / 720.0)
    return math.sin(t) / t, 2.0 * math.sin(0.5 * t) ** 2 / t


def exp_translation_matrix(omega: float) -> np.ndarray:
    """V(omega) (2, 2), the matrix ``exp`` takes the tangent's translation ``rho`` by."""
    a, b = _sinc_scalar(float(omega))
    return np.array([[a, -b], [b, a]])


def exp(xi: np.ndarray) -> np.ndarray:
    """SE(2) exponential: tangent ``(rho, omega)`` -> pose ``(V(omega) rho, omega)``."""
    xi = np.asarray(xi, dtype=float)
    a, b = _sinc_terms(xi[..., 2])
    return np.stack(
        [a * xi[..., 0] - b * xi[..., 1], b * xi[..., 0] + a * xi[..., 1], xi[..., 2]], axis=-1
    )


def log(pose: np.ndarray) -> np.ndarray:
    """SE(2) logarithm: ``(V(theta)^-1 t, theta)`` with theta wrapped to (-pi, pi].

    ``V^-1 = [[h, theta/2], [-theta/2, h]]`` with ``h = (theta/2) cot(theta/2)``; this is the
    translation part that makes r = Log(.) GTSAM's ``Pose2.Logmap`` rather than g2o's t2v.
    """
    pose = np.asarray(pose, dtype=float)
    theta = wrap_angle(pose[..., 2])
    h = _half_cot_terms(theta)
    half = 0.5 * theta
    tx, ty = pose[..., 0], pose[..., 1]
    return np.stack([h * tx + half * ty, -half * tx + h * ty, theta], axis=-1)


def adjoint(pose: np.ndarray) -> np.ndarray:
    """Adjoint matrix ``Ad_X`` (shape (..., 3, 3)): ``X Exp(xi) X^-1 = Exp(Ad_X xi)``."""
    pose = np.asarray(pose, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    out = np.zeros(pose.shape[:-1] + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 0, 2] = pose[..., 1]
    out[..., 1, 2] = -pose[..., 0]
    out[..., 2, 2] = 1.0
    return out


def right_jacobian_inverse(xi: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian ``Jr(xi)^-1`` (shape (..., 3, 3)).

    ``Log(Exp(xi) Exp(d)) = xi + Jr(xi)^-1 d + O(d^2)``: the factor that turns a right
    perturbation of an edge's error pose into a change of its residual.
    ``Jr = [[A, b], [0, 1]]`` with ``A = V(omega)^T`` and
    ``b = [f2 rho_x - f1 rho_y, f1 rho_x + f2 rho_y]``, ``f1 = (1 - cos w)/w^2``,
    ``f2 = (w - sin w)/w^2``; the inverse is ``[[A^-1, -A^-1 b], [0, 1]]``.
    """
    xi = np.asarray(xi, dtype=float)
    w = xi[..., 2]
    w2 = w * w
    small = np.abs(w) < _SMALL_ANGLE
    safe = np.where(small, 1.0, w)
    f1 = np.where(
        small, 0.5 - w2 / 24.0 + w2 * w2 / 720.0, 2.0 * (np.sin(0.5 * safe) / safe) ** 2
    )
    small2 = np.abs(w) < _SMALL_ANGLE_F2
    safe2 = np.where(small2, 1.0, w)
    f2 = np.where(
        small2,
        w * (1.0 / 6.0 - w2 / 120.0 + w2 * w2 / 5040.0 - w2**3 / 362880.0 + w2**4 / 39916800.0),
        (safe2 - np.sin(safe2)) / (safe2 * safe2),
    )
    rx, ry = xi[..., 0], xi[..., 1]
    b0 = f2 * rx - f1 * ry
    b1 = f1 * rx + f2 * ry
    h = _half_cot_terms(w)
    half = 0.5 * w
    out = np.zeros(xi.shape[:-1] + (3, 3))
    out[..., 0, 0] = h
    out[..., 0, 1] = -half
    out[..., 1, 0] = half
    out[..., 1, 1] = h
    out[..., 0, 2] = -(h * b0 - half * b1)
    out[..., 1, 2] = -(half * b0 + h * b1)
    out[..., 2, 2] = 1.0
    return out


def retract(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``pose * Exp(delta)``: the retraction all solvers share (GTSAM's Pose2 chart)."""
    return compose(pose, exp(delta))
