"""Relocation from the map built while lost (``slam.lost_submap``): through a narrow camera a few
held scans never hold the points a proof needs, the features mapped since the loss do; against
ground truth on the synthetic loop seen through a 68-degree view."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from slam_gym.slam import FeatureSLAMConfig
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.slam.bars import BarMap
from slam_gym.slam.lost_submap import MAX_POINTS, MIN_SEEN, submap_points, submap_scan
from test_slam_thin_watch import KIDNAP, _position_error, _run


def _lost_at_kidnap(seed, steps, submap=True):
    """The loop with a kidnap at KIDNAP and no watch (which would notice it itself): the filter
    is told it has lost track right after the kidnap's scan, as a detector would. Returns per
    step (true pose, report)."""

    def lose(t, slam, report):
        if t == KIDNAP:
            if not submap:
                slam.config = dataclasses.replace(
                    slam.config, relocation=dataclasses.replace(slam.config.relocation, submap=False))
            slam._lose_track()

    out, _, _ = _run(seed, None, True, steps, on_step=lose)
    return out


def test_a_loss_through_a_narrow_camera_is_relocated_from_the_map_built_while_lost():
    """Six seeds lost right after a kidnap: with the map built while lost, at least four are
    relocated within 150 steps, each to within 0.5 m of the truth and heading 0.1 rad; with the
    held scans alone (two or three distinct points), fewer are."""
    with_submap = without = 0
    for seed in range(6):
        out = _lost_at_kidnap(seed, KIDNAP + 150)
        ends = [t for t, (_, r) in enumerate(out, 1) if t > KIDNAP and not r.lost]
        if ends:
            true_pose, report = out[ends[0] - 1]
            assert report.relocalized
            assert _position_error(true_pose, report) < 0.5, seed
            assert abs(np.angle(np.exp(1j * (report.pose[2] - true_pose[2])))) < 0.1, seed
            with_submap += 1
        held = _lost_at_kidnap(seed, KIDNAP + 150, submap=False)
        without += any(not r.lost for _, r in held[KIDNAP:])
    assert with_submap >= 4
    assert without < with_submap


def test_the_map_built_while_lost_is_one_scan_of_its_twice_seen_features_with_their_uncertainty():
    """``submap_scan``: range and bearing of each feature seen at least twice from the filter's
    pose, its bar relative to the heading, and as noise the marginal covariance of its predicted
    observation (the pose's and the feature's uncertainty, no sensor noise)."""
    ekf = FeatureEKF(np.array([1.0, 2.0, 0.5]), np.diag([0.01, 0.02, 0.003]))
    R = np.diag([0.01, 0.001])
    ekf.add_features(np.array([[2.0, 0.1], [3.0, -0.4], [1.5, 0.3]]), R)
    bars = BarMap()
    bars.add(np.array([0.9, 1.2, 0.0]), np.full(3, 0.01), np.array([0.2, 0.3, 0.4]), np.full(3, 0.001))
    keep = submap_points(np.array([MIN_SEEN, MIN_SEEN + 3, MIN_SEEN - 1]), np.zeros(3, int))
    assert keep.tolist() == [0, 1]
    z, attrs, noise = submap_scan(ekf, bars, keep)
    assert z.shape == (2, 2) and attrs.shape == (2, 2) and noise.shape == (2, 2, 2)
    np.testing.assert_allclose(z, [[2.0, 0.1], [3.0, -0.4]], atol=1e-9)
    np.testing.assert_allclose(attrs[:, 0], [0.4, 0.7], atol=1e-9)
    np.testing.assert_allclose(attrs[:, 1], [0.2, 0.3])
    zhat, Hr, Hf = ekf.predict_observations([0, 1])
    S = ekf.predicted_covariance([0, 1], Hr, Hf)
    np.testing.assert_allclose(noise[0], S[:2, :2], atol=1e-12)
    np.testing.assert_allclose(noise[1], S[2:, 2:], atol=1e-12)
    empty = submap_scan(ekf, bars, submap_points(np.zeros(3, int), np.zeros(3, int)))
    assert [a.shape for a in empty] == [(0, 2), (0, 2), (0, 2, 2)]


def test_the_scan_of_the_map_built_while_lost_holds_its_last_seen_features():
    """``submap_points``: of more twice-seen features than ``MAX_POINTS``, the last seen, in map
    order; once-seen ones never."""
    n = MAX_POINTS + 5
    n_seen = np.full(n, MIN_SEEN)
    n_seen[3] = MIN_SEEN - 1
    last_seen = np.arange(n)[::-1].copy()  # feature 0 seen last
    last_seen[3] = 10_000
    keep = submap_points(n_seen, last_seen)
    assert keep.tolist() == [i for i in range(MAX_POINTS + 1) if i != 3]


def test_the_map_built_while_lost_is_a_setting():
    assert FeatureSLAMConfig.from_dict({"relocation": {"submap": False}}).relocation.submap is False
    with pytest.raises(ValueError, match="relocation.submap"):
        FeatureSLAMConfig.from_dict({"relocation": {"submap": "yes"}})
