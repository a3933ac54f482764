"""Per-feature estimates of the bar attributes (Kahn & Mazor 2002, section II: each feature carries
"an angle of orientation and length"; section III-A uses them in the unary test).

Each mapped feature keeps an independent scalar Kalman filter on its world bar angle (undirected,
mod pi, wrapped to [-pi/2, pi/2)) and on its length. The correlation of the world angle with the robot
heading (the sensor measures the angle relative to the heading) is not tracked: the heading variance
is added to the observation noise instead, which is conservative, and keeps the bar filters O(1)
per feature rather than part of the EKF state.
"""

from __future__ import annotations

import numpy as np

from .geometry import wrap_half


class BarMap:
    """Arrays of bar estimates, index-aligned with the EKF features."""

    def __init__(self):
        self.angle = np.zeros(0)
        self.angle_var = np.zeros(0)
        self.length = np.zeros(0)
        self.length_var = np.zeros(0)

    def __len__(self) -> int:
        return len(self.angle)

    def add(self, angle_world, angle_var, length, length_var) -> None:
        self.angle = np.concatenate([self.angle, wrap_half(np.atleast_1d(angle_world))])
        self.angle_var = np.concatenate([self.angle_var, np.broadcast_to(angle_var, np.shape(np.atleast_1d(angle_world)))])
        self.length = np.concatenate([self.length, np.atleast_1d(np.asarray(length, float))])
        self.length_var = np.concatenate(
            [self.length_var, np.broadcast_to(length_var, np.shape(np.atleast_1d(length)))]
        )

    def update(self, idx, angle_world, angle_var, length, length_var) -> None:
        idx = np.asarray(idx, dtype=np.intp)
        if len(idx) == 0:
            return
        # Angle: innovation taken mod pi, so an undirected bar seen "backwards" is the same bar.
        ang, av = self.angle[idx], self.angle_var[idx]
        nu = wrap_half(np.asarray(angle_world, float) - ang)
        k = av / (av + angle_var)
        self.angle[idx] = wrap_half(ang + k * nu)
        self.angle_var[idx] = (1.0 - k) * av
        ln, lv = self.length[idx], self.length_var[idx]
        kl = lv / (lv + length_var)
        self.length[idx] = ln + kl * (np.asarray(length, float) - ln)
        self.length_var[idx] = (1.0 - kl) * lv

    def remove(self, idx) -> None:
        keep = np.ones(len(self), dtype=bool)
        keep[np.asarray(idx, dtype=np.intp)] = False
        self.angle = self.angle[keep]
        self.angle_var = self.angle_var[keep]
        self.length = self.length[keep]
        self.length_var = self.length_var[keep]

    def as_array(self) -> np.ndarray:
        out = np.empty((len(self), 2))
        out[:, 0] = self.angle
        out[:, 1] = self.length
        return out
