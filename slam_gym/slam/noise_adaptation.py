"""The scale of the sensor noise, learnt from the filter's own pairings: covariance matching
(Mehra, "Approaches to adaptive filtering", IEEE Trans. Automatic Control 17, 1972) on the
median normalised innovation.

For a consistent filter, a paired observation's individual Mahalanobis distance
d2 = nu^T S^-1 nu (2 dof) is chi-square with 2 degrees of freedom, S = H P H^T + lambda R. The
filter only sees the pairings inside its gate d2 <= g (confidence c), so the distances it can
learn from are truncated. If the true innovation covariance is k times the filter's, d2 / k is
chi-square(2), and the median of the truncated distances is

    m(k) = -2 k ln(1 - F(g / k) / 2),   F(x) = 1 - exp(-x / 2),

which grows with k (``truncated_median``). Every ``window`` pairings of trusted scans whose
innovation covariance holds enough sensor noise (det(lambda R) / det(S) >= ``min_noise_share``),
the filter solves m(k) = the observed median for k (with ``relative_share``, the window holds
every pairing, and those whose share is under min(``min_noise_share``, ``relative_share`` x the
window's median share) are left out). When two estimates in a row are at least
``trigger`` (or at most 1 / ``trigger`` while lambda > 1), with k' their geometric mean and s
the median noise share, lambda R is off by about r = 1 + (k' - 1) / s if A = H P H^T is right,
and lambda <- clip(lambda sqrt(r), 1, max_scale): half that step in log, since A grows with R
in turn and a full step overshoots. lambda never falls below 1, so the filter never becomes
more confident than the noise it is given. The median is robust to the few wrong pairings a
scan may hold.
"""

from __future__ import annotations

import math

import numpy as np

from .association import chi2_threshold
from .config import NoiseAdaptationConfig


def truncated_median(k: float, gate: float) -> float:
    """The median of d2 = k * chi-square(2) conditioned on d2 <= ``gate``."""
    inside = 1.0 - math.exp(-gate / (2.0 * k))
    return -2.0 * k * math.log(1.0 - 0.5 * inside)


def innovation_scale(median: float, gate: float, low: float = 1e-3, high: float = 1e3) -> float:
    """The k whose ``truncated_median(k, gate)`` is ``median`` (bisection on log k; clipped to
    [low, high])."""
    if median >= 0.5 * gate:  # the truncated median never reaches half the gate: k beyond any bound
        return high
    lo, hi = math.log(low), math.log(high)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if truncated_median(math.exp(mid), gate) < median:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


def _median(values: np.ndarray) -> float:
    """``np.median`` of a fresh 1-d array of finite values (the same value; sorted in place)."""
    values.sort()
    h = len(values) // 2
    return float(values[h]) if len(values) % 2 else float((values[h - 1] + values[h]) / 2.0)


class SensorNoiseScale:
    """The factor lambda (variance) by which the filter scales the sensor noise it is given.

    Parameters
    ----------
    config : ``NoiseAdaptationConfig`` (``window`` None: lambda stays 1).
    gate_confidence : the confidence of the individual gate the pairings passed.
    """

    def __init__(self, config: NoiseAdaptationConfig, gate_confidence: float):
        self.config = config
        self.gate = float(chi2_threshold(gate_confidence, 2))
        self.scale = 1.0
        self._d2: list[np.ndarray] = []
        self._shares: list[np.ndarray] = []
        self._n = 0
        self._last: tuple[int, float] | None = None  # (direction, k) of the last estimate beyond the trigger

    def scaled(self, R: np.ndarray) -> np.ndarray:
        """``R`` ((2, 2) or (m, 2, 2)) times lambda."""
        return R if self.scale == 1.0 else R * self.scale

    def observe(self, d2, noise_share) -> None:
        """Learn from the individual distances ``d2`` (k,) of a trusted scan's pairings, each
        computed with the scaled noise, and the sensor noise's shares det(lambda R) / det(S) of
        their innovation covariances (``NoiseAdaptationConfig.min_noise_share``,
        ``relative_share``)."""
        if self.config.window is None or d2 is None or len(d2) == 0:
            return
        noise_share = np.asarray(noise_share, dtype=float)
        relative = self.config.relative_share is not None
        # With a relative cutoff every pairing is kept: the window's own shares set the cutoff.
        counted = np.ones(len(noise_share), bool) if relative else noise_share >= self.config.min_noise_share
        self._d2.append(np.asarray(d2, dtype=float)[counted])
        self._shares.append(noise_share[counted])
        self._n += int(counted.sum())
        if self._n < self.config.window:
            return
        d2_all, shares = np.concatenate(self._d2), np.concatenate(self._shares)
        self._d2, self._shares, self._n = [], [], 0
        if relative:
            cutoff = min(self.config.min_noise_share, self.config.relative_share * _median(shares.copy()))
            kept = shares >= cutoff  # at least the half above the median
            d2_all, shares = d2_all[kept], shares[kept]
        median = _median(d2_all)
        share = _median(shares)
        c = self.config
        side, k = self._side(median)
        if side and self._last is not None and side == self._last[0]:
            # Two estimates in a row agree (a few pairings of one wall contact do not move it).
            # S = A + lambda R grew by k; with A right, lambda R grew by 1 + (k - 1) / share.
            # Half that step (in log): A grows with R in turn, and a full step overshoots.
            k_s = math.sqrt(k * self._last[1])
            step = math.sqrt(max(1.0 + (k_s - 1.0) / max(share, 1e-3), 1e-6))
            self.scale = float(np.clip(self.scale * step, 1.0, c.max_scale))
            self._last = None
        else:
            self._last = (side, k) if side else None

    def _side(self, median: float) -> tuple[int, float]:
        """(1 if the window's k = ``innovation_scale(median)`` is at least the trigger, -1 if at
        most 1 / trigger while lambda > 1, else 0; k, or 1.0 where the side is 0)."""
        c = self.config
        # m(k) grows with k, so k can reach the trigger only if the median about reaches
        # m(trigger) (or k fall to 1 / trigger only if it is about m(1 / trigger) or less): most
        # estimates are settled without solving for k (a bisection of 60 steps).
        slack = 1e-9 * self.gate
        up = median >= truncated_median(c.trigger, self.gate) - slack
        down = self.scale > 1.0 and median <= truncated_median(1.0 / c.trigger, self.gate) + slack
        if not (up or down):
            return 0, 1.0
        k = innovation_scale(median, self.gate)
        side = 1 if up and k >= c.trigger else -1 if (down and k <= 1.0 / c.trigger) else 0
        return side, k if side else 1.0
