"""Association under a heading too uncertain for one linearisation (``slam.heading_split``,
``GateConfig.split_heading_sd``): the Gaussian sum along the heading, and a filter that re-finds
the mapped features after a blind turn whose odometry is a radian off, against ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam_gym.angles import wrap_angle
from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig
from slam_gym.slam.config import GateConfig, SensorModel
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.slam.geometry import range_bearing
from slam_gym.slam.heading_split import heading_components, split_heading

R = np.diag([0.02**2, math.radians(1.0) ** 2])
FOV = math.radians(68.0)


def test_components_sum_to_the_prior():
    """Weighted, the components' means and spread give back the prior's mean and covariance
    (to the truncation at 3 SD), and each has the requested heading SD."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(7, 7))
    P = A @ A.T * 0.05
    P[2, 2] = 0.8**2
    ekf = FeatureEKF(np.zeros(3))
    ekf.x = rng.normal(size=7)
    ekf.P = P
    offsets, log_w, gain, Pc = heading_components(ekf, 0.1)
    w = np.exp(log_w - log_w.max())
    w /= w.sum()
    means = ekf.x + offsets[:, None] * gain
    mean = w @ means
    spread = (means - mean).T * w @ (means - mean)
    assert math.sqrt(Pc[2, 2]) == pytest.approx(0.1)
    np.testing.assert_allclose(mean, ekf.x, atol=1e-9)
    np.testing.assert_allclose(Pc + spread, P, rtol=0.03, atol=2e-3)


def _gated_pairing(component, z):
    """Observation i with feature i where inside its 99% individual gate, else unpaired."""
    zhat, Hr, Hf = component.predict_observations()
    assoc = np.full(len(z), -1, dtype=np.intp)
    for i in range(len(z)):
        cols = [0, 1, 2, 3 + 2 * i, 4 + 2 * i]
        H = np.hstack([Hr[i], Hf[i]])
        S = H @ component.P[np.ix_(cols, cols)] @ H.T + R
        nu = z[i] - zhat[i]
        nu[1] = wrap_angle(nu[1])
        if nu @ np.linalg.solve(S, nu) <= 9.21:
            assoc[i] = i
    return assoc


@pytest.mark.parametrize("invariant", [True, False])
def test_a_split_learns_no_heading_from_features_placed_under_the_same_uncertainty(invariant):
    """Two features placed from a pose whose heading SD is 0.6 rad, seen again at once: they turn
    with the pose, so they say nothing of the heading. Every component of the split must pair them
    (the invariant filter moves a component on the group, turning the robot and the features
    together about the origin) and the prior collapsed to that hypothesis keeps the heading SD.
    With the standard filter, whose corrections are additive, the far components misplace them by
    the linearisation error (1 - cos 1.8) x 2.3 m, pair nothing there, and the split narrows the
    heading on no evidence: the cartesian error is what the invariant form removes."""
    ekf = FeatureEKF(np.zeros(3), invariant=invariant)
    ekf.P = np.diag([1e-4, 1e-4, 0.6**2])
    z = np.array([[2.3, 0.3], [2.0, -0.4]])
    ekf.add_features(z, R)
    split = split_heading(ekf, 0.125, 0.9, -math.log(3.0 * FOV), lambda comp: _gated_pairing(comp, z),
                          lambda comp, assoc: comp.prepare_update(assoc, z, R).log_density)
    assert split.assoc.tolist() == [0, 1]
    assert split.dominant
    heading_sd = math.sqrt(split.P[2, 2])
    if invariant:
        assert heading_sd > 0.55
        np.testing.assert_allclose(split.x, ekf.x, atol=0.03)
    else:
        assert heading_sd < 0.45


def test_the_collapse_weighs_every_component_the_hypothesis_fits():
    """Heading prior N(0, 0.8^2); a scan whose two pairings have the density of a heading reading
    N(0.3, 0.3^2) at every component, though the gates choose them at the one component nearest
    0.3 only (elsewhere the scan pairs nothing, at a clutter density too small to compete). The
    collapse is that hypothesis' posterior over all the components: near the product of the two
    Gaussians (mean 0.263, SD 0.281) blurred by the components' own SD (0.1), not the one
    component the gates chose (SD 0.1)."""
    ekf = FeatureEKF(np.zeros(3))
    ekf.P = np.diag([1e-4, 1e-4, 0.8**2])
    z = np.array([[2.0, 0.3], [2.2, -0.2]])
    ekf.add_features(z, R)
    offsets, _, gain, _ = heading_components(ekf, 0.1)
    chosen = ekf.x[2] + gain[2] * offsets[np.argmin(np.abs(ekf.x[2] + gain[2] * offsets - 0.3))]

    def associate(comp):
        return np.array([0, 1] if abs(comp.x[2] - chosen) < 1e-9 else [-1, -1], dtype=np.intp)

    def density(comp, assoc):
        return -0.5 * ((comp.x[2] - 0.3) / 0.3) ** 2

    split = split_heading(ekf, 0.1, 0.9, -30.0, associate, density)
    assert split.dominant and split.assoc.tolist() == [0, 1]
    post_var = 1.0 / (1.0 / 0.8**2 + 1.0 / 0.3**2)
    assert split.x[2] == pytest.approx(0.3 * post_var / 0.3**2, abs=0.02)
    assert math.sqrt(post_var) < math.sqrt(split.P[2, 2]) < math.sqrt(post_var + 0.1**2) + 0.01
    # the detection term weighs the components too: here as a second reading N(-0.4, 0.3^2)
    detected = split_heading(ekf, 0.1, 0.9, -30.0, associate, density,
                             lambda comp, assoc: -0.5 * ((comp.x[2] + 0.4) / 0.3) ** 2)
    post_var = 1.0 / (1.0 / 0.8**2 + 2.0 / 0.3**2)
    assert detected.x[2] == pytest.approx((0.3 - 0.4) * post_var / 0.3**2, abs=0.02)
    assert math.sqrt(post_var) < math.sqrt(detected.P[2, 2]) < math.sqrt(post_var + 0.1**2) + 0.01
    # a density that cannot be formed at a far component leaves that one out
    far = ekf.x[2] + gain[2] * offsets[0]
    holed = split_heading(ekf, 0.1, 0.9, -30.0, associate,
                          lambda comp, assoc: math.nan if abs(comp.x[2] - far) < 1e-9 else density(comp, assoc))
    assert np.isfinite(holed.x).all() and holed.x[2] == pytest.approx(split.x[2], abs=1e-6)


def _scan(pose, features, rng):
    zr = range_bearing(pose, features)
    seen = (np.abs(zr[:, 1]) <= FOV / 2) & (zr[:, 0] < 3.0)
    z = zr[seen] + rng.normal(size=(int(seen.sum()), 2)) * np.sqrt(np.diag(R))
    return z, seen.nonzero()[0]


def _blind_turn_error(seed: int, split: float | None, one_a_scan: bool = False, missed: float = 1.0,
                      turn_var: float = 0.1):
    """Map six features from a known start, turn away and back blind with odometry that misses
    ``missed`` rad of the first turn (one radian) but calls its heading SD 0.9 rad (``turn_var``
    per step), then re-see them; the pose error and
    heading error after the first scan that pairs, and whether any pairing is wrong
    (``one_a_scan``: the re-seeing scans keep their first observation only). Also the last report."""
    rng = np.random.default_rng(seed)
    ang, dist = rng.uniform(0.6, 1.4, 6), rng.uniform(1.8, 2.9, 6)  # irregular: no look-alike turn
    features = np.column_stack([dist * np.cos(ang), dist * np.sin(ang)])
    config = FeatureSLAMConfig(sensor=SensorModel(fov=FOV, max_range=3.0, clutter_rate=0.0), association="jcbb",
                               gates=GateConfig(split_heading_sd=split))
    slam = FeatureSLAM(config, np.random.default_rng(seed + 1))
    pose = np.array([0.0, 0.0, 1.0])
    slam.reset(pose)
    handles = {}
    still = (np.zeros(3), np.diag([1e-6, 1e-6, 1e-6]))
    for _ in range(10):  # the map, from a pose known well
        z, ids = _scan(pose, features, rng)
        rep = slam.step(*still, z, None, R)
        handles.update({int(h): int(i) for h, i in zip(rep.observation_handles, ids) if h >= 0})
    turn = np.diag([1e-4, 1e-4, turn_var])  # eight blind steps of 3 cm (a wall pushed)
    for k in range(8):
        true_turn = -0.25 if k < 4 else 0.25
        pose = np.array([pose[0] + 0.03 * math.cos(pose[2]), pose[1] + 0.03 * math.sin(pose[2]),
                         wrap_angle(pose[2] + true_turn)])
        rep = slam.step(np.array([0.03, 0.0, true_turn + missed / 4 if k < 4 else true_turn]), turn,
                        np.zeros((0, 2)), None, R)
    assert math.sqrt(rep.pose_cov[2, 2]) > math.sqrt(8 * turn_var) - 0.01
    wrong = False
    for _ in range(5):
        z, ids = _scan(pose, features, rng)
        if one_a_scan:
            z, ids = z[:1], ids[:1]
        rep = slam.step(*still, z, None, R)
        paired = rep.associations >= 0
        wrong |= any(handles.get(int(h), -1) != int(i) for h, i in zip(rep.observation_handles[paired], ids[paired]))
        if paired.any():
            break
    err = rep.pose - pose
    return math.hypot(err[0], err[1]), abs(wrap_angle(err[2])), wrong, rep


def test_a_split_prior_re_finds_the_map_after_a_blind_turn_a_radian_off():
    split = [_blind_turn_error(seed, 0.25) for seed in range(6)]
    plain = [_blind_turn_error(seed, None) for seed in range(6)]
    for xy, th, wrong, _ in split:
        assert xy < 0.08 and th < 0.04 and not wrong
    # one linearisation at a heading a radian off puts the position further off
    assert sum(s[0] < p[0] for s, p in zip(split, plain)) >= 5
    assert np.mean([p[0] for p in plain]) > 1.5 * np.mean([s[0] for s in split])


def test_a_lone_sighting_under_a_lost_heading_is_held_back():
    """One sighting cannot tell the heading from the position along its arc, nor make a
    hypothesis dominant: past the limit the scan is held, or left unpaired where no heading
    pairs it likelier than none; either way the filter dead-reckons, where the ordinary
    association would pair it."""
    plain_paired = 0
    for seed in range(4):
        split = _blind_turn_error(seed, 0.25, one_a_scan=True, missed=0.3, turn_var=0.02)[3]
        plain = _blind_turn_error(seed, None, one_a_scan=True, missed=0.3, turn_var=0.02)[3]
        assert split.n_paired == 0 and not split.new_feature.any()
        assert math.sqrt(split.pose_cov[2, 2]) > 0.25
        plain_paired += plain.n_paired
    assert plain_paired >= 2  # the heading SD (0.4 rad) is past the limit when they pair


@pytest.mark.parametrize("field,bad", [("split_heading_sd", 0.0), ("split_heading_sd", 0.04), ("split_heading_sd", 4.0),
                                       ("split_dominance", 0.5), ("split_dominance", 1.0)])
def test_split_settings_are_validated(field, bad):
    with pytest.raises(ValueError, match=f"gates.{field}"):
        GateConfig(**{field: bad})


def _turned(points, angle):
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def test_a_look_alike_heading_whose_features_in_view_are_missed_does_not_collapse_the_split():
    """Seven features mapped from a start known well, seen five times; the robot turns blind in
    place, its odometry 0.3 rad short with a heading SD of 0.6. It now faces two unmapped
    landmarks laid out as two mapped ones are (within 5 cm), one radian away: a heading 0.7 rad
    off the estimate (1.2 SD) pairs both. That heading also puts the five other mapped features
    in view, and none is seen, so the split scores it down by the missed detections and does
    not collapse on it: nothing pairs and the heading SD stays wide."""
    here = np.array([[2.0, 0.35], [2.3, -0.25], [1.2, 0.3], [1.5, -0.35], [1.8, 0.05], [2.5, 0.3], [1.4, -0.1]])
    mapped = _turned(here, 1.0)  # the world points seen from heading 1.0 where ``here`` is seen from 0
    new = here[:2] + np.array([[0.0, 0.0], [0.0, 0.05]])  # unmapped, laid out as the first two within 5 cm
    config = FeatureSLAMConfig(sensor=SensorModel(fov=FOV, max_range=3.0, clutter_rate=0.0), association="jcbb")
    slam = FeatureSLAM(config, np.random.default_rng(0))
    slam.reset(np.array([0.0, 0.0, 1.0]))
    still = (np.zeros(3), np.diag([1e-8, 1e-8, 1e-8]))
    for _ in range(5):
        rep = slam.step(*still, range_bearing(np.array([0.0, 0.0, 1.0]), mapped), None, R)
    assert rep.n_features == 7
    for _ in range(8):  # turn by -1.0 in place, read as -0.7
        rep = slam.step(np.array([0.0, 0.0, -0.7 / 8]), np.diag([1e-8, 1e-8, 0.045]), np.zeros((0, 2)), None, R)
    assert math.sqrt(rep.pose_cov[2, 2]) > 0.55
    for _ in range(3):
        rep = slam.step(*still, range_bearing(np.zeros(3), new), None, R)
        assert (rep.associations < 0).all()
    assert math.sqrt(rep.pose_cov[2, 2]) > 0.5
    assert abs(wrap_angle(rep.pose[2] - 0.3)) < 0.05


def test_a_sighting_no_split_component_explains_is_not_paired_at_the_wide_prior():
    """Four features mapped from a start known well; the robot turns a radian in place, blind,
    its heading SD grown to 0.6, and sees one unmapped landmark at the range of one of them. At
    the prior mean the landmark lies a radian (1.7 SD) from that feature's predicted bearing, inside
    the ordinary gate; the split's one heading that pairs them also puts the other three features
    in view, all missed, so its likeliest hypothesis pairs nothing. The sighting is then paired
    with nothing (an update there would turn the heading a radian the wrong way) and kept as a
    candidate."""
    features = np.array([[r * math.cos(b), r * math.sin(b)] for r, b in [(2.0, 0.0), (1.6, 0.15), (2.4, -0.15), (1.8, 0.3)]])
    config = FeatureSLAMConfig(sensor=SensorModel(fov=FOV, max_range=3.0, clutter_rate=0.0), association="jcbb")
    slam = FeatureSLAM(config, np.random.default_rng(0))
    slam.reset(np.zeros(3))
    still = (np.zeros(3), np.diag([1e-8, 1e-8, 1e-8]))
    for _ in range(5):
        rep = slam.step(*still, range_bearing(np.zeros(3), features), None, R)
    for _ in range(8):  # a radian in place, read right, with a heading SD of 0.6
        rep = slam.step(np.array([0.0, 0.0, 1.0 / 8]), np.diag([1e-8, 1e-8, 0.045]), np.zeros((0, 2)), None, R)
    assert math.sqrt(rep.pose_cov[2, 2]) > 0.55
    landmark = np.array([[2.0 * math.cos(1.0), 2.0 * math.sin(1.0)]])
    rep = slam.step(*still, range_bearing(np.array([0.0, 0.0, 1.0]), landmark), None, R)
    assert (rep.associations < 0).all() and rep.n_candidates == 1
    assert math.sqrt(rep.pose_cov[2, 2]) > 0.55 and abs(wrap_angle(rep.pose[2] - 1.0)) < 0.01


def test_an_undone_pairing_leaves_a_candidate_and_a_scan_that_counts_no_misses():
    """What a scan whose split paired nothing hands on (``feature_slam._unpaired``): no
    pairing, the observations it had paired kept for candidates, and ``refused``, so that the
    features it may have seen count no miss (a tentative one would be dropped as clutter) and
    give the kidnap detector no evidence."""
    from slam_gym.slam.feature_slam import _unpaired
    from slam_gym.slam.scan_association import ScanAssociation
    scan = ScanAssociation(np.array([2, -1]), np.array([False, True]), None, None, np.array([False, False]),
                           np.zeros((2, 3), bool), np.array([1.5]), np.array([0.4]))
    out = _unpaired(scan)
    assert out.assoc.tolist() == [-1, -1] and out.refused and out.prepared is None
    assert out.between_gates.tolist() == [True, False] and out.may_be_new.tolist() == [False, True]
    assert len(out.pair_d2) == 0 and len(out.pair_noise_share) == 0
