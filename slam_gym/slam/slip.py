"""Wheel slip: motion noise that grows when the map keeps taking back the encoders' travel.

The encoder model (``slam_gym.odometry``) covers the encoders' own noise, not a wheel that turns
while the body does not move: a Scout pushing a wall counts the full commanded travel. The filter
would trust it, be pulled back a little by every scan (its gain on a small odometry covariance is
small), fall behind by more each step and, once the gap passes the individual gate, stop pairing and
drive itself off its map. Neither paper models slip; this is the standard remedy of an innovation-
driven process noise (adaptive Kalman filtering, Mehra 1972), on the one quantity slip changes.

After each update that paired observations, the share of this step's odometric travel that the
update took back along the direction of travel is

    r_t = -((x_post - x_pred) . w) / |w|^2,   w = x_pred - x_prior   (positions, world frame),

and its running mean r (exponential, weight ``smoothing`` on the newest step) is kept. Driving
freely, r_t is noise around zero; slipping, the update's correction settles at the slipped
distance whatever the gain, so r_t tends to the slipped share. The next prediction adds
(gain * max(r, 0) * d)^2 along the travel and a quarter of it across (sliding along a wall moves the
body sideways too) to the increment covariance, d being the step's travel. A kidnap does not feed
it: a suspicious scan is held back and makes no update. Steps shorter than ``min_travel`` are not
counted (their r_t is all noise).
"""

from __future__ import annotations

import math

import numpy as np


class SlipMonitor:
    def __init__(self, gain: float, smoothing: float, min_travel: float):
        self.gain = float(gain)
        self.smoothing = float(smoothing)
        self.min_travel = float(min_travel)
        self.share = 0.0

    def reset(self) -> None:
        self.share = 0.0

    def inflate(self, u, Q) -> np.ndarray:
        """The increment covariance ``Q`` (3x3, previous robot frame) of increment ``u`` with the
        expected slip added."""
        dx, dy = float(u[0]), float(u[1])
        d = math.hypot(dx, dy)
        if self.share <= 0.0 or d < self.min_travel:
            return Q
        var = (self.gain * self.share * d) ** 2
        ax, ay = dx / d, dy / d
        Q = np.array(Q, dtype=float)
        Q[:2, :2] += var * np.array([[ax * ax, ax * ay], [ax * ay, ay * ay]])
        Q[:2, :2] += 0.25 * var * np.array([[ay * ay, -ax * ay], [-ax * ay, ax * ax]])
        return Q

    def observe(self, prior, predicted, updated) -> None:
        """Pose before the prediction, after it and after the update (only x, y are used)."""
        wx, wy = predicted[0] - prior[0], predicted[1] - prior[1]
        d2 = wx * wx + wy * wy
        if d2 < self.min_travel**2:
            return
        r = -((updated[0] - predicted[0]) * wx + (updated[1] - predicted[1]) * wy) / d2
        self.share += self.smoothing * (float(r) - self.share)
