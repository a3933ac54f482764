"""Unary, individual, binary and joint compatibility; JCBB against nearest neighbour on hand-built
ambiguous cases and against exhaustive search on small random instances."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from references import exhaustive_jc
from slam_gym.slam.association import (binary_d2, chance_fits, chi2_threshold, drop_ambiguous, individual_d2, individual_test,
                                       is_one_to_one, joint_d2, known_association, nearest_neighbour, point_distance_var,
                                       unary_test)
from slam_gym.slam.jcbb import jcbb
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.angles import wrap_angle

R = np.diag([0.01**2, 0.005**2])


def test_unary_bar_test():
    sa, sl, minlen = 0.05, 0.02, 0.05
    obs = np.array([[0.10, 0.30],   # marker
                    [1.55, 0.30],   # marker at ~+pi/2: same undirected bar as -pi/2
                    [0.90, 0.01]])  # corner: its angle means nothing
    map_rel = np.array([0.12, -1.56, -0.5, 0.12])
    map_len = np.array([0.30, 0.30, 0.0, 0.50])
    ok = unary_test(obs, map_rel, np.zeros(4), map_len, np.zeros(4), sa, sl, minlen, 0.99)
    np.testing.assert_array_equal(ok, [[True, False, False, False],
                                       [False, True, False, False],
                                       [False, False, True, False]])


def test_individual_compatibility_is_the_mahalanobis_distance():
    rng = np.random.default_rng(0)
    zhat = np.array([[2.0, 3.1], [1.0, -0.5]])
    A = rng.normal(size=(4, 4)) * 0.05
    S_pred = A @ A.T
    z = np.array([[2.05, -3.1], [1.2, -0.4]])
    d2 = individual_d2(z, zhat, S_pred, R)
    for i in range(2):
        for j in range(2):
            nu = z[i] - zhat[j]
            nu[1] = wrap_angle(nu[1])
            S = S_pred[2 * j:2 * j + 2, 2 * j:2 * j + 2] + R
            assert d2[i, j] == pytest.approx(nu @ np.linalg.solve(S, nu))
    # the first observation is across the +-pi seam from the first feature: a small distance
    assert d2[0, 0] < chi2.ppf(0.99, 2) * 10 and d2[0, 0] < d2[0, 1]


def test_binary_test_distance_and_variance():
    p1, p2 = np.array([0.0, 0.0]), np.array([3.0, 4.0])
    C = np.diag([0.01, 0.04])
    d, v = point_distance_var(p1, p2, C, C)
    assert d == pytest.approx(5.0)
    u = np.array([0.6, 0.8])
    assert v == pytest.approx(2 * u @ C @ u)
    # full correlation (the same shift for both points) leaves the distance certain
    d, v = point_distance_var(p1, p2, C, C, C)
    assert v == pytest.approx(0.0, abs=1e-15)
    assert binary_d2(5.0, 0.01, 5.25, 0.0) == pytest.approx(6.25)


def row_of_features(pose_std=(0.3, 0.3, 0.01)):
    """Seven features in a row 2 m ahead, 0.5 m apart, a known start and an uncertain pose."""
    ekf = FeatureEKF([0.0, 0.0, 0.0])
    ys = np.arange(-1.5, 1.51, 0.5)
    ekf.x = np.concatenate([[0.0, 0.0, 0.0], np.stack([np.full(7, 2.0), ys], axis=1).ravel()])
    P = np.zeros((17, 17))
    P[:3, :3] = np.diag(np.square(pose_std))
    P[3:, 3:] = 1e-6 * np.eye(14)
    ekf.P = P
    return ekf, ys


def build_problem(ekf):
    n = ekf.n_features
    zhat, Hr, Hf = ekf.predict_observations(np.arange(n))
    S_pred = ekf.predicted_covariance(np.arange(n), Hr, Hf)
    return zhat, S_pred


def observe_from(true_pose, pts):
    d = pts - true_pose[:2]
    return np.stack([np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - true_pose[2])], axis=1)


def test_jcbb_finds_the_jointly_compatible_hypothesis_that_nn_misses():
    """The robot is 0.3 m to the left of its estimate (1 sigma). Every observation then lies closer
    to the *neighbouring* feature's prediction, so nearest neighbour shifts all pairings by one; the
    only hypothesis that pairs every observation with a common pose error is the true one. A spurious
    observation placed right on a prediction is ambiguous individually and must stay unpaired."""
    ekf, ys = row_of_features()
    zhat, S_pred = build_problem(ekf)
    true_pose = np.array([0.0, 0.3, 0.0])
    z = observe_from(true_pose, np.stack([np.full(7, 2.0), ys], axis=1))
    spurious = zhat[3] + [0.0, 0.002]  # sits on feature 3's prediction
    z = np.vstack([z, spurious])
    truth = np.array([0, 1, 2, 3, 4, 5, 6, -1])
    d2, ok = individual_test(z, zhat, S_pred, R, 0.99)
    nn = nearest_neighbour(d2, ok)
    res = jcbb(z, zhat, S_pred, R, ok, 0.95)
    np.testing.assert_array_equal(res.assoc, truth)
    assert res.complete and res.n_pairs == 7
    assert np.sum(nn != truth) >= 5
    # NN's hypothesis is not jointly compatible, JCBB's is
    assert joint_d2(z, zhat, S_pred, R, res.assoc) <= chi2.ppf(0.95, 14)
    assert joint_d2(z, zhat, S_pred, R, nn) > chi2.ppf(0.95, 2 * np.sum(nn >= 0))
    assert res.d2 == pytest.approx(joint_d2(z, zhat, S_pred, R, res.assoc))


def test_jcbb_rejects_spurious_observations_that_nn_accepts():
    """Two spurious observations each individually compatible with a feature (within the 0.3 m pose
    uncertainty) but implying opposite pose errors (one farther, one nearer), plus far clutter. NN
    pairs both; no two-pairing hypothesis is jointly compatible, so JCBB pairs only one."""
    ekf, ys = row_of_features()
    zhat, S_pred = build_problem(ekf)
    z = np.array([zhat[1] + [0.25, 0.0], zhat[5] + [-0.25, 0.0], [0.5, 2.5], [1.0, -2.8]])
    d2, ok = individual_test(z, zhat, S_pred, R, 0.99)
    assert ok[0, 1] and ok[1, 5]
    nn = nearest_neighbour(d2, ok)
    assert np.sum(nn >= 0) == 2
    assert joint_d2(z, zhat, S_pred, R, nn) > chi2.ppf(0.95, 4)
    res = jcbb(z, zhat, S_pred, R, ok, 0.95)
    assert res.n_pairs == 1
    assert exhaustive_jc(z, zhat, S_pred, R, ok, 0.95).n_pairs == 1


@pytest.mark.parametrize("offset,dropped", [(0.04, True), (0.08, False)])
def test_drop_ambiguous_nulls_only_the_pairing_a_close_twin_explains_as_well(offset, dropped):
    """The row of features plus a twin of feature 3 a few centimetres to its side (the other corner
    of a door jamb), with the simulator's sensor noise (2 cm, 1 deg). Both explain observation 3
    individually. At 4 cm the swap costs the hypothesis under 4 in joint chi-square, so that pairing is
    dropped; at 8 cm it costs more and stays. The other pairings always stay: swapping one of them
    breaks the common pose error."""
    R_env = np.diag([0.02**2, np.radians(1.0) ** 2])

    def problem(twin):
        ekf, ys = row_of_features(pose_std=(0.05, 0.05, 0.01))
        if twin:
            ekf.add_features(observe_from(ekf.x[:3], np.array([[2.0, offset]])), np.diag([1e-8, 1e-10]))
        zhat, S_pred = build_problem(ekf)
        z = observe_from(np.array([0.0, 0.02, 0.0]), np.stack([np.full(7, 2.0), ys], axis=1))
        _, ok = individual_test(z, zhat, S_pred, R_env, 0.99)
        return z, zhat, S_pred, ok

    z, zhat, S_pred, ok = problem(twin=True)
    assert ok[3, 3] and ok[3, 7] and ok.sum() == 8  # only observation 3 has two candidates
    res = jcbb(z, zhat, S_pred, R_env, ok, 0.95)
    np.testing.assert_array_equal(res.assoc, np.arange(7))
    expected = np.arange(7)
    if dropped:
        expected[3] = -1
    np.testing.assert_array_equal(drop_ambiguous(z, zhat, S_pred, R_env, ok, res.assoc, 4.0), expected)
    z, zhat, S_pred, ok = problem(twin=False)  # nothing to swap with: nothing dropped
    res = jcbb(z, zhat, S_pred, R_env, ok, 0.95)
    np.testing.assert_array_equal(drop_ambiguous(z, zhat, S_pred, R_env, ok, res.assoc, 4.0), res.assoc)


@pytest.mark.parametrize("offset,dropped", [(0.01, True), (0.08, False)])
def test_drop_ambiguous_nulls_a_pairing_a_detection_beside_it_explains_as_well(offset, dropped):
    """The row of features seen once, plus a spurious detection ``offset`` metres beside
    observation 3: both are individually compatible with feature 3 only, and JCBB takes the closer.
    At 1 cm the other one costs the hypothesis under 4 in joint chi-square, so that pairing is
    dropped (neither detection is trusted); at 8 cm it costs more and stays. The other pairings
    always stay."""
    R_env = np.diag([0.02**2, np.radians(1.0) ** 2])
    ekf, ys = row_of_features(pose_std=(0.05, 0.05, 0.01))
    zhat, S_pred = build_problem(ekf)
    z = observe_from(np.array([0.0, 0.02, 0.0]), np.stack([np.full(7, 2.0), ys], axis=1))
    spurious = observe_from(np.array([0.0, 0.02, 0.0]), np.array([[2.0, ys[3] + offset]]))
    z = np.vstack([z, spurious])
    _, ok = individual_test(z, zhat, S_pred, R_env, 0.99)
    assert ok[3, 3] and ok[7, 3] and ok.sum() == 8  # only feature 3 has two candidates
    res = jcbb(z, zhat, S_pred, R_env, ok, 0.95)
    assert res.n_pairs == 7 and set(res.assoc[[3, 7]].tolist()) == {3, -1}
    expected = res.assoc.copy()
    if dropped:
        expected[expected == 3] = -1
    np.testing.assert_array_equal(drop_ambiguous(z, zhat, S_pred, R_env, ok, res.assoc, 4.0), expected)


@pytest.mark.parametrize("offset,dropped", [(0.04, True), (0.08, False)])
def test_nearest_neighbour_leaves_out_a_pairing_a_twin_explains_as_well(offset, dropped):
    """The twin of feature 3 as above, with nearest neighbour: it picks feature 3 for
    observation 3, and that pairing is left out at 4 cm and kept at 8 cm, as with JCBB (the
    swaps are scored jointly, so the other pairings pin down the common pose error)."""
    R_env = np.diag([0.02**2, np.radians(1.0) ** 2])
    ekf, ys = row_of_features(pose_std=(0.05, 0.05, 0.01))
    ekf.add_features(observe_from(ekf.x[:3], np.array([[2.0, offset]])), np.diag([1e-8, 1e-10]))
    zhat, S_pred = build_problem(ekf)
    z = observe_from(np.array([0.0, 0.02, 0.0]), np.stack([np.full(7, 2.0), ys], axis=1))
    d2, ok = individual_test(z, zhat, S_pred, R_env, 0.99)
    assert ok[3, 3] and ok[3, 7] and ok.sum() == 8
    nn = nearest_neighbour(d2, ok)
    np.testing.assert_array_equal(nn, np.arange(7))
    expected = np.arange(7)
    if dropped:
        expected[3] = -1
    np.testing.assert_array_equal(drop_ambiguous(z, zhat, S_pred, R_env, ok, nn, 4.0), expected)


def test_nearest_neighbour_leaves_out_a_pairing_a_detection_beside_it_explains_as_well():
    """The row of features and a spurious detection 1 cm beside observation 3: nearest neighbour
    pairs the closer of the two with feature 3, and that pairing is left out; the others stay."""
    R_env = np.diag([0.02**2, np.radians(1.0) ** 2])
    ekf, ys = row_of_features(pose_std=(0.05, 0.05, 0.01))
    zhat, S_pred = build_problem(ekf)
    pose = np.array([0.0, 0.02, 0.0])
    z = observe_from(pose, np.stack([np.full(7, 2.0), ys], axis=1))
    z = np.vstack([z, observe_from(pose, np.array([[2.0, ys[3] + 0.01]]))])
    d2, ok = individual_test(z, zhat, S_pred, R_env, 0.99)
    assert ok[3, 3] and ok[7, 3] and ok.sum() == 8
    nn = nearest_neighbour(d2, ok)
    assert 3 in nn[[3, 7]]
    np.testing.assert_array_equal(drop_ambiguous(z, zhat, S_pred, R_env, ok, nn, 4.0), [0, 1, 2, -1, 4, 5, 6, -1])


def test_drop_ambiguous_keeps_a_row_of_features_under_a_wide_pose_uncertainty():
    """Seven features 0.5 m apart, seen exactly where predicted, from a pose with 0.3-0.5 m and
    0.1-0.2 rad of uncertainty: each observation's individual gate holds its neighbours, so
    nearest neighbour could pick either, but shifting or exchanging one pairing breaks the common
    pose error, and no pairing is left out."""
    for std in [(0.3, 0.3, 0.01), (0.3, 0.3, 0.1), (0.5, 0.5, 0.2)]:
        ekf, ys = row_of_features(pose_std=std)
        zhat, S_pred = build_problem(ekf)
        z = observe_from(np.zeros(3), np.stack([np.full(7, 2.0), ys], axis=1))
        d2, ok = individual_test(z, zhat, S_pred, R, 0.99)
        assert ok.sum() > 7
        nn = nearest_neighbour(d2, ok)
        np.testing.assert_array_equal(nn, np.arange(7))
        np.testing.assert_array_equal(drop_ambiguous(z, zhat, S_pred, R, ok, nn, 4.0), np.arange(7))


@pytest.mark.parametrize("offset,dropped", [(0.02, True), (0.08, False)])
@pytest.mark.parametrize("method", ["jcbb", "nn"])
def test_drop_ambiguous_nulls_two_pairings_that_could_exchange(method, offset, dropped):
    """The twin of feature 3 ``offset`` metres beside it, and both seen: observations 3 and 7 are
    each compatible with both features, and every hypothesis pairs each with one. At 2 cm
    the exchange costs under 4 in joint chi-square: which twin each observation saw is a guess,
    and both pairings are left out; at 8 cm the exchange costs more and both stay."""
    R_env = np.diag([0.02**2, np.radians(1.0) ** 2])
    ekf, ys = row_of_features(pose_std=(0.05, 0.05, 0.01))
    ekf.add_features(observe_from(ekf.x[:3], np.array([[2.0, offset]])), np.diag([1e-8, 1e-10]))
    zhat, S_pred = build_problem(ekf)
    pts = np.vstack([np.stack([np.full(7, 2.0), ys], axis=1), [[2.0, offset]]])
    z = observe_from(np.array([0.0, 0.02, 0.0]), pts)
    d2, ok = individual_test(z, zhat, S_pred, R_env, 0.99)
    assert ok[3, 7] and ok[7, 3] and ok.sum() == 10
    if method == "jcbb":
        chosen = jcbb(z, zhat, S_pred, R_env, ok, 0.95).assoc
        out = drop_ambiguous(z, zhat, S_pred, R_env, ok, chosen, 4.0)
    else:
        chosen = nearest_neighbour(d2, ok)
        out = drop_ambiguous(z, zhat, S_pred, R_env, ok, chosen, 4.0)
    others = [0, 1, 2, 4, 5, 6]
    np.testing.assert_array_equal(chosen[others], others)
    assert set(chosen[[3, 7]].tolist()) == {3, 7}  # at 2 cm nearest neighbour exchanges them
    expected = np.arange(8)
    if dropped:
        expected[[3, 7]] = -1
    np.testing.assert_array_equal(out, expected)


def random_instance(rng, m, c):
    n = c
    ekf = FeatureEKF([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    pts = rng.uniform(-2.0, 2.0, (n, 2)) + [2.5, 0.0]
    pts = np.array([[np.cos(ekf.x[2]) * p[0] - np.sin(ekf.x[2]) * p[1],
                     np.sin(ekf.x[2]) * p[0] + np.cos(ekf.x[2]) * p[1]] for p in pts])
    ekf.x = np.concatenate([ekf.x[:3], pts.ravel()])
    A = rng.normal(size=(3 + 2 * n, 3 + 2 * n)) * 0.03
    ekf.P = A @ A.T + np.diag(np.concatenate([[0.3**2, 0.3**2, 0.1**2], np.full(2 * n, 0.01)]))
    zhat, S_pred = build_problem(ekf)
    true_pose = rng.multivariate_normal(ekf.x[:3], ekf.P[:3, :3])
    feats = rng.multivariate_normal(ekf.x, ekf.P)[3:].reshape(n, 2)
    k = min(m - 1, n)
    seen = rng.choice(n, size=k, replace=False)
    z = observe_from(true_pose, feats[seen]) + rng.normal(0, [0.01, 0.005], (k, 2))
    clutter = zhat[rng.integers(0, n, m - k)] + rng.normal(0, [0.3, 0.15], (m - k, 2))
    z = np.vstack([z, clutter])
    z[:, 1] = wrap_angle(z[:, 1])
    perm = rng.permutation(m)
    return z[perm], zhat, S_pred


@pytest.mark.parametrize("seed", range(30))
def test_jcbb_matches_exhaustive_search(seed):
    rng = np.random.default_rng(seed)
    m, c = int(rng.integers(2, 5)), int(rng.integers(2, 5))
    z, zhat, S_pred = random_instance(rng, m, c)
    d2, ok = individual_test(z, zhat, S_pred, R, 0.999)
    ok &= rng.random(ok.shape) < 0.9  # an arbitrary unary mask as well
    res = jcbb(z, zhat, S_pred, R, ok, 0.95, ic_d2=d2)
    ref = exhaustive_jc(z, zhat, S_pred, R, ok, 0.95)
    assert res.complete
    assert res.n_pairs == ref.n_pairs
    np.testing.assert_array_equal(res.assoc, ref.assoc)
    assert res.d2 == pytest.approx(ref.d2, rel=1e-9, abs=1e-12)


def test_random_instances_are_not_trivial():
    """The exhaustive comparison means something only if the instances have ambiguity in them."""
    ambiguous = 0
    for seed in range(30):
        rng = np.random.default_rng(seed)
        m, c = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        z, zhat, S_pred = random_instance(rng, m, c)
        _, ok = individual_test(z, zhat, S_pred, R, 0.999)
        ambiguous += int(np.any(ok.sum(axis=1) >= 2))
    assert ambiguous >= 10


def test_jcbb_node_limit_returns_best_so_far():
    ekf, ys = row_of_features(pose_std=(2.0, 2.0, 0.5))
    zhat, S_pred = build_problem(ekf)
    z = observe_from(np.array([0.0, 0.3, 0.0]), np.stack([np.full(7, 2.0), ys], axis=1))
    _, ok = individual_test(z, zhat, S_pred, R, 0.99)
    full = jcbb(z, zhat, S_pred, R, ok, 0.95)
    assert full.complete and full.nodes > 8
    res = jcbb(z, zhat, S_pred, R, ok, 0.95, max_nodes=5)
    assert not res.complete
    assert 1 <= res.n_pairs < 7
    assert joint_d2(z, zhat, S_pred, R, res.assoc) <= chi2.ppf(0.95, 2 * res.n_pairs)


def test_known_association():
    np.testing.assert_array_equal(known_association([5, -1, 7, 2], [2, 9, 5]), [2, -1, -1, 0])


def test_chi2_threshold():
    assert chi2_threshold(0.95, 2) == pytest.approx(5.991, abs=1e-3)


@pytest.mark.parametrize("k", [1, 2])
def test_chance_fits_is_the_expected_number_of_uniform_detections_inside_the_joint_gate(k):
    """Monte Carlo: points uniform at density lambda^k in the 2k-dimensional innovation space;
    the share inside nu^T S^-1 nu <= gamma times the box's volume is the gate's volume."""
    rng = np.random.default_rng(k)
    A = rng.normal(size=(2 * k, 2 * k)) * 0.1
    S = A @ A.T + 0.01 * np.eye(2 * k)
    gamma = chi2_threshold(0.95, 2 * k)
    half = np.sqrt(gamma * np.diag(S))  # the ellipsoid's half-extent on each axis
    pts = rng.uniform(-half, half, size=(400_000, 2 * k))
    inside = np.einsum("ij,jk,ik->i", pts, np.linalg.inv(S), pts) <= gamma
    volume = inside.mean() * np.prod(2 * half)
    density = 0.3
    expected = density**k * volume
    assert chance_fits(np.linalg.slogdet(S)[1], k, density, 0.95) == pytest.approx(expected, rel=0.02)
    assert chance_fits(np.linalg.slogdet(S)[1], k, 0.0, 0.95) == 0.0


R_SIM = np.diag([0.02**2, np.radians(1.0) ** 2])  # the simulated feature sensor's noise


def _one_feature_map(heading_sd: float) -> FeatureEKF:
    """A feature 2 m ahead, mapped from a well-known pose whose heading then became uncertain by
    ``heading_sd`` (a step in wall contact)."""
    ekf = FeatureEKF(np.zeros(3), np.diag([1e-6, 1e-6, 1e-6]))
    ekf.add_features(np.array([[2.0, 0.0]]), R_SIM)
    ekf.predict(np.zeros(3), np.diag([1e-8, 1e-8, heading_sd**2]))
    return ekf


@pytest.mark.parametrize("association", ["jcbb", "nn"])
@pytest.mark.parametrize("heading_sd, bearing, clutter_rate, limit, paired", [
    # A wide gate: one clutter detection a scan in 68 degrees lands in it 6% of the time.
    (0.4, 0.3, 1.0, 0.02, False),
    (0.4, 0.3, 1.0, 0.2, True),     # ... taken at a looser limit
    (0.4, 0.3, 1.0, None, True),    # ... or when chance is not weighed
    (0.4, 0.3, 0.0, 0.02, True),    # ... or when the sensor has no clutter
    (0.01, 0.005, 1.0, 0.02, True),  # localised: a tight gate (0.4%), the same sensor
])
def test_a_lone_pairing_that_clutter_would_fit_as_well_is_refused(heading_sd, bearing, clutter_rate, limit, paired,
                                                                   association):
    import math

    from slam_gym.slam.bars import BarMap
    from slam_gym.slam.config import GateConfig, SensorModel
    from slam_gym.slam.scan_association import associate_scan

    ekf = _one_feature_map(heading_sd)
    bars = BarMap()
    bars.add(0.0, 0.0, 0.0, 0.0)  # a point landmark: no bar
    sensor = SensorModel(fov=math.radians(68), clutter_rate=clutter_rate)
    z = np.array([[2.0, bearing]])
    scan = associate_scan(ekf, bars, z, np.zeros((1, 2)), R_SIM, association, GateConfig(chance_limit=limit), sensor)
    assert scan.assoc[0] == (0 if paired else -1) and scan.refused == (not paired)
    assert not scan.may_be_new[0]  # refused is not new: it sits in the feature's gate


def test_the_joint_gate_of_two_pairings_is_what_chance_must_fit():
    """JCBB's tree search (two observations that could each be either of two features, one noise
    per observation): the two jointly compatible pairings are taken, since chance would rarely fit
    their joint gate, though it would fit either one's alone."""
    import math

    from slam_gym.slam.bars import BarMap
    from slam_gym.slam.config import GateConfig, SensorModel
    from slam_gym.slam.scan_association import associate_scan

    ekf = FeatureEKF(np.zeros(3), np.diag([1e-6, 1e-6, 1e-6]))
    ekf.add_features(np.array([[2.0, 0.0], [2.0, 0.12]]), R_SIM)
    ekf.predict(np.zeros(3), np.diag([1e-8, 1e-8, 0.4**2]))
    bars = BarMap()
    bars.add(np.zeros(2), 0.0, np.zeros(2), 0.0)
    sensor = SensorModel(fov=math.radians(68), clutter_rate=1.0)
    turned = np.array([[2.0, 0.3], [2.0, 0.42]])  # both features, seen 0.3 rad off
    R_each = np.stack([R_SIM, R_SIM])
    both = associate_scan(ekf, bars, turned, np.zeros((2, 2)), R_each, "jcbb", GateConfig(), sensor)
    assert both.assoc.tolist() == [0, 1] and not both.refused
    density = 1.0 / (3.0 * math.radians(68))
    one = np.linalg.slogdet(ekf.predicted_covariance([0]) + R_SIM)[1]
    joint = np.linalg.slogdet(ekf.predicted_covariance([0, 1]) + np.kron(np.eye(2), R_SIM))[1]
    assert chance_fits(one, 1, density, 0.95) > 0.02 > chance_fits(joint, 2, density, 0.95)


def test_is_one_to_one_is_at_most_one_allowed_pair_per_row_and_per_column():
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(3000):
        shape = tuple(rng.integers(0, 5, 2))
        c = rng.random(shape) < rng.uniform(0.05, 0.5)
        expected = c.size > 0 and c.sum(axis=1).max() <= 1 and c.sum(axis=0).max() <= 1
        assert is_one_to_one(c) == expected, c
        seen.add(bool(expected))
    assert seen == {True, False}
    # empty rows and columns do not count against it
    assert is_one_to_one(np.array([[False, True, False], [False, False, False], [True, False, False]]))
    assert not is_one_to_one(np.array([[True, True], [False, False]]))
    assert not is_one_to_one(np.zeros((0, 3), bool))


@pytest.mark.parametrize("association", ["jcbb", "nn"])
def test_the_scan_association_leaves_out_a_twin_pairing_only_with_an_ambiguity_margin(association):
    """``associate_scan`` end to end: the row of features plus a twin 4 cm beside feature 3,
    point landmarks (no bars). With ``GateConfig.ambiguity_margin`` 4 observation 3 stays
    unpaired under either association; without one it is paired, and the other six always are."""
    from slam_gym.slam.bars import BarMap
    from slam_gym.slam.config import GateConfig, SensorModel
    from slam_gym.slam.scan_association import associate_scan

    R_env = np.diag([0.02**2, np.radians(1.0) ** 2])
    ekf, ys = row_of_features(pose_std=(0.05, 0.05, 0.01))
    ekf.add_features(observe_from(ekf.x[:3], np.array([[2.0, 0.04]])), np.diag([1e-8, 1e-10]))
    bars = BarMap()
    bars.add(np.zeros(8), 1e-4, np.zeros(8), 1e-4)
    z = observe_from(np.array([0.0, 0.02, 0.0]), np.stack([np.full(7, 2.0), ys], axis=1))
    sensor = SensorModel(clutter_rate=0.0)
    for margin, paired in ((4.0, [0, 1, 2, -1, 4, 5, 6]), (None, None)):
        out = associate_scan(ekf, bars, z, np.zeros((7, 2)), R_env, association, GateConfig(ambiguity_margin=margin),
                             sensor).assoc
        if paired is not None:
            np.testing.assert_array_equal(out, paired)
        else:
            np.testing.assert_array_equal(out[[0, 1, 2, 4, 5, 6]], [0, 1, 2, 4, 5, 6])
            assert out[3] in (3, 7)
