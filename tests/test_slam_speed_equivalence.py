"""The fast paths of the feature SLAM give the same answers as the straightforward forms:

- ``jcbb`` (unambiguous fast path + conditioned-covariance search) vs ``jcbb_reference`` (the
  Cholesky-extension search) and vs exhaustive search, on random instances including one-to-one ones;
- the closed-form marginal H P H^T and individual distances vs the dense products;
- the EKF update keeps P exactly symmetric without re-symmetrising.
"""

import numpy as np
import pytest

from slam_gym.slam.association import exhaustive_jc, individual_d2, jcbb, jcbb_reference
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.slam.feature_slam import FeatureSLAM


def _random_ekf(rng, n, pose_std=0.05):
    ekf = FeatureEKF(rng.uniform(-1, 1, 3), np.diag([pose_std**2] * 3))
    ekf.add_features(np.column_stack([rng.uniform(0.5, 4.0, n), rng.uniform(-np.pi, np.pi, n)]),
                     np.diag([0.02**2, 0.01**2]))
    return ekf


def _instance(rng, m, n, one_to_one=False, noise=1.0):
    ekf = _random_ekf(rng, n)
    idx = np.arange(n)
    zhat, Hr, Hf = ekf.predict_observations(idx)
    S_pred = ekf.predicted_covariance(idx, Hr, Hf)
    R = np.diag([0.03**2, 0.02**2])
    src = rng.choice(n, size=m, replace=m > n)
    z = zhat[src] + noise * rng.normal(0, [0.05, 0.04], (m, 2))
    if one_to_one:
        comp = np.zeros((m, n), bool)
        comp[np.arange(m), rng.permutation(n)[:m]] = True
    else:
        comp = rng.random((m, n)) < 0.35
    return z, zhat, S_pred, R, comp


@pytest.mark.parametrize("one_to_one", [False, True])
def test_jcbb_matches_reference_and_exhaustive(one_to_one):
    rng = np.random.default_rng(7 + one_to_one)
    for trial in range(60):
        m = int(rng.integers(1, 5))
        n = int(rng.integers(m if one_to_one else 1, 6))
        noise = [0.5, 1.0, 4.0, 30.0][trial % 4]
        z, zhat, S, R, comp = _instance(rng, m, n, one_to_one, noise)
        fast = jcbb(z, zhat, S, R, comp, 0.95)
        ref = jcbb_reference(z, zhat, S, R, comp, 0.95)
        ex = exhaustive_jc(z, zhat, S, R, comp, 0.95)
        np.testing.assert_array_equal(fast.assoc, ref.assoc)
        assert fast.n_pairs == ref.n_pairs == ex.n_pairs
        assert fast.nodes == ref.nodes
        assert fast.d2 == pytest.approx(ref.d2, rel=1e-9, abs=1e-12)
        np.testing.assert_array_equal(fast.assoc, ex.assoc)


def test_jcbb_matches_reference_on_larger_instances_and_node_limit():
    rng = np.random.default_rng(11)
    for trial in range(40):
        m, n = int(rng.integers(5, 13)), int(rng.integers(5, 16))
        z, zhat, S, R, comp = _instance(rng, m, n, one_to_one=(trial % 3 == 0 and m <= n), noise=[1.0, 3.0][trial % 2])
        for max_nodes in (50_000, 7):
            fast = jcbb(z, zhat, S, R, comp, 0.95, max_nodes=max_nodes)
            ref = jcbb_reference(z, zhat, S, R, comp, 0.95, max_nodes=max_nodes)
            np.testing.assert_array_equal(fast.assoc, ref.assoc)
            assert (fast.n_pairs, fast.nodes, fast.complete) == (ref.n_pairs, ref.nodes, ref.complete)


def test_closed_form_marginal_covariances_and_individual_distances():
    rng = np.random.default_rng(3)
    slam = FeatureSLAM()
    slam.ekf = _random_ekf(rng, 9, pose_std=0.2)
    ekf = slam.ekf
    idx = np.arange(ekf.n_features)
    zhat, Hr, Hf = ekf.predict_observations(idx)
    S = ekf.predicted_covariance(idx, Hr, Hf)
    s00, s01, s11 = slam._marginal_pred_covs(Hf)
    blocks = S.reshape(9, 2, 9, 2)[idx, :, idx, :]
    np.testing.assert_allclose(s00, blocks[:, 0, 0], rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(s01, blocks[:, 0, 1], rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(s11, blocks[:, 1, 1], rtol=1e-10, atol=1e-15)
    R = np.diag([0.03**2, 0.02**2])
    z = zhat[:5] + rng.normal(0, 0.05, (5, 2))
    ref = individual_d2(z, zhat, S, R)
    b00, b01, b11 = s00 + R[0, 0], s01 + R[0, 1], s11 + R[1, 1]
    nu = z[:, None, :] - zhat[None]
    nu[..., 1] = np.angle(np.exp(1j * nu[..., 1]))
    d2 = (b11 * nu[..., 0] ** 2 - 2 * b01 * nu[..., 0] * nu[..., 1] + b00 * nu[..., 1] ** 2) / (b00 * b11 - b01**2)
    np.testing.assert_allclose(d2, ref, rtol=1e-9)


def test_update_keeps_covariance_exactly_symmetric():
    rng = np.random.default_rng(5)
    ekf = _random_ekf(rng, 30)
    R = np.diag([0.03**2, 0.02**2])
    for _ in range(20):
        ekf.predict(rng.normal(0, 0.05, 3), np.diag([1e-4, 1e-4, 1e-5]))
        idx = rng.choice(ekf.n_features, size=8, replace=False)
        zhat, _, _ = ekf.predict_observations(idx)
        ekf.update(idx, zhat + rng.normal(0, 0.02, zhat.shape), R)
        assert np.array_equal(ekf.P, ekf.P.T)
        assert np.all(np.linalg.eigvalsh(ekf.P) > -1e-12)
