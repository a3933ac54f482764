"""SE(2) primitives and edge Jacobians against finite differences and closed forms."""

import math

import numpy as np
import pytest
from scipy.linalg import expm, logm

from slam_gym import se2
from slam_gym.posegraph.residuals import (
    position_jacobians,
    position_residuals,
    se2_residuals,
    se2_residuals_and_jacobians,
)

ANGLES = [0.0, 1e-7, 3e-3, 0.0099, 0.0101, 0.05, 0.099, 0.101, 0.7, -2.0, 3.1]


def hom(p):
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])


def hat(xi):
    return np.array([[0.0, -xi[2], xi[0]], [xi[2], 0.0, xi[1]], [0.0, 0.0, 0.0]])


@pytest.mark.parametrize("w", ANGLES)
def test_exp_and_log_match_matrix_exponential(w):
    xi = np.array([0.4, -1.3, w])
    assert np.allclose(hom(se2.exp(xi)), expm(hat(xi)), atol=1e-13)
    assert np.allclose(se2.log(se2.exp(xi)), xi, atol=1e-13)
    if abs(w) > 1e-6:
        m = np.real(logm(hom(se2.exp(xi))))
        assert np.allclose([m[0, 2], m[1, 2], m[1, 0]], se2.log(se2.exp(xi)), atol=1e-9)


def test_group_operations_match_matrices():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 3)) * [2, 2, 2]
    assert np.allclose(hom(se2.compose(a, b)), hom(a) @ hom(b))
    assert np.allclose(hom(se2.inverse(a)), np.linalg.inv(hom(a)))
    assert np.allclose(hom(se2.between(a, b)), np.linalg.inv(hom(a)) @ hom(b))
    xi = rng.normal(size=3)
    assert np.allclose(expm(hat(se2.adjoint(a) @ xi)), hom(a) @ expm(hat(xi)) @ np.linalg.inv(hom(a)))


@pytest.mark.parametrize("w", ANGLES)
def test_right_jacobian_inverse_matches_finite_differences(w):
    xi = np.array([0.3, -1.2, w])
    e = se2.exp(xi)
    h = 1e-6
    num = np.zeros((3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        num[:, k] = (se2.log(se2.compose(e, se2.exp(d))) - se2.log(se2.compose(e, se2.exp(-d)))) / (2 * h)
    assert np.allclose(se2.right_jacobian_inverse(xi), num, atol=1e-8)


def test_edge_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    # Disjoint pose pairs, so perturbing all the i (or j) poses at once moves each edge once.
    poses = rng.normal(size=(10, 3)) * [3.0, 3.0, 2.5]
    i = np.array([0, 3, 4, 7, 8])
    j = np.array([1, 2, 5, 6, 9])
    z = rng.normal(size=(5, 3)) * [1.0, 1.0, 1.5]
    r, ji, jj = se2_residuals_and_jacobians(poses, i, j, z)
    assert np.allclose(r, se2_residuals(poses, i, j, z))
    pji, pjj = position_jacobians(poses, i, j)
    pz = rng.normal(size=(5, 2))
    h = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        for which, jac, pjac in ((i, ji, pji), (j, jj, pjj)):
            plus, minus = poses.copy(), poses.copy()
            plus[which] = se2.retract(poses[which], d)
            minus[which] = se2.retract(poses[which], -d)
            num = (se2_residuals(plus, i, j, z) - se2_residuals(minus, i, j, z)) / (2 * h)
            assert np.allclose(jac[:, :, k], num, atol=1e-7)
            pnum = (position_residuals(plus, i, j, pz) - position_residuals(minus, i, j, pz)) / (2 * h)
            assert np.allclose(pjac[:, :, k], pnum, atol=1e-7)


def test_residual_is_log_not_plain_difference():
    # A large turn with translation: Log's V^-1 part differs from the plain difference (t2v).
    xi = se2.log(np.array([1.0, 0.5, 2.0]))
    assert not np.allclose(xi[:2], [1.0, 0.5], atol=0.1)
    r = se2_residuals(np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 2.0]]), np.array([0]), np.array([1]), np.zeros((1, 3)))
    assert np.allclose(r[0], xi)


@pytest.mark.parametrize("omega", [0.0, 3e-3, -0.009, 0.011, 0.7, -2.9])
def test_exp_translation_matrix_is_exp_on_the_translation(omega):
    """V(omega) rho is exp's translation for one angle (the scalar path of the small-angle series
    and of the closed form) as for a batch."""
    rho = np.array([0.3, -1.2])
    V = se2.exp_translation_matrix(omega)
    np.testing.assert_allclose(V @ rho, se2.exp(np.array([[rho[0], rho[1], omega]]))[0, :2], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(V[0, 0], math.sin(omega) / omega if omega else 1.0, rtol=1e-12)
