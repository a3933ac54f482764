"""Wheel slip: motion noise that grows when the map keeps taking back the encoders' travel.

The encoder model (``slam_gym.odometry``) covers the encoders' own noise, not a wheel that turns
while the body does not move: a Scout pushing a wall counts the full commanded travel. The filter
would trust it, be pulled back a little by every scan (its gain on a small odometry covariance is
small), fall behind by more each step and, once the gap passes the individual gate, stop pairing and
drive itself off its map. Neither paper models slip; this is the standard remedy of an innovation-
driven process noise (adaptive Kalman filtering, Mehra 1972), on the one quantity slip changes.

After each update that paired at least two observations, with w = x_pred - x_prior this step's
odometric travel (length d, direction u) and delta the pose offset the scan alone implies (the
weighted least-squares pose error behind the innovations, ``PreparedUpdate.pose_offset_along``; positions,
world frame) with variance s^2 along u, each step is one observation y = -delta . u = r d + noise(s)
of the share r of the travel that did not happen. r is their weighted least-squares fit with
exponentially fading weights (``smoothing`` on the newest step),

    r = sum_k a_k d_k y_k / s_k^2  /  sum_k a_k d_k^2 / s_k^2,

and its standard error follows from the same sums. (That error treats the steps as independent;
successive offsets share features and the filter's lag, so it is optimistic, one more reason for
the dead zone below. The variance s^2 is the offset's marginal one, which includes the prior pose
uncertainty.) The scan's offset, not the update's correction,
is used: the correction is the offset times a gain that is small exactly when the odometry is
trusted too much, so it would see a slip only once the filter had fallen far behind. Steps shorter
than ``min_travel`` are not counted.

Driving freely r is noise around zero, large when few features are paired; slipping, r is at
least the slipped share (more while the filter still lags behind). The excess of r over
``dead_zone`` plus two standard errors (so that a noisy share from a thin map does not count) is
the slip the next prediction expects: (gain * excess * d)^2 along the travel and a quarter of it
across (sliding along a wall moves the body sideways too) are added to the increment covariance.
A kidnap does not feed it: a suspicious scan is held back and makes no update.

The monitor sees slip only after the scans have taken some travel back. A Scout knows sooner when
its bumper is pressed: ``bumped_covariance`` then treats the step's travel as largely unknown, since
a wall takes the component into it and slides the body along it. The heading has its own share
(``SlipConfig.bump_turn_share``): a robot that turns flush with walls, or stops its turn in a
corner, loses much of a turn in contact; the simulated Scout keeps it (its solver backs the body
off instead), and a heading noise wider than the real one widens every gate for nothing, except
when the body is wedged between walls and the solver drops the turn: the bumper shows that
(``turn_blocked``), and the prediction then takes the turn as zero.
"""

from __future__ import annotations

import math

import numpy as np

from .config import SlipConfig


def _add_travel_noise(Q, ax: float, ay: float, var_along: float, var_across: float) -> np.ndarray:
    """A copy of the increment covariance ``Q`` with variances added along the unit direction
    (ax, ay) and across it (previous robot frame)."""
    Q = np.array(Q, dtype=float)
    Q[:2, :2] += var_along * np.array([[ax * ax, ax * ay], [ax * ay, ay * ay]])
    Q[:2, :2] += var_across * np.array([[ay * ay, -ax * ay], [-ax * ay, ax * ax]])
    return Q


def _heading_share(share: float, turn_share: float | None) -> float:
    """The share of a contact step's turn taken as heading SD: ``turn_share``, or ``share`` if None."""
    return share if turn_share is None else turn_share


def bumped_covariance(u, Q, share: float, lever: float, turn_share: float | None = None) -> np.ndarray:
    """The increment covariance ``Q`` of increment ``u`` = [dx, dy, dtheta] for a step with the bumper
    pressed: translation SD ``share * (d + lever * |dtheta|)`` in every direction (the wall's normal
    is unknown; a turn against it pushes the body off by up to the footprint's radius ``lever``
    times the angle) and heading SD ``turn_share * |dtheta|`` (``share`` if None)."""
    dx, dy, dtheta = float(u[0]), float(u[1]), float(u[2])
    turn = abs(dtheta)
    var = (share * (math.hypot(dx, dy) + lever * turn)) ** 2
    Q = np.array(Q, dtype=float)
    Q[:2, :2] += var * np.eye(2)
    Q[2, 2] += (_heading_share(share, turn_share) * turn) ** 2
    return Q


def _misalignment(normals: np.ndarray) -> float:
    """Largest angle (rad) between a contact normal and the nearest face normal of a box body
    (its faces look along 0, 90, 180 and 270 degrees in the robot frame)."""
    angles = np.arctan2(normals[:, 1], normals[:, 0])
    return float(np.max(np.abs(angles - 0.5 * np.pi * np.round(angles / (0.5 * np.pi)))))


_SAME_DIRECTION = 0.995  # cosine above which two contact directions are one (5.7 degrees)
_ON_A_FACE = 0.05  # rad: a contact direction this near a face normal may be the body's own face


def turn_blocked(start_normals, end_normals, turn: float) -> bool:
    """Whether the walls held a step's ``turn`` (rad): the body starts wedged (two or more distinct
    contact directions), every direction at the step's end is one of the start's unrotated, where
    the turn would have rotated a wall's normal by -turn in the robot frame, and at least one of
    those end directions is a wall's own normal, not along a face of the box body (a wall's corner
    pressing a face gives the face's normal, which turns with the body whatever the body does)."""
    if len(end_normals) == 0 or math.cos(turn) > _SAME_DIRECTION:
        return False
    start = np.asarray(start_normals, dtype=float).reshape(-1, 2)
    distinct = [start[0]] if len(start) else []
    for n in start[1:]:
        if all(float(n @ m) <= _SAME_DIRECTION for m in distinct):
            distinct.append(n)
    if len(distinct) < 2:
        return False
    end = np.asarray(end_normals, dtype=float).reshape(-1, 2)
    if np.any((end @ start.T).max(axis=1) <= _SAME_DIRECTION):
        return False
    return _misalignment(end) > _ON_A_FACE


def contact_increment(u, Q, start_normals, end_normals, share: float, lever: float,
                      turn_share: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The increment ``u`` = [dx, dy, dtheta] (previous robot frame) and covariance ``Q`` of a step
    in contact with walls, given the bumper's reading at the step's start and at its end: unit
    normals (k, 2) in the robot frame at those times, pointing into the walls.

    The encoders count the commanded travel; the walls stop its part into them and the body slides
    along them, as the simulated Scout does (``slam_gym.robot``). So the mean travel loses its
    component into each wall touched at the start; into a wall first touched during the step it
    loses half of it (the contact came somewhere in the step: uniform, variance p^2 / 12 along
    that normal). The body also turns until its face lies flush with the wall, by at most the
    angle between the contact normal and the nearest face normal; that, the travel taken away and
    a turn against the wall (the footprint's radius ``lever`` times the turn) make the step's motion
    uncertain: translation SD ``share * (removed + lever * (|dtheta| + misalignment))`` in every
    direction and heading SD ``turn_share * (|dtheta| + misalignment)`` (``share`` if None).
    A body wedged between walls may not turn at all (the simulated Scout's solver then drops the
    turn): when the bumper shows the walls' directions unrotated over a turning step
    (``turn_blocked``), the mean turn is zero and only the misalignment adds heading noise.
    """
    u = np.array(u, dtype=float)
    if turn_blocked(start_normals, end_normals, float(u[2])):
        u[2] = 0.0
    t = u[:2].copy()
    removed = 0.0
    for n in start_normals:
        p = float(t @ n)
        if p > 0.0:
            t -= p * n
            removed += p
    if any(float(t @ n) > 1e-12 for n in start_normals):
        # Walls meeting at an acute corner: sliding along one drives into the other, so the body
        # is wedged and goes nowhere.
        removed += float(np.hypot(t[0], t[1]))
        t[:] = 0.0
    c, s = math.cos(u[2]), math.sin(u[2])
    new_var = []
    for n_end in end_normals:
        n = np.array([c * n_end[0] - s * n_end[1], s * n_end[0] + c * n_end[1]])  # into the start frame
        if any(float(n @ m) > 0.99 for m in start_normals):
            continue
        p = float(t @ n)
        if p > 0.0:
            t -= 0.5 * p * n
            removed += 0.5 * p
            new_var.append((n, p * p / 12.0))
    normals = [np.asarray(v) for v in (start_normals, end_normals) if len(v)]
    tilt = _misalignment(np.vstack(normals)) if normals else 0.0
    turn = abs(float(u[2])) + tilt
    Q = np.array(Q, dtype=float)
    Q[:2, :2] += (share * (removed + lever * turn)) ** 2 * np.eye(2)
    for n, var in new_var:
        Q[:2, :2] += var * np.outer(n, n)
    Q[2, 2] += (_heading_share(share, turn_share) * turn) ** 2
    u[:2] = t
    return u, Q


class SlipMonitor:
    """The running share of the odometric travel that the scans take back, and the motion noise
    it implies (module docstring); settings in ``SlipConfig`` (``gain`` must not be None)."""

    def __init__(self, config: SlipConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._dy = 0.0  # sum a_k d_k y_k / s_k^2
        self._dd = 0.0  # sum a_k d_k^2 / s_k^2
        self._dd2 = 0.0  # sum a_k^2 d_k^2 / s_k^2 (for the standard error)

    @property
    def share(self) -> float:
        """The fitted share r of the travel the scans say did not happen (0 before any evidence)."""
        return self._dy / self._dd if self._dd > 0.0 else 0.0

    @property
    def share_se(self) -> float:
        """Standard error of ``share`` (inf before any evidence)."""
        return math.sqrt(self._dd2) / self._dd if self._dd > 0.0 else math.inf

    def excess(self) -> float:
        """How far the share exceeds the dead zone plus two standard errors (0 if not)."""
        return max(0.0, self.share - self.config.dead_zone - 2.0 * self.share_se)

    def inflate(self, u, Q) -> np.ndarray:
        """The increment covariance ``Q`` (3x3, previous robot frame) of increment ``u`` with the
        expected slip added."""
        dx, dy = float(u[0]), float(u[1])
        d = math.hypot(dx, dy)
        excess = self.excess()
        if excess <= 0.0 or d < self.config.min_travel:
            return Q
        var = (self.config.gain * excess * d) ** 2
        return _add_travel_noise(Q, dx / d, dy / d, var, 0.25 * var)

    def observe(self, travel: float, offset_along: float, offset_var: float) -> None:
        """One step: its odometric ``travel`` d (m), and the pose offset the scan implies along the
        travel's direction with its variance s^2 (``PreparedUpdate.pose_offset_along``)."""
        d = float(travel)
        finite = math.isfinite(offset_var) and math.isfinite(offset_along)
        if d < self.config.min_travel or not (finite and offset_var > 0.0):
            return  # a non-finite value would poison the running sums for good
        y = -float(offset_along)
        a = self.config.smoothing
        self._dy = (1.0 - a) * self._dy + a * d * y / offset_var
        self._dd = (1.0 - a) * self._dd + a * d * d / offset_var
        self._dd2 = (1.0 - a) ** 2 * self._dd2 + a * a * d * d / offset_var
