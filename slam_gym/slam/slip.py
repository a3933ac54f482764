"""Wheel slip: motion noise that grows when the map keeps taking back the encoders' travel.

The encoder model (``slam_gym.odometry``) covers the encoders' own noise, not a wheel that turns
while the body does not move: a Scout pushing a wall counts the full commanded travel. The filter
would trust it, be pulled back a little by every scan (its gain on a small odometry covariance is
small), fall behind by more each step and, once the gap passes the individual gate, stop pairing and
drive itself off its map. Neither paper models slip; this is the standard remedy of an innovation-
driven process noise (adaptive Kalman filtering, Mehra 1972), on the one quantity slip changes.

After each update that paired at least two observations, with w = x_pred - x_prior this step's
odometric travel and delta the pose offset the scan alone implies (the weighted least-squares pose
error behind the innovations, ``PreparedUpdate.pose_offset``; positions, world frame), the share of
the travel that the scans say did not happen is the ratio of running sums

    r = E[-delta . w] / E[|w|^2]     (exponential averages, weight ``smoothing`` on the newest step),

a least-squares fit of delta = -r w that weighs each step by its travel (a short step's ratio is all
noise; steps under ``min_travel`` are not counted). The scan's offset, not the update's correction,
is used: the correction is the offset times a gain that is small exactly when the odometry is
trusted too much, so it would see a slip only once the filter had fallen far behind. Driving
freely, r is noise around zero; slipping, it is at least the slipped share (more while the filter
still lags behind). Above a dead zone (``dead_zone``, above the noise of r on the office tour) the
next prediction adds (gain * (r - dead_zone) * d)^2 along the travel and a quarter of it across
(sliding along a wall moves the body sideways too) to the increment covariance, d being the step's
travel. A kidnap does not feed it: a suspicious scan is held back and makes no update.
"""

from __future__ import annotations

import math

import numpy as np


class SlipMonitor:
    def __init__(self, gain: float, smoothing: float, min_travel: float, dead_zone: float):
        self.gain = float(gain)
        self.smoothing = float(smoothing)
        self.min_travel = float(min_travel)
        self.dead_zone = float(dead_zone)
        self.reset()

    def reset(self) -> None:
        self._taken = 0.0  # running E[-c . w]
        self._travel = 0.0  # running E[|w|^2]

    @property
    def share(self) -> float:
        """The running share r of the travel the updates have taken back (0 before any evidence)."""
        return self._taken / self._travel if self._travel > 0.0 else 0.0

    def inflate(self, u, Q) -> np.ndarray:
        """The increment covariance ``Q`` (3x3, previous robot frame) of increment ``u`` with the
        expected slip added."""
        dx, dy = float(u[0]), float(u[1])
        d = math.hypot(dx, dy)
        excess = self.share - self.dead_zone
        if excess <= 0.0 or d < self.min_travel:
            return Q
        var = (self.gain * excess * d) ** 2
        ax, ay = dx / d, dy / d
        Q = np.array(Q, dtype=float)
        Q[:2, :2] += var * np.array([[ax * ax, ax * ay], [ax * ay, ay * ay]])
        Q[:2, :2] += 0.25 * var * np.array([[ay * ay, -ax * ay], [-ax * ay, ax * ax]])
        return Q

    def observe(self, prior, predicted, offset) -> None:
        """Pose before the prediction and after it, and the pose offset the scan implies
        (``PreparedUpdate.pose_offset``; only x, y are used)."""
        wx, wy = predicted[0] - prior[0], predicted[1] - prior[1]
        d2 = wx * wx + wy * wy
        if d2 < self.min_travel**2:
            return
        taken = -(offset[0] * wx + offset[1] * wy)
        a = self.smoothing
        self._taken += a * (float(taken) - self._taken)
        self._travel += a * (float(d2) - self._travel)
