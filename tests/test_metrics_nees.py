"""The pose NEES of the invariant error (``metrics.invariant_nees``) against the cartesian one:
equal for small errors, and chi-square where a consistent filter's heading error is large."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam_gym import metrics, se2
from slam_gym.slam.ekf import FeatureEKF


def test_small_errors_give_the_cartesian_nees():
    rng = np.random.default_rng(0)
    truth = np.array([4.0, -3.0, 0.7])
    A = rng.normal(size=(3, 3))
    P = A @ A.T * 1e-3 + np.diag([1e-3, 1e-3, 1e-4])
    for _ in range(20):
        est = truth + rng.multivariate_normal(np.zeros(3), P) * 1e-2
        cartesian = metrics.nees(metrics.pose_error(est, truth), P)
        assert metrics.invariant_nees(est, truth, P) == pytest.approx(cartesian, rel=0.02, abs=1e-6)


def test_a_consistent_filter_turned_far_keeps_a_chi_square_invariant_nees():
    """The invariant filter dead-reckons a robot 10 m from a start known well, its heading SD 0.4
    rad at the start and no information since; the true heading was 0.8 rad (2 SD) off. Over
    draws of that error along the filter's own covariance, the invariant NEES averages 3 (its
    chi-square mean), and this draw's cartesian one is in the hundreds: the true position lies
    (1 - cos 0.8) x 10 m = 3 m radially off an ellipse that is 0.1 m thin in that direction."""
    ekf = FeatureEKF(np.zeros(3), pose_cov0=np.diag([1e-4, 1e-4, 0.4**2]), invariant=True)
    for _ in range(100):
        ekf.predict([0.1, 0.0, 0.0], np.diag([1e-5, 1e-5, 1e-8]))
    est, P = ekf.pose.copy(), ekf.pose_cov.copy()
    assert math.sqrt(P[2, 2]) == pytest.approx(0.4, rel=1e-3)
    truth = np.array([10.0 * math.cos(-0.8), 10.0 * math.sin(-0.8), -0.8])  # turned 0.8 about the start
    assert metrics.invariant_nees(est, truth, P) == pytest.approx(4.0, rel=0.05)  # (0.8 / 0.4)^2
    assert metrics.nees(metrics.pose_error(est, truth), P) > 300
    # the filter's own errors, drawn in its exponential coordinates, average 3 in the invariant NEES
    rng = np.random.default_rng(1)
    T_inv = np.array([[1.0, 0.0, est[1]], [0.0, 1.0, -est[0]], [0.0, 0.0, 1.0]])
    draws = []
    for xi in rng.multivariate_normal(np.zeros(3), T_inv @ P @ T_inv.T, size=2000):
        true_pose = se2.compose(se2.exp(-xi), est)  # X_est = Exp(xi) X_true
        draws.append(metrics.invariant_nees(est, true_pose, P))
    assert np.mean(draws) == pytest.approx(3.0, rel=0.1)
