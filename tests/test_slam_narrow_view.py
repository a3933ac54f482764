"""A narrow, cluttered view: what the previous scan says of a detection (``slam.persistence``), and
the second look at a thin scan that lost the features it followed."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig, SensorModel
from slam_gym.slam.association import chance_fits, chi2_threshold
from slam_gym.slam.bars import BarMap
from slam_gym.slam.config import GateConfig
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.slam.persistence import log_clutter_shares, persistent_gates
from slam_gym.slam.scan_association import associate_scan

R_SIM = np.diag([0.02**2, np.radians(1.0) ** 2])  # the simulated feature sensor's noise
FOV = math.radians(68)
GATE = float(chi2_threshold(0.99, 2))


def test_a_detection_where_the_odometry_puts_the_last_one_is_persistent():
    """The previous scan saw a point at 2 m, 0.3 rad; the robot then turned 0.1 rad left. The same
    point now reads 2 m, 0.2 rad: persistent, within the gate of area pi gamma sqrt(det S). A
    detection a metre off is not, nor is any with no previous scan."""
    u, Q = np.array([0.0, 0.0, 0.1]), np.diag([1e-6, 1e-6, 0.02**2])
    z_prev = np.array([[2.0, 0.3]])
    z = np.array([[2.0, 0.2], [1.0, 0.2]])
    persistent, log_area = persistent_gates(u, Q, z_prev, R_SIM, z, R_SIM, GATE, np.arange(2))
    assert persistent.tolist() == [True, False] and log_area[1] == -math.inf
    # S: the previous reading's noise, the turn's (bearing only) and this reading's
    S = 2 * R_SIM + np.diag([0.0, 0.02**2])
    assert log_area[0] == pytest.approx(math.log(math.pi * GATE * math.sqrt(np.linalg.det(S))), rel=1e-3)
    none, _ = persistent_gates(u, Q, np.zeros((0, 2)), R_SIM, z, R_SIM, GATE, np.arange(2))
    assert not none.any()
    # the share of a pairing: that gate's area over the pairing's, at most 1; odds for the other
    shares = log_clutter_shares(u, Q, z_prev, R_SIM, z, R_SIM, GATE, 10.0, np.arange(2), [log_area[0] + 2.0, 0.0])
    assert shares == pytest.approx([-2.0, math.log(10.0)])
    assert log_clutter_shares(u, Q, z_prev, R_SIM, z, R_SIM, GATE, 10.0, [0], [log_area[0] - 1.0]) == [0.0]


def test_the_persistence_gate_is_the_spread_of_the_moved_reading():
    """A translating, turning step with a noisy previous reading, each observation with its own
    noise (m, 2, 2): sampled increments and readings, moved into the new frame, fall inside the
    gate at its confidence (the Jacobians of the move are right), and the gate's area is the
    share of uniform detections that land in it."""
    rng = np.random.default_rng(3)
    u, Q = np.array([0.3, 0.05, 0.2]), np.diag([0.03**2, 0.02**2, 0.05**2])
    z_prev = np.array([[1.5, 0.4]])
    R_each = np.stack([np.diag([0.04**2, 0.03**2]), np.diag([0.01**2, 0.01**2])])
    n = 200_000
    us = rng.multivariate_normal(u, Q, n)
    zp = z_prev + rng.multivariate_normal(np.zeros(2), R_each[0], n)
    q = np.stack([zp[:, 0] * np.cos(zp[:, 1]), zp[:, 0] * np.sin(zp[:, 1])], axis=1) - us[:, :2]
    c, s = np.cos(us[:, 2]), np.sin(us[:, 2])
    local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]], axis=1)
    z = np.stack([np.hypot(local[:, 0], local[:, 1]), np.arctan2(local[:, 1], local[:, 0])], axis=1)
    z += rng.multivariate_normal(np.zeros(2), R_each[1], n)  # this scan's reading, its own noise
    R_now = np.broadcast_to(R_each[1], (n, 2, 2))
    persistent, log_area = persistent_gates(u, Q, z_prev, R_each[:1], z, R_now, GATE, np.arange(n))
    assert persistent.mean() == pytest.approx(0.99, abs=0.003)
    # uniform detections over a box around the gate: the share inside is its area over the box's
    box = np.array([[0.8, 1.6], [0.0, 0.8]])
    pts = np.stack([rng.uniform(*box[0], n), rng.uniform(*box[1], n)], axis=1)
    inside, _ = persistent_gates(u, Q, z_prev, R_each[:1], pts, R_now, GATE, np.arange(n))
    area = math.exp(log_area[persistent][0])
    assert inside.mean() * np.prod(box[:, 1] - box[:, 0]) == pytest.approx(area, rel=0.03)


def _one_feature_map(heading_sd: float) -> FeatureEKF:
    """A feature 2 m ahead, mapped from a well-known pose whose heading then became uncertain."""
    ekf = FeatureEKF(np.zeros(3), np.diag([1e-6, 1e-6, 1e-6]))
    ekf.add_features(np.array([[2.0, 0.0]]), R_SIM)
    ekf.predict(np.zeros(3), np.diag([1e-8, 1e-8, heading_sd**2]))
    return ekf


@pytest.mark.parametrize("previous, paired", [
    ("not weighed", True),   # the sensor's density alone: 0.7% chance fits, under the 2% limit
    ("seen there", True),    # the last scan saw it where the odometry puts it
    ("seen elsewhere", False),  # a detection the last scan did not see: ten times likelier clutter
    ("empty", False),
])
def test_a_pairing_in_a_middling_gate_needs_a_detection_seen_one_scan_earlier(previous, paired):
    ekf = _one_feature_map(0.04)
    bars = BarMap()
    bars.add(0.0, 0.0, 0.0, 0.0)
    sensor = SensorModel(fov=FOV, clutter_rate=1.0)
    z = np.array([[2.0, 0.03]])
    S = ekf.predicted_covariance([0]) + R_SIM
    fits = chance_fits(np.linalg.slogdet(S)[1], 1, 1.0 / (3.0 * FOV), 0.95)
    assert 0.002 < fits < 0.02
    z_prev = {"seen there": z, "seen elsewhere": np.array([[1.0, -0.4]]), "empty": np.zeros((0, 2))}.get(previous)
    shares = None if z_prev is None else functools.partial(
        log_clutter_shares, np.zeros(3), np.diag([1e-6, 1e-6, 1e-4]), z_prev, R_SIM, z, R_SIM, GATE, 10.0)
    scan = associate_scan(ekf, bars, z, np.zeros((1, 2)), R_SIM, "jcbb", GateConfig(), sensor, clutter_shares=shares)
    assert scan.assoc[0] == (0 if paired else -1) and scan.refused == (not paired)
    # odds switched off: every observation gets the sensor's density
    off = associate_scan(ekf, bars, z, np.zeros((1, 2)), R_SIM, "jcbb", GateConfig(new_detection_odds=None), sensor,
                         clutter_shares=shares)
    assert off.assoc[0] == 0


def test_gates_new_detection_odds_is_validated():
    with pytest.raises(ValueError, match="gates.new_detection_odds"):
        GateConfig(new_detection_odds=0.5)
    assert GateConfig(new_detection_odds=None).new_detection_odds is None


def _two_landmark_run(recovery_sigma, outlier_at=60, steps=70):
    """Two point landmarks 2 m ahead, 1 m apart, through a 68-degree view, a robot turning on the
    spot; at ``outlier_at`` one turn reading is 0.1 rad (5 SD) off. Each scan holds two
    observations: too thin to be judged for a kidnap."""
    rng = np.random.default_rng(5)
    landmarks = np.array([[2.0, -0.5], [2.0, 0.5]])
    sensor = SensorModel(fov=FOV, clutter_rate=0.0, max_range=3.0)
    config = FeatureSLAMConfig(sensor=sensor, kidnap={"recovery_sigma": recovery_sigma})
    slam = FeatureSLAM(config, np.random.default_rng(6))
    slam.reset(np.zeros(3))
    Q = np.diag([1e-6, 1e-6, 0.02**2])
    heading, reports, errors = 0.0, [], []
    for t in range(1, steps + 1):
        turn = 0.01 * math.sin(t / 5.0)
        heading += turn
        u = np.array([0.0, 0.0, turn + rng.normal(0.0, 0.02)])
        if t == outlier_at:
            u[2] = turn + 0.1
        d = landmarks - 0.0
        z = np.stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0]) - heading], axis=1)
        z += rng.normal(0.0, 1.0, z.shape) * np.sqrt(np.diag(R_SIM))
        reports.append(slam.step(u, Q, z, None, R_SIM))
        errors.append(abs(reports[-1].pose[2] - heading))
    return slam, reports, errors


@pytest.mark.parametrize("second_look", [True, False])
def test_a_turn_reading_five_sd_off_keeps_the_features_of_a_thin_scan(second_look):
    """With the second look (``KidnapConfig.recovery_sigma``) the two landmarks are re-found at once
    and the heading corrected; without it both fall outside their gates, and the heading stays off
    until they pass the gate's test again."""
    slam, reports, errors = _two_landmark_run(4.0 if second_look else None)
    assert np.mean([r.n_paired == 2 for r in reports[1:59]]) > 0.9
    assert slam.n_features == 2  # nothing mapped twice in either run
    if second_look:
        assert reports[59].n_paired == 2 and errors[59] < 0.03
    else:
        assert reports[59].n_paired == 0 and errors[59] > 0.08
    assert not any(r.lost or r.kidnap_suspected for r in reports)
