"""Map management for sparse and uncertain scans (issue 12, item 2): observations that can be
neither paired nor initialised are kept as candidates and decided by evidence (a feature, merged,
or dropped as clutter), and duplicate features are merged when the scans show them to be one
landmark, never when a scan shows two.

The scenes are built by hand: a robot standing still at the origin, point landmarks, exact
geometry plus seeded noise, so that where an observation falls between the pairing gate
(chi-square 9.2 at 99%) and the new-feature gate (23.0 at 99.999%) is known."""

from __future__ import annotations

import numpy as np
import pytest

from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig
from slam_gym.slam.candidates import CandidateList, gated_pairs, placed_points
from slam_gym.slam.config import CandidateConfig, MergeConfig
from slam_gym.slam.duplicates import DuplicateMerger
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.slam.geometry import range_bearing

R = np.diag([0.02**2, 0.02**2])
Q_STILL = np.diag([1e-10, 1e-10, 1e-10])
A = np.array([2.0, 0.0])
# 0.16 m beside A at 2 m: 4 bearing SD (chi-square about 15 against A's prediction).
BESIDE_A = np.array([2.0, 0.16])
FAR = np.array([0.0, 2.0])


def _filter(**groups) -> FeatureSLAM:
    return FeatureSLAM(FeatureSLAMConfig.from_dict({"relocation": {"enabled": False}, **groups}),
                       rng=np.random.default_rng(0))


def _scan(points, rng, pose=(0.0, 0.0, 0.0)):
    z = range_bearing(np.asarray(pose, float), np.asarray(points, float).reshape(-1, 2))
    return z + rng.normal(0.0, 0.3 * 0.02, z.shape)  # well inside R: the gates decide, not luck


def _step(slam, points, rng):
    return slam.step(np.zeros(3), Q_STILL, _scan(points, rng), None, R)


def _mapped_a_and_far(slam, rng, scans=20):
    for _ in range(scans):
        rep = _step(slam, [A, FAR], rng)
    assert rep.n_features == 2
    return rep


def test_a_landmark_beside_a_mapped_one_becomes_a_feature_after_three_telling_scans():
    rng = np.random.default_rng(1)
    slam = _filter()
    _mapped_a_and_far(slam, rng)
    created_at = None
    for k in range(1, 6):
        rep = _step(slam, [A, FAR, BESIDE_A], rng)
        assert rep.associations[0] >= 0 and rep.associations[2] == -1  # A pairs; the new one cannot
        if rep.new_feature[2]:
            created_at = k
            break
        assert rep.n_candidates == 1 and rep.n_features == 2
    assert created_at == 3 and rep.n_features == 3 and rep.n_candidates == 0
    assert np.linalg.norm(rep.feature_means[2] - BESIDE_A) < 0.05
    # From then on each landmark pairs its own feature.
    rep = _step(slam, [A, FAR, BESIDE_A], rng)
    assert rep.associations[0] != rep.associations[2] and (rep.associations >= 0).all()


def test_without_candidates_the_landmark_beside_a_mapped_one_is_lost_for_good():
    rng = np.random.default_rng(1)
    slam = _filter(candidates={"sightings": None})
    _mapped_a_and_far(slam, rng)
    for _ in range(20):
        rep = _step(slam, [A, FAR, BESIDE_A], rng)
    assert rep.n_features == 2 and rep.n_candidates == 0


def test_seen_alone_beside_its_neighbour_it_stays_a_candidate_until_its_age_runs_out():
    """A hidden, the observation beside it may be A itself seen where the map does not expect
    it: no scan tells them apart, so it never starts a feature by default, and leaves the list
    after ``max_age`` steps; with ``persistent_sightings`` it starts one after that many."""
    rng = np.random.default_rng(2)
    slam = _filter()
    _mapped_a_and_far(slam, rng)
    age = slam.config.candidates.max_age
    for k in range(1, age + 3):
        rep = _step(slam, [FAR, BESIDE_A], rng)
        assert not rep.new_feature.any() and rep.n_features == 2
        assert rep.n_candidates == (0 if k == age + 2 else 1)
    assert slam.candidates.n_dropped == 1 and slam.candidates.n_promoted == 0

    slam = _filter(candidates={"persistent_sightings": 10})
    _mapped_a_and_far(slam, rng)
    for k in range(1, 11):
        rep = _step(slam, [FAR, BESIDE_A], rng)
        assert rep.new_feature[1] == (k == 10)
    assert rep.n_features == 3


def test_a_candidate_seen_once_is_dropped_as_clutter_after_its_misses():
    rng = np.random.default_rng(3)
    slam = _filter()
    _mapped_a_and_far(slam, rng)
    rep = _step(slam, [A, FAR, BESIDE_A], rng)
    assert rep.n_candidates == 1
    misses = slam.config.candidates.max_misses
    for k in range(1, misses + 1):
        rep = _step(slam, [A, FAR], rng)
        assert rep.n_candidates == (0 if k == misses else 1)
    assert rep.n_features == 2 and slam.candidates.n_dropped == 1 and slam.candidates.n_promoted == 0


def test_a_candidate_is_re_sighted_by_the_nearest_observation_under_the_sensor_noise():
    """A landmark 3 m ahead became a candidate under a heading SD of 0.06 rad; the next scan
    holds it 1.7 cm further along the line of sight and a clutter detection 9 cm across it.
    With the pose's share in the covariances (0.18 m across) the detection across is the nearer
    one; the pose error moves both observations of the scan alike, though, and the candidate's
    placement shares it, so the sensor's share ranks them: the landmark's observation re-sights
    the candidate and starts the feature, the detection starts a candidate of its own."""
    pose, pose_cov = np.array([0.0, 0.0, 0.0]), np.diag([1e-4, 1e-4, 0.06**2])
    R = np.diag([0.02**2, 0.005**2])
    c = CandidateList(CandidateConfig(sightings=2))
    two = np.array([2, 2])
    pts, covs, scatters = placed_points(pose, pose_cov, np.array([[3.0, 0.0]]), R, scatter=True)
    c.observe(pts, covs, np.array([True]), two[:1], 0, 9.21, np.zeros(0, bool), scatters)
    z = np.array([[3.0 + 0.017, 0.0], [3.0, 0.09 / 3.0]])  # the landmark, the clutter detection
    pts, covs, scatters = placed_points(pose, pose_cov, z, R, scatter=True)
    promote = c.observe(pts, covs, np.array([True, True]), two, 1, 9.21, np.ones(1, bool), scatters)
    assert promote.tolist() == [True, False]
    assert len(c) == 1 and np.allclose(c.points[0], pts[1])
    # Ranked by the full covariances the detection across would have taken the candidate.
    c = CandidateList(CandidateConfig(sightings=2))
    first = placed_points(pose, pose_cov, np.array([[3.0, 0.0]]), R)
    c.observe(*first, np.array([True]), two[:1], 0, 9.21, np.zeros(0, bool))
    assert c.observe(pts, covs, np.array([True, True]), two, 1, 9.21, np.ones(1, bool)).tolist() == [False, True]


def test_candidate_list_unit_rules():
    c = CandidateList(CandidateConfig(sightings=2, persistent_sightings=4, max_age=5, max_misses=2))
    cov = np.diag([0.01**2, 0.01**2])[None]
    yes, no, two = np.array([True]), np.array([False]), np.array([2])
    p = np.array([[1.0, 1.0]])
    assert not c.observe(p, cov, yes, two, 0, 9.21, np.zeros(0, bool)).any()
    assert c.observe(p + 0.005, cov, yes, two, 1, 9.21, np.ones(1, bool)).all()  # the second telling sighting
    assert len(c) == 0 and c.n_promoted == 1
    # Not telling: it takes the persistent four.
    q = np.array([[3.0, 3.0]])
    for t in range(4):
        assert c.observe(q, cov, no, two, 10 + t, 9.21, np.ones(len(c), bool))[0] == (t == 3)
    assert c.n_promoted == 2 and len(c) == 0
    # Missed twice in view: clutter.
    c.observe(q, cov, no, two, 20, 9.21, np.zeros(0, bool))
    for t in (21, 22):
        c.observe(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, bool), np.zeros(0, int), t, 9.21, np.ones(len(c), bool))
    assert len(c) == 0 and c.n_dropped == 1
    # Out of view, unseen for longer than max_age: dropped too.
    c.observe(q, cov, no, two, 30, 9.21, np.zeros(0, bool))
    c.observe(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, bool), np.zeros(0, int), 36, 9.21, np.zeros(1, bool))
    assert len(c) == 0 and c.n_dropped == 2
    # A paired feature that now holds a candidate within its gate explains it: merged.
    c.observe(q, cov, no, two, 40, 9.21, np.zeros(0, bool))
    c.explain(np.array([[3.0, 3.5]]), np.diag([0.01**2] * 2)[None], 9.21)  # 0.5 m off: a different one
    assert len(c) == 1
    c.explain(np.array([[3.02, 3.0]]), np.diag([0.02**2] * 2)[None], 9.21)
    assert len(c) == 0 and c.n_merged == 1


def test_a_new_landmark_waits_for_new_sightings_and_clutter_never_enters():
    """Delayed initialisation of every new feature (``new_sightings=2``): a landmark seen in two
    scans starts a feature on the second; a spurious detection that does not come back never
    does."""
    rng = np.random.default_rng(9)
    slam = _filter(candidates={"new_sightings": 2})
    rep = _step(slam, [A, FAR], rng)
    assert rep.n_features == 0 and rep.n_candidates == 2
    rep = _step(slam, [A, FAR, np.array([1.0, 1.5])], rng)  # the third is clutter
    assert rep.n_features == 2 and rep.new_feature.tolist() == [True, True, False]
    for _ in range(5):
        rep = _step(slam, [A, FAR], rng)
    assert rep.n_features == 2 and rep.n_candidates == 0 and slam.candidates.n_dropped == 1
    immediate = _filter()
    assert _step(immediate, [A, FAR, np.array([1.0, 1.5])], rng).n_features == 3


@pytest.mark.parametrize("clutter_rate, clutter_share, delayed", [(1.0, 0.2, True), (0.1, 0.2, False),
                                                                 (1.0, None, False)])
def test_a_sensor_whose_clutter_is_a_fair_share_of_its_detections_delays_every_new_feature(
        clutter_rate, clutter_share, delayed):
    """One spurious detection a scan beside a landmark (a narrow camera in clutter): new
    features wait for a second sighting, so the clutter, somewhere else each scan, never enters
    the map; a sensor with little clutter (or ``clutter_share`` None) starts them at once."""
    rng = np.random.default_rng(3)
    slam = _filter(sensor={"fov": np.radians(68.0), "clutter_rate": clutter_rate},
                   candidates={"clutter_share": clutter_share})
    spurious = [np.array([1.2, -0.5]), np.array([2.5, 0.8]), np.array([1.6, 0.6])]
    reports = [_step(slam, [A, junk], rng) for junk in spurious]
    if delayed:
        assert reports[0].n_features == 0 and reports[1].n_features == 1  # A, on its second sighting
        assert reports[1].new_feature.tolist() == [True, False] and reports[2].n_features == 1
    else:
        assert reports[0].n_features == 2  # A and the first spurious detection, at once


def test_gated_pairs_are_one_to_one_nearest_first():
    cov = np.repeat(np.eye(2)[None] * 0.01, 3, axis=0)
    a = np.array([[0.0, 0.0], [0.05, 0.0], [5.0, 5.0]])
    b = np.array([[0.04, 0.0], [0.2, 0.0]])
    i, j = gated_pairs(a, cov, b, cov[:2], 9.21)
    assert dict(zip(i.tolist(), j.tolist())) == {1: 0, 0: 1}


def test_placed_points_covariance_is_the_inverse_model_linearised():
    """The world point's covariance: Monte Carlo over pose and observation noise."""
    rng = np.random.default_rng(5)
    pose, P = np.array([1.0, -0.5, 0.4]), np.diag([0.01**2, 0.02**2, 0.005**2])
    z = np.array([[2.0, 0.3]])
    pts, cov = placed_points(pose, P, z, R)
    poses = pose + rng.multivariate_normal(np.zeros(3), P, 20000)
    zs = z + rng.multivariate_normal(np.zeros(2), R, 20000)
    a = poses[:, 2] + zs[:, 1]
    world = np.stack([poses[:, 0] + zs[:, 0] * np.cos(a), poses[:, 1] + zs[:, 0] * np.sin(a)], axis=1)
    np.testing.assert_allclose(world.mean(axis=0), pts[0], atol=2e-3)
    np.testing.assert_allclose(np.cov(world.T), cov[0], rtol=0.05, atol=1e-6)


# ---------------------------------------------------------------------- duplicates

def _with_duplicate_of_a(slam, rng):
    """Insert a second feature for landmark A, as a pose drifted beyond the new-feature gate
    would have created it: placed from an observation, correlated with the pose."""
    z = _scan([A + np.array([0.02, -0.03])], rng)
    idx = slam.ekf.add_features(z, R)
    slam.table.add(np.zeros(1), np.ones(1), np.zeros(1), np.ones(1), np.full(1, -1), slam.t, slam.rng)
    slam.table.memory.observed(idx, slam.t)  # confirmed, so the clutter rule leaves it to the merger
    return int(idx[0])


def test_a_duplicate_seen_as_one_landmark_is_merged_and_the_map_stays_consistent():
    rng = np.random.default_rng(6)
    slam = _filter()
    _mapped_a_and_far(slam, rng)
    _with_duplicate_of_a(slam, rng)
    merged_at = None
    for k in range(1, 6):
        rep = _step(slam, [A, FAR], rng)
        if rep.n_merged:
            merged_at = k
            break
        assert rep.n_features == 3
    assert merged_at == slam.config.merge.scans and rep.n_features == 2
    kept = rep.feature_means[np.argmin(np.linalg.norm(rep.feature_means - A, axis=1))]
    assert np.linalg.norm(kept - A) < 0.02
    np.testing.assert_allclose(slam.ekf.P, slam.ekf.P.T)
    assert np.linalg.eigvalsh(slam.ekf.P).min() > -1e-12
    rep = _step(slam, [A, FAR], rng)
    assert (rep.associations >= 0).all()


@pytest.mark.parametrize("distinct_rule", [True, False])
def test_two_landmarks_seen_apart_in_one_scan_are_never_merged(distinct_rule, monkeypatch):
    """Twin corners 9 cm apart, each seen as its own observation: one scan proves two. With a
    test of their difference this loose (it cannot tell them apart), only that rule keeps them
    apart once one of them is hidden."""
    rng = np.random.default_rng(7)
    twin = A + np.array([0.0, 0.09])
    slam = _filter(merge={"confidence": 0.9999999})
    if not distinct_rule:
        monkeypatch.setattr(slam.merger, "distinct", type("Forgetful", (set,), {"add": lambda self, key: None})())
    for _ in range(10):
        rep = _step(slam, [A, twin, FAR], rng)
    assert rep.n_features == 3
    for _ in range(30):  # then only one of them is visible at a time
        rep = _step(slam, [A, FAR], rng)
    assert (rep.n_features == 3) == distinct_rule and (slam.merger.n_merged == 0) == distinct_rule


def test_merge_features_is_the_exact_constraint_update():
    ekf = FeatureEKF(np.zeros(3), np.diag([0.05**2, 0.05**2, 0.02**2]))
    ekf.add_features(np.array([[2.0, 0.1], [2.05, 0.12], [1.0, -1.0]]), R)
    x, P = ekf.x.copy(), ekf.P.copy()
    H = np.zeros((2, len(x)))
    H[:, 3:5] = np.eye(2)
    H[:, 5:7] = -np.eye(2)
    S = H @ P @ H.T
    K = P @ H.T @ np.linalg.inv(S)
    x_ref = x + K @ (-(H @ x))
    P_ref = P - K @ S @ K.T
    keep = np.r_[0:5, 7:9]
    ekf.merge_features(0, 1)
    np.testing.assert_allclose(ekf.x, x_ref[keep], atol=1e-9)
    np.testing.assert_allclose(ekf.P, P_ref[np.ix_(keep, keep)], atol=1e-12)


# Eight point landmarks around a robot standing still, the filter told half the sensor's noise SD.
RING = (np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)
        * np.array([2.0, 2.5, 1.5, 2.2, 1.2, 1.8, 2.4, 1.6])[:, None])
R_TRUE = np.diag([0.03**2, 0.02**2])


def _told_half_the_noise(seed: int, no_scale_at_birth: bool = False, steps: int = 300):
    return _told_half_the_noise_with(seed, {}, no_scale_at_birth, steps)


def _told_half_the_noise_with(seed: int, groups: dict, no_scale_at_birth: bool = False, steps: int = 300):
    slam = _filter(**groups)
    if no_scale_at_birth:  # every feature's birth recorded under the scale the filter has now
        add = slam.table.add
        slam.table.add = lambda *a, **k: add(*a[:7], noise_scale=np.inf)
    rng = np.random.default_rng(seed)
    counts = []
    for _ in range(steps):
        z = range_bearing(np.zeros(3), RING) + rng.normal(0.0, 1.0, RING.shape) * np.sqrt(np.diag(R_TRUE))
        counts.append(slam.step(np.zeros(3), Q_STILL, z, None, R_TRUE / 4).n_features)
    return slam, counts


def test_duplicates_born_under_a_noise_since_found_too_small_are_merged():
    """Told R / 4, the filter's new-feature gate is half as wide as the scatter of the sightings:
    the first scans start second features beside true ones, and the scans then split between the
    two, which stay about 1.6 SD apart while their joint covariance shrinks with every sighting,
    so the filter's own test of their difference refuses them ever more firmly. Once the noise
    scale has more than doubled (``MergeConfig.noise_growth``), a pair with a feature born under
    the smaller scale is tested at the scan's present scatter and the pairing gate: merged, one
    feature per landmark, in 4 of these 6 seeds, where without that test the duplicates stay (in
    a fifth the two extra features leave the map before any merge, with the test or without; in
    the sixth the duplicates hold the learnt scale at 1.6, below the growth that lets the test
    act)."""
    shown = 0
    for seed in range(6):
        slam, counts = _told_half_the_noise(seed)
        _, without = _told_half_the_noise(seed, no_scale_at_birth=True)
        assert max(counts) > len(RING)  # duplicates were mapped
        assert counts[-1] <= without[-1]  # the test never leaves more features
        if counts[-1] == len(RING):
            means = slam.ekf.feature_means
            assert np.linalg.norm(means[:, None] - RING[None], axis=2).min(axis=0).max() < 0.05
            shown += slam.merger.n_merged > 0 and without[-1] > len(RING)
    assert shown >= 4


def test_a_scale_that_grew_less_than_noise_growth_leaves_the_merge_test_as_it_is():
    """With ``noise_growth`` above the scale the filter learns, nothing is tested at the scan's
    scatter: the duplicates stay, as with no birth scale recorded."""
    slam, counts = _told_half_the_noise_with(0, {"merge": {"noise_growth": 16.0}})
    _, without = _told_half_the_noise(0, no_scale_at_birth=True)
    assert slam.noise.scale < 16.0 and counts == without


def test_merger_tests_a_feature_born_under_a_smaller_noise_at_the_scans_scatter():
    """A pair 2.8 cm apart with a joint SD of 2 mm fails the filter's own test of their
    difference; with one of them born under a noise since scaled up, the test adds the scatter
    of the observation near both (SD 1 cm) and uses the pairing gate: chi-square 7.5, above the
    merge gate (6.0 at 95%), below the pairing gate (9.2 at 99%)."""
    means = np.array([[2.0, 0.0], [2.028, 0.0]])
    P = np.zeros((7, 7))
    P[3:5, 3:5] = P[5:7, 5:7] = np.eye(2) * 0.002**2 / 2
    handles = np.array([1, 2])
    view = lambda: np.ones(2, bool)  # noqa: E731
    one = np.array([[True, True]])
    scatter = lambda: np.eye(2)[None] * 0.01**2  # noqa: E731
    strict = DuplicateMerger(MergeConfig(scans=1), pairing_confidence=0.99)
    assert strict.observe(means, P, handles, np.array([0]), one, view) == []
    assert strict.observe(means, P, handles, np.array([0]), one, view, np.array([False, False]), scatter) == []
    loose = DuplicateMerger(MergeConfig(scans=1), pairing_confidence=0.99)
    assert loose.observe(means, P, handles, np.array([0]), one, view, np.array([False, True]), scatter) == [(0, 1)]
    # Beyond the pairing gate of that scatter (chi-square 34.6): not one landmark.
    far = np.array([[2.0, 0.0], [2.06, 0.0]])
    assert DuplicateMerger(MergeConfig(scans=1)).observe(far, P, handles, np.array([0]), one, view,
                                                         np.array([True, True]), scatter) == []


def test_merger_needs_its_scans_of_evidence_and_a_single_observation_near_both():
    m = DuplicateMerger(MergeConfig(scans=2, radius=0.3, confidence=0.95))
    means = np.array([[2.0, 0.0], [2.01, 0.0], [2.5, 0.0]])
    P = np.eye(9) * 1e-4
    handles = np.array([5, 9, 11])
    view = lambda: np.ones(3, bool)  # noqa: E731
    one = np.array([[True, True, False]])
    assert m.observe(means, P, handles, np.array([0]), one, view) == []
    # Two observations near the pair: no evidence either way (neither proves or merges).
    two = np.array([[True, True, False], [True, False, False]])
    assert m.observe(means, P, handles, np.array([-1, -1]), two, view) == []
    assert m.evidence == {(5, 9): 1}
    assert m.observe(means, P, handles, np.array([-1]), one, view) == [(0, 1)]
    assert m.evidence == {} and m.n_merged == 1
    # Out of view: no evidence; far apart (beyond the radius): not compared.
    assert m.observe(means, P, handles, np.array([0]), one, lambda: np.array([True, False, True])) == []
    far = np.array([[True, False, True]])
    assert m.observe(means, P, handles, np.array([0]), far, view) == [] and m.evidence == {}
    # Two observations paired with both: two landmarks, never merged.
    both = np.array([[True, True, False], [True, True, False]])
    m.observe(means, P, handles, np.array([0, 1]), both, view)
    assert (5, 9) in m.distinct
    for _ in range(3):
        assert m.observe(means, P, handles, np.array([0]), one, view) == []


@pytest.mark.parametrize("group, field, bad", [
    ("candidates", "sightings", 1), ("candidates", "persistent_sightings", 1), ("candidates", "new_sightings", 0),
    ("candidates", "max_age", 0), ("candidates", "max_misses", 0), ("candidates", "capacity", 0),
    ("candidates", "clutter_share", 0.0),
    ("merge", "radius", -1.0), ("merge", "scans", 0), ("merge", "confidence", 1.0),
    ("merge", "noise_growth", 0.5),
    ("kidnap", "evidence_threshold", 0.0), ("kidnap", "lost_rate", 0.2), ("kidnap", "lost_rate", 0.0)])
def test_bad_settings_name_the_field(group, field, bad):
    with pytest.raises(ValueError, match=f"{group}.{field}"):
        FeatureSLAMConfig.from_dict({group: {field: bad}})


def test_delayed_initialisation_without_candidates_is_refused():
    with pytest.raises(ValueError, match="candidates.new_sightings"):
        FeatureSLAMConfig.from_dict({"candidates": {"sightings": None, "new_sightings": 2}})


# ---------------------------------------------------------------------- thin-scan kidnap evidence

def test_thin_scans_accumulate_kidnap_evidence_only_when_asked():
    from slam_gym.slam.config import KidnapConfig
    from slam_gym.slam.kidnap import KidnapDetector

    off = KidnapDetector(KidnapConfig())
    for t in range(20):  # two observations a scan, both features followed and missed
        assert not off.suspicious(2, 2, 0, 0, followed=(2, 0))
        off.update(False, t)
    assert off.evidence == 0.0 and off.born_before is None

    d = KidnapDetector(KidnapConfig(evidence_threshold=9.0, lost_rate=0.1))
    p = d.rate
    miss = np.log(0.9 / (1.0 - p))
    verdicts = []
    for t in range(1, 6):
        verdicts.append(d.suspicious(2, 2, 0, 0, followed=(2, 0)))
        d.update(verdicts[-1], t)
        if t == 1:
            assert d.born_before == 1  # features born from now on do not vouch for the pose
    first = int(np.ceil(9.0 / (2 * miss)))
    assert verdicts == [k + 1 >= first for k in range(5)]
    np.testing.assert_allclose(d.evidence, 5 * 2 * miss)
    # Hits bring it down; a scan judged on its own and found localised clears it.
    d.suspicious(2, 2, 2, 2, followed=(2, 2))
    d.update(False, 7)
    np.testing.assert_allclose(d.evidence, 10 * miss + 2 * np.log(0.1 / p))
    assert not d.suspicious(6, 6, 6, 6)
    d.update(False, 8)
    assert d.evidence == 0.0 and d.born_before is None


def test_a_narrow_sensor_kidnap_is_noticed_from_thin_scans_only_with_the_evidence_on():
    """Two features in view of a 68-degree sensor, seen every scan; then the robot is carried to
    where two other points are in view. Each scan is too thin to judge alone. With the evidence
    on, the filter is lost within a few scans even though the features it maps from the wrong
    pose pair from then on (born while the evidence built up, they do not vouch for it);
    without it, and without the thin-scan watch's misses, it never notices; with the misses
    alone (the defaults), within ten scans. Empty scans count in the evidence too."""
    from slam_gym.slam import SensorModel

    here = [np.array([2.0, 0.3]), np.array([2.5, -0.4])]
    there = [np.array([1.5, 0.5]), np.array([2.2, -0.2])]  # what the robot sees once carried off
    outcome = {}
    for threshold, misses in ((None, None), (15.0, None), (None, 10)):
        rng = np.random.default_rng(10)
        slam = FeatureSLAM(FeatureSLAMConfig.from_dict({
            "sensor": SensorModel(fov=np.radians(68.0)),
            "kidnap": {"evidence_threshold": threshold, "watch_misses": misses}}), rng=np.random.default_rng(0))
        for _ in range(30):
            assert not _step(slam, here, rng).lost
        lost_at = None
        for k in range(1, 11):
            # the points "there" are 40 cm and more from "here": beyond every gate, so new
            rep = _step(slam, [p + np.array([0.0, 0.0]) for p in there], rng)
            if rep.lost:
                lost_at = k
                break
        outcome[threshold, misses] = lost_at
        if threshold is not None:
            assert slam.detector.born_before is not None  # the features born there did not count
    assert outcome[None, None] is None
    assert outcome[15.0, None] is not None and outcome[15.0, None] <= 5
    assert outcome[None, 10] is not None and outcome[None, 10] <= 10

    rng = np.random.default_rng(11)
    slam = FeatureSLAM(FeatureSLAMConfig.from_dict({
        "sensor": SensorModel(fov=np.radians(68.0)), "kidnap": {"evidence_threshold": 15.0}}),
        rng=np.random.default_rng(0))
    for _ in range(30):
        _step(slam, here, rng)
    reports = [slam.step(np.zeros(3), Q_STILL, np.zeros((0, 2)), None, R) for _ in range(6)]
    assert reports[0].kidnap_suspected is False and any(r.lost for r in reports)
