"""EKF over [pose, features]: exact algebra against dense textbook formulas, covariance health and
statistical consistency against ground truth on the synthetic world."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig
from references import dense_textbook_update
from slam_gym.slam.ekf import FeatureEKF, block_diag_stack
from slam_gym.angles import wrap_angle
from slam_gym.slam.geometry import observe_points
from test_slam_synth import SynthWorld, pose_error, run_loop


def random_filter(rng, n=6, joseph=False):
    ekf = FeatureEKF([0.3, -0.2, 0.7], joseph=joseph)
    N = 3 + 2 * n
    A = rng.normal(size=(N, N)) * 0.1
    ekf.x = np.concatenate([[0.3, -0.2, 0.7], rng.uniform(-4, 4, 2 * n)])
    ekf.P = A @ A.T + 1e-3 * np.eye(N)
    return ekf


def dense_H(ekf, idx):
    _, Hr, Hf = ekf.predict_observations(idx)
    H = np.zeros((2 * len(idx), len(ekf.x)))
    for r, j in enumerate(idx):
        H[2 * r:2 * r + 2, :3] = Hr[r]
        H[2 * r:2 * r + 2, 3 + 2 * j:5 + 2 * j] = Hf[r]
    return H


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    pose = np.array([0.5, -1.0, 2.0])
    pts = rng.uniform(-3, 3, (4, 2))
    z0, Hr, Hf = observe_points(pose, pts)
    eps = 1e-6
    for a in range(3):
        d = np.zeros(3)
        d[a] = eps
        z1, _, _ = observe_points(pose + d, pts)
        num = (z1 - z0) / eps
        num[:, 1] = wrap_angle(num[:, 1] * eps) / eps
        np.testing.assert_allclose(num, Hr[:, :, a], atol=1e-4)
    for a in range(2):
        d = np.zeros(2)
        d[a] = eps
        z1, _, _ = observe_points(pose, pts + d)
        np.testing.assert_allclose((z1 - z0) / eps, Hf[:, :, a], atol=1e-4)


def test_predict_equals_dense_propagation_and_touches_only_pose_blocks():
    rng = np.random.default_rng(1)
    ekf = random_filter(rng)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    u = np.array([0.2, 0.05, 0.3])
    Q = np.diag([1e-4, 4e-5, 2e-4])
    ekf.predict(u, Q)
    th = x0[2]
    c, s = np.cos(th), np.sin(th)
    N = len(x0)
    F = np.eye(N)
    F[0, 2] = -s * u[0] - c * u[1]
    F[1, 2] = c * u[0] - s * u[1]
    G = np.zeros((N, 3))
    G[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    np.testing.assert_allclose(ekf.P, F @ P0 @ F.T + G @ Q @ G.T, atol=1e-12)
    np.testing.assert_allclose(ekf.x[:2], x0[:2] + [c * u[0] - s * u[1], s * u[0] + c * u[1]])
    np.testing.assert_array_equal(ekf.P[3:, 3:], P0[3:, 3:])


@pytest.mark.parametrize("joseph", [False, True])
def test_batch_update_equals_dense_textbook_update(joseph):
    rng = np.random.default_rng(2)
    ekf = random_filter(rng, n=7, joseph=joseph)
    idx = np.array([5, 1, 3])
    R = np.diag([0.03**2, 0.02**2])
    zhat, _, _ = ekf.predict_observations(idx)
    z = zhat + rng.normal(0, [0.03, 0.02], (3, 2))
    z[:, 1] = wrap_angle(z[:, 1])
    H = dense_H(ekf, idx)
    nu = (z - zhat)
    nu[:, 1] = wrap_angle(nu[:, 1])
    xd, Pd = dense_textbook_update(ekf.x.copy(), ekf.P.copy(), H, nu.ravel(), np.kron(np.eye(3), R))
    ekf.update(idx, z, R)
    np.testing.assert_allclose(ekf.x[3:], xd[3:], atol=1e-10)
    np.testing.assert_allclose(ekf.x[:2], xd[:2], atol=1e-10)
    assert abs(wrap_angle(ekf.x[2] - xd[2])) < 1e-10
    np.testing.assert_allclose(ekf.P, Pd, atol=1e-10)
    np.testing.assert_array_equal(ekf.P, ekf.P.T)


def test_bearing_innovation_is_wrapped_across_pi():
    ekf = FeatureEKF([0.0, 0.0, 0.0])
    ekf.P = np.diag([1e-4, 1e-4, 1e-4])
    ekf.add_features(np.array([[2.0, np.pi - 0.01]]), np.diag([1e-4, 1e-4]))
    # The same feature observed just across the +-pi seam must be a tiny innovation, not 2 pi.
    x_before = ekf.x.copy()
    nis = ekf.update([0], np.array([[2.0, -np.pi + 0.01]]), np.diag([1e-4, 1e-4]))
    assert nis < 10.0
    assert np.max(np.abs(ekf.x[:2] - x_before[:2])) < 0.05


def test_add_features_equals_dense_augmentation():
    rng = np.random.default_rng(3)
    ekf = random_filter(rng, n=4)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    R = np.diag([0.05**2, 0.03**2])
    z = np.array([[1.5, 0.4], [2.5, -2.0]])
    new = ekf.add_features(z, R)
    np.testing.assert_array_equal(new, [4, 5])
    x, y, th = x0[:3]
    N = len(x0)
    Gx = np.zeros((4, N))
    Gz = np.zeros((4, 4))
    f = []
    for k, (r, b) in enumerate(z):
        a = th + b
        f.append([x + r * np.cos(a), y + r * np.sin(a)])
        Gx[2 * k:2 * k + 2, :3] = [[1, 0, -r * np.sin(a)], [0, 1, r * np.cos(a)]]
        Gz[2 * k:2 * k + 2, 2 * k:2 * k + 2] = [[np.cos(a), -r * np.sin(a)], [np.sin(a), r * np.cos(a)]]
    J = np.vstack([np.eye(N), Gx])
    Jz = np.vstack([np.zeros((N, 4)), Gz])
    Pd = J @ P0 @ J.T + Jz @ np.kron(np.eye(2), R) @ Jz.T
    np.testing.assert_allclose(ekf.x[N:], np.ravel(f))
    np.testing.assert_allclose(ekf.P, Pd, atol=1e-12)


def test_remove_features_is_the_marginal_sub_block():
    rng = np.random.default_rng(4)
    ekf = random_filter(rng, n=6)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    ekf.remove_features([1, 4])
    keep = [0, 1, 2, 3, 4, 7, 8, 9, 10, 13, 14]
    np.testing.assert_array_equal(ekf.x, x0[keep])
    np.testing.assert_array_equal(ekf.P, P0[np.ix_(keep, keep)])


def test_block_diag_stack():
    b = np.arange(12.0).reshape(3, 2, 2)
    from scipy.linalg import block_diag
    np.testing.assert_array_equal(block_diag_stack(b), block_diag(*b))


def _nees(out):
    vals = []
    for pose, rep, _ in out:
        e = pose_error(pose, rep.pose)
        vals.append(e @ np.linalg.solve(rep.pose_cov, e))
    return np.array(vals)


@pytest.mark.parametrize("association,clutter,runs,steps", [("known", 0.0, 6, 600), ("jcbb", 0.5, 4, 500)])
def test_pose_nees_consistent_on_long_runs(association, clutter, runs, steps):
    """Pose NEES against ground truth over independent runs of two loops and more: each run's NEES is
    inside its two-sided 95% chi-square(3) interval most of the time, and so is the Monte Carlo
    average over the runs (interval chi-square(3 runs) / runs). Feeding the filter an odometry
    covariance 10x too small drops the first fraction to about 0.7, so this test can fail."""
    nees = np.zeros((runs, steps))
    for r in range(runs):
        w = SynthWorld(np.random.default_rng(100 + r), clutter_rate=clutter, pd=0.85)
        slam = FeatureSLAM(FeatureSLAMConfig(association=association, sensor=w.sensor_model()),
                           np.random.default_rng(200 + r))
        out = run_loop(w, slam, steps)
        nees[r] = _nees(out)
        assert not any(rep.relocalized or rep.lost for _, rep, _ in out)
    lo, hi = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
    assert np.mean((nees >= lo) & (nees <= hi)) >= 0.85
    anees = nees.mean(axis=0)
    alo, ahi = chi2.ppf(0.025, 3 * runs) / runs, chi2.ppf(0.975, 3 * runs) / runs
    assert np.mean((anees >= alo) & (anees <= ahi)) >= 0.85


def test_covariance_stays_symmetric_psd_every_step():
    rng = np.random.default_rng(12)
    w = SynthWorld(rng, clutter_rate=0.5)
    slam = FeatureSLAM(FeatureSLAMConfig(sensor=w.sensor_model()), np.random.default_rng(13))
    worst = []

    def check(t, pose, rep, ids):
        P = slam.ekf.P
        assert np.array_equal(P, P.T)
        ev = np.linalg.eigvalsh(P)
        worst.append(ev[0] / max(ev[-1], 1e-300))

    run_loop(w, slam, 300, callback=check)
    assert min(worst) > -1e-9


def test_map_error_shrinks_with_reobservation():
    """Each feature's error when first mapped vs after three loops of re-observation."""
    rng = np.random.default_rng(14)
    w = SynthWorld(rng, sigma_r=0.05, sigma_b=0.04)
    slam = FeatureSLAM(FeatureSLAMConfig(association="known", sensor=w.sensor_model()), np.random.default_rng(15))
    first = {}
    first_var = {}

    def cb(t, pose, rep, ids):
        for k, h in enumerate(rep.feature_handles):
            if h not in first:
                tid = slam.table.true_ids[k]
                first[h] = np.hypot(*(rep.feature_means[k] - w.features[tid]))
                first_var[h] = np.trace(rep.feature_covs[k])

    out = run_loop(w, slam, 750, callback=cb)
    rep = out[-1][1]
    err_end = np.hypot(*(rep.feature_means - w.features[slam.table.true_ids]).T)
    err_first = np.array([first[h] for h in rep.feature_handles])
    var_first = np.array([first_var[h] for h in rep.feature_handles])
    var_end = np.trace(rep.feature_covs, axis1=1, axis2=2)
    assert len(err_end) >= 40
    assert np.sqrt(np.mean(err_end**2)) < 0.7 * np.sqrt(np.mean(err_first**2))
    assert np.all(var_end < var_first)


def _rotation_information(ekf) -> float:
    """n^T P^-1 n for n = T(x) e_theta (1 on the heading, J q on every position q): the filter's
    information on a rotation of the whole state about the origin, which relative observations
    never carry (Barrau and Bonnabel 2015; Huang et al. 2010)."""
    q = np.vstack([ekf.x[:2], ekf.x[3:].reshape(-1, 2)])
    turned = np.column_stack([-q[:, 1], q[:, 0]])
    n = np.concatenate([turned[0], [1.0], turned[1:].ravel()])
    return float(n @ np.linalg.solve(ekf.P, n))


def _drive_known(ekf, world, steps: int, record) -> None:
    """Drive the synthetic loop with known ids: update on mapped features, map the rest."""
    pose = world.start_pose()
    column = {}  # true id -> filter feature index
    for _ in range(steps):
        u_true = world.loop_increment()
        u, Q = world.odometry(u_true)
        pose = world.move(pose, u_true)
        ekf.predict(u, Q)
        z, _, ids = world.scan(pose, clutter_rate=0.0)
        seen = np.array([i in column for i in ids], bool)
        if seen.any():
            ekf.update(np.array([column[i] for i in ids[seen]]), z[seen], world.R)
        if (~seen).any():
            for i, j in zip(ids[~seen], ekf.add_features(z[~seen], world.R)):
                column[i] = j
        record(ekf)


@pytest.mark.parametrize("invariant", [True, False])
def test_the_invariant_ekf_gains_no_information_on_the_unobservable_rotation(invariant):
    """Observations of features relative to the robot say nothing about a rotation of the whole
    map about the origin: with exact odometry, what the filter knows of it is the start pose's
    prior, however many features it maps and re-observes. The invariant EKF keeps that (to
    rounding); the standard EKF, linearising at estimates that move, gains information it
    cannot have (1.5 to 3.3 times the prior over seeds 5-7; its inconsistency)."""
    world = SynthWorld(np.random.default_rng(5), sigma_b=0.03, clutter_rate=0.0, pd=1.0, odo_frac=(0.0, 0.0, 0.0),
                       odo_floor=(1e-6, 1e-6, 1e-6))
    start = world.start_pose()
    ekf = FeatureEKF(start, np.diag([0.02**2, 0.02**2, 0.05**2]), invariant=invariant)
    prior = _rotation_information(ekf)
    ratios = []
    _drive_known(ekf, world, 400, lambda f: ratios.append(_rotation_information(f) / prior))
    if invariant:
        assert 1.0 - 1e-3 <= min(ratios) and max(ratios) <= 1.0 + 1e-6, (min(ratios), max(ratios))
    else:
        assert max(ratios) > 1.5, max(ratios)


def test_invariant_correction_is_the_additive_one_to_first_order_and_rotates_rigidly():
    """A small correction moves the state as adding it would, up to second order; a correction that
    is a rotation of the whole state about the origin (``T(x) e_theta omega``) turns every position
    by exactly ``omega``, keeping their distances to the origin."""
    rng = np.random.default_rng(8)
    base = random_filter(rng)
    for scale in (1e-3, 1e-4):
        delta = scale * rng.normal(size=len(base.x))
        plain, inv = FeatureEKF(base.x[:3]), FeatureEKF(base.x[:3], invariant=True)
        for f in (plain, inv):
            f.x, f.P = base.x.copy(), base.P.copy()
            f._correct(delta)
        assert np.abs(inv.x - plain.x).max() < 50 * scale**2
    omega = 0.4
    q = np.vstack([base.x[:2], base.x[3:].reshape(-1, 2)])
    turned = np.column_stack([-q[:, 1], q[:, 0]])
    delta = omega * np.concatenate([turned[0], [1.0], turned[1:].ravel()])
    inv = FeatureEKF(base.x[:3], invariant=True)
    inv.x, inv.P = base.x.copy(), base.P.copy()
    inv._correct(delta)
    moved = np.vstack([inv.x[:2], inv.x[3:].reshape(-1, 2)])
    c, s = np.cos(omega), np.sin(omega)
    np.testing.assert_allclose(moved, q @ np.array([[c, s], [-s, c]]), atol=1e-12)
    assert inv.x[2] == pytest.approx(wrap_angle(base.x[2] + omega))
    assert np.array_equal(inv.P, inv.P.T)


@pytest.mark.parametrize("invariant", [True, False])
def test_moved_is_the_correction_on_a_copy(invariant):
    """``moved`` gives the state and covariance ``_correct`` leaves on a copy, and leaves the
    filter as it was; along the heading's gain, the invariant move keeps the observation of a
    feature placed from the pose (the robot and the feature turn together), the additive one
    shifts it by the linearisation error."""
    ekf = FeatureEKF(np.array([1.0, 2.0, 0.3]), pose_cov0=np.diag([1e-4, 1e-4, 0.6**2]), invariant=invariant)
    ekf.add_features(np.array([[2.3, 0.3]]), np.diag([1e-4, 1e-4]))
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    delta = ekf.P[:, 2] / ekf.P[2, 2] * 1.2  # a heading 1.2 rad on, with what it correlates
    reference = FeatureEKF(ekf.x[:3], invariant=invariant)
    reference.x, reference.P = ekf.x.copy(), ekf.P.copy()
    reference._correct(delta)
    other = ekf.moved(delta)
    np.testing.assert_array_equal(other.x, reference.x)
    np.testing.assert_array_equal(other.P, reference.P)
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    shift = np.abs(other.predict_observations()[0] - ekf.predict_observations()[0]).max()
    assert shift < 1e-9 if invariant else shift > 0.3


def test_invariant_and_first_estimates_exclude_each_other():
    with pytest.raises(ValueError, match="invariant"):
        FeatureEKF([0.0, 0.0, 0.0], invariant=True, first_estimates=True)
