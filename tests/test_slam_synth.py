"""A small pure-numpy synthetic world for the feature-CML tests (no Gymnasium, no pymunk).

Point features with bars scattered around a circular loop, a robot driving the loop with noisy
odometry of known covariance, and a range/bearing/bar sensor with detection probability < 1 and
uniform clutter. It follows the simulator's conventions exactly (see slam_gym/slam). The tests at the
bottom check the world itself, so the other tests rest on a checked generator.
"""

from __future__ import annotations

import numpy as np

from slam_gym import se2
from slam_gym.angles import wrap_angle, wrap_half
from slam_gym.slam import SensorModel


class SynthWorld:
    def __init__(self, rng, n_features=60, radius=4.0, spread=2.5, max_range=3.0, pd=0.9, clutter_rate=0.3,
                 sigma_r=0.03, sigma_b=0.02, sigma_bar_angle=0.05, sigma_bar_length=0.02, speed=0.1,
                 odo_frac=(0.05, 0.02, 0.05), odo_floor=(0.002, 0.002, 0.003), corner_fraction=0.3,
                 features=None, min_separation=0.25):
        self.rng = rng
        self.radius, self.max_range, self.pd, self.clutter_rate = radius, max_range, pd, clutter_rate
        self.R = np.diag([sigma_r**2, sigma_b**2])
        self.sigma_bar_angle, self.sigma_bar_length = sigma_bar_angle, sigma_bar_length
        self.speed = speed
        self.odo_frac, self.odo_floor = np.array(odo_frac), np.array(odo_floor)
        if features is None:
            # Features closer than a few sensor sigmas are one feature to any sensor; keep them apart
            # so that ground-truth association errors mean association errors.
            pts = []
            while len(pts) < n_features:
                ang = rng.uniform(-np.pi, np.pi)
                rad = radius + rng.uniform(-spread, spread)
                p = np.array([rad * np.cos(ang), rad * np.sin(ang)])
                if all(np.hypot(*(p - q)) >= min_separation for q in pts):
                    pts.append(p)
            features = np.array(pts)
        self.features = np.asarray(features, float)
        n = len(self.features)
        corner = rng.random(n) < corner_fraction
        self.bar_length = np.where(corner, 0.0, rng.uniform(0.1, 0.6, n))
        self.bar_angle = wrap_half(rng.uniform(-np.pi, np.pi, n))
        self.ids = np.arange(n)

    def sensor_model(self) -> SensorModel:
        """The filter's model of this world's sensor (bar noise, range and clutter)."""
        return SensorModel(sigma_bar_angle=self.sigma_bar_angle, sigma_bar_length=self.sigma_bar_length,
                           max_range=self.max_range, clutter_rate=self.clutter_rate)

    def start_pose(self):
        return np.array([self.radius, 0.0, np.pi / 2])

    def loop_increment(self):
        """True increment of one step along the counter-clockwise circle."""
        return np.array([self.speed, 0.0, self.speed / self.radius])

    def odometry(self, u_true):
        sd = self.odo_frac * np.abs(np.array([u_true[0], u_true[0], u_true[2]])) + self.odo_floor
        Q = np.diag(sd**2)
        u = u_true + self.rng.multivariate_normal(np.zeros(3), Q)
        return u, Q

    def move(self, pose, u_true):
        pose = se2.compose(pose, u_true)
        pose[2] = wrap_angle(pose[2])
        return pose

    def scan(self, pose, pd=None, clutter_rate=None):
        pd = self.pd if pd is None else pd
        lam = self.clutter_rate if clutter_rate is None else clutter_rate
        d = self.features - pose[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        vis = (r <= self.max_range) & (r > 0.05) & (self.rng.random(len(r)) < pd)
        idx = np.flatnonzero(vis)
        k = len(idx)
        z = np.stack([r[idx], wrap_angle(np.arctan2(d[idx, 1], d[idx, 0]) - pose[2])], axis=1)
        z = z + self.rng.multivariate_normal(np.zeros(2), self.R, size=k).reshape(k, 2)
        z[:, 1] = wrap_angle(z[:, 1])
        a = np.stack([wrap_half(self.bar_angle[idx] - pose[2] + self.rng.normal(0, self.sigma_bar_angle, k)),
                      np.maximum(0.0, self.bar_length[idx] + self.rng.normal(0, self.sigma_bar_length, k))], axis=1)
        ids = self.ids[idx]
        nc = self.rng.poisson(lam)
        if nc:
            zc = np.stack([self.rng.uniform(0.2, self.max_range, nc), self.rng.uniform(-np.pi, np.pi, nc)], axis=1)
            ac = np.stack([self.rng.uniform(-np.pi / 2, np.pi / 2, nc), self.rng.uniform(0.0, 0.6, nc)], axis=1)
            z = np.vstack([z, zc])
            a = np.vstack([a, ac])
            ids = np.concatenate([ids, -np.ones(nc, dtype=int)])
        perm = self.rng.permutation(len(z))
        return z[perm], a[perm], ids[perm]


def run_loop(world, slam, steps, kidnap_at=(), kidnap_to=None, callback=None):
    """Drive the loop, step the SLAM; returns the list of (true pose, report, known ids)."""
    pose = world.start_pose()
    slam.reset(pose)
    out = []
    kidnap_at = set(kidnap_at)
    for t in range(1, steps + 1):
        u_true = world.loop_increment()
        u, Q = world.odometry(u_true)
        pose = world.move(pose, u_true)
        if t in kidnap_at:
            pose = kidnap_to(t, pose)
        z, a, ids = world.scan(pose)
        rep = slam.step(u, Q, z, a, world.R, known_ids=ids)
        out.append((pose.copy(), rep, ids))
        if callback is not None:
            callback(t, pose, rep, ids)
    return out


def pose_error(true, est):
    e = np.asarray(est, float) - np.asarray(true, float)
    e[2] = wrap_angle(e[2])
    return e


# ------------------------------------------------------------------ checks of the world itself
def synthetic_map(rng, n=140, extent=15.0):
    """A random map of n point features with bars in a square of side 2 * extent: means, a 2 cm
    diagonal covariance, bar angles and lengths (a third of them corners)."""
    means = rng.uniform(-extent, extent, (n, 2))
    P = np.kron(np.eye(n), np.diag([0.02**2, 0.02**2]))
    corner = rng.random(n) < 0.3
    length = np.where(corner, 0.0, rng.uniform(0.1, 0.6, n))
    angle = wrap_half(rng.uniform(-np.pi, np.pi, n))
    return means, P, angle, length


def scan_map(rng, pose, means, angle, length, R, bars, max_range=4.0, n_clutter=2):
    """A scan of a map from ``pose``: every feature within ``max_range`` (no occlusion) with noise
    ``R`` and bar noise ``bars``, plus ``n_clutter`` spurious rows. Returns (z, attrs, truth) with
    truth the map index of each row, -1 for clutter."""
    d = means - pose[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    idx = np.flatnonzero(r < max_range)
    z = np.stack([r[idx], wrap_angle(np.arctan2(d[idx, 1], d[idx, 0]) - pose[2])], axis=1)
    z += rng.multivariate_normal(np.zeros(2), R, len(idx))
    a = np.stack([wrap_half(angle[idx] - pose[2] + rng.normal(0, bars[0], len(idx))),
                  np.maximum(0, length[idx] + rng.normal(0, bars[1], len(idx)))], axis=1)
    zc = np.stack([rng.uniform(0.2, max_range, n_clutter), rng.uniform(-np.pi, np.pi, n_clutter)], axis=1)
    ac = np.stack([rng.uniform(-1.5, 1.5, n_clutter), rng.uniform(0, 0.6, n_clutter)], axis=1)
    truth = np.concatenate([idx, -np.ones(n_clutter, int)])
    return np.vstack([z, zc]), np.vstack([a, ac]), truth


def test_scan_reprojects_to_true_features():
    rng = np.random.default_rng(0)
    w = SynthWorld(rng, sigma_r=1e-9, sigma_b=1e-9, sigma_bar_angle=1e-9, sigma_bar_length=1e-9, clutter_rate=0.0, pd=1.0)
    pose = np.array([1.0, -2.0, 2.5])
    z, a, ids = w.scan(pose)
    assert len(z) > 3 and np.all(ids >= 0)
    p = pose[:2] + z[:, :1] * np.stack([np.cos(pose[2] + z[:, 1]), np.sin(pose[2] + z[:, 1])], axis=1)
    np.testing.assert_allclose(p, w.features[ids], atol=1e-6)
    np.testing.assert_allclose(wrap_half(a[:, 0] + pose[2] - w.bar_angle[ids] + 1e-7), 0.0, atol=1e-5)
    assert np.all(z[:, 1] > -np.pi) and np.all(z[:, 1] <= np.pi)
    assert np.all(a[:, 0] >= -np.pi / 2) and np.all(a[:, 0] < np.pi / 2)


def test_features_are_separated():
    w = SynthWorld(np.random.default_rng(2), n_features=80)
    d = np.linalg.norm(w.features[:, None] - w.features[None], axis=-1) + np.eye(80) * 9
    assert d.min() >= 0.25


def test_loop_closes():
    w = SynthWorld(np.random.default_rng(1))
    pose = w.start_pose()
    n = int(round(2 * np.pi * w.radius / w.speed))
    for _ in range(n):
        pose = w.move(pose, w.loop_increment())
    assert np.hypot(*(pose[:2] - w.start_pose()[:2])) < 0.1
