"""Kidnap detection from the filter's own evidence (Kahn & Mazor 2002, section III-C: the robot must
notice that it was moved before it can relocate).

A kidnap shows as scans that re-find improbably few of the features the map says are in view; the
environment's ground truth (``info["kidnapped"]``) is never used.

A narrow or sparse sensor gives scans too thin to judge one at a time (one or two observations,
one or two features expected). Their evidence accumulates instead, as a CUSUM test (Page,
"Continuous inspection schemes", Biometrika 41, 1954) of the log-likelihood ratio between a lost
robot's hit rate (``KidnapConfig.lost_rate``: chance pairings) and the learned re-detection rate:
per thin scan with e features followed (paired in the previous scan and still in view, or
expected as above) and h of them re-found,
    llr = h log(q / p) + (e - h) log((1 - q) / (1 - p)),   S <- max(0, S + llr),
and the scan is suspicious while S >= ``evidence_threshold``. A scan judged on its own and found
localised resets S. Features born while S > 0 do not count (``born_before``): mapped from a pose
that may already be wrong, they would vouch for it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import binom

from .config import KidnapConfig

# The re-detection rate starts from a weak prior (0.8, worth ten expected features) and forgets
# old scans with this factor per trusted scan (an effective window of about 50 scans).
PRIOR_RATE = 0.8
PRIOR_WEIGHT = 10.0
RATE_MEMORY = 0.98


class KidnapDetector:
    """Decides from the filter's own evidence that the robot is lost.

    Evidence per scan: ``n_expected`` confirmed features, seen in the last few scans, that the map says
    are in view from the estimated pose; ``n_hit`` of them re-found by association; ``n_paired`` pairings
    in the scan overall; ``n_obs`` observations. The detector learns the usual re-detection rate
    p (detection probability, occlusions, gating losses) from scans it trusts. A scan is *suspicious*
    when the sensor reported enough observations, enough features were expected, the hits are
    improbably few under Binomial(n_expected, p) (tail probability < ``alpha``) and the scan's pairings
    overall are at most ``max_hit_ratio * n_expected`` (any jointly compatible set is evidence of
    being localised). The robot is declared lost after ``consecutive`` suspicious scans in a row (the
    caller holds map updates meanwhile). Scans with too few observations or expected features
    accumulate their evidence (module docstring). Thresholds: ``KidnapConfig``.

    Attributes: ``count`` (suspicious scans in a row), ``evidence`` (the CUSUM statistic S) and
    ``born_before`` (the step since which S has been positive: only features older than it count
    as expected while S > 0; None while S = 0).
    """

    def __init__(self, config: KidnapConfig):
        self.config = config
        self._hits = PRIOR_RATE * PRIOR_WEIGHT
        self._exp = PRIOR_WEIGHT
        self.count = 0
        self.evidence = 0.0
        self.born_before = None
        self._pending = 0.0  # S after the scan last judged, committed by ``update``

    @property
    def rate(self) -> float:
        return float(np.clip(self._hits / self._exp, 0.2, 0.99))

    def thin(self, n_obs: int, n_expected: int) -> bool:
        """Whether a scan of ``n_obs`` observations with ``n_expected`` features expected in view
        is too thin to be judged alone (``KidnapConfig.min_observations``, ``min_expected``): its
        evidence accumulates instead."""
        return n_obs < self.config.min_observations or n_expected < self.config.min_expected

    def suspicious(self, n_obs: int, n_expected: int, n_hit: int, n_paired: int | None = None,
                   followed: tuple[int, int] | None = None) -> bool:
        """Whether this scan is evidence of a kidnap (a scan with enough observations and expected
        features on its own; a thinner one by the accumulated evidence). ``followed``: (features
        the thin-scan test expects, how many of them were re-found), default (n_expected, n_hit).
        Pure until ``update`` commits the accumulated evidence of the scan judged last."""
        c = self.config
        n_paired = n_hit if n_paired is None else n_paired
        if not self.thin(n_obs, n_expected):
            if n_paired > c.max_hit_ratio * n_expected:
                verdict = False
            else:
                verdict = float(binom.cdf(n_hit, n_expected, self.rate)) < c.alpha
            self._pending = self.evidence if verdict else 0.0
            return verdict
        if c.evidence_threshold is None:
            self._pending = 0.0
            return False
        e, h = (n_expected, n_hit) if followed is None else followed
        p, q = self.rate, c.lost_rate  # q < 0.2 <= p (``KidnapConfig``)
        llr = h * math.log(q / p) + (e - h) * math.log((1.0 - q) / (1.0 - p))
        self._pending = max(0.0, self.evidence + llr)
        return self._pending >= c.evidence_threshold

    def learn(self, n_expected: int, n_hit: int) -> None:
        """Update the re-detection rate from a scan that was trusted (used for the map update)."""
        if n_expected > 0:
            self._hits = RATE_MEMORY * self._hits + n_hit
            self._exp = RATE_MEMORY * self._exp + n_expected

    def update(self, suspicious: bool, step: int = 0) -> bool:
        """Count this scan's verdict and commit its evidence (``step``: the current step, from
        which features born now on do not count while evidence builds up). Returns whether the
        robot is now lost."""
        if self._pending > 0.0 and self.evidence == 0.0:
            self.born_before = step
        elif self._pending == 0.0:
            self.born_before = None
        self.evidence = self._pending
        self.count = self.count + 1 if suspicious else 0
        return self.count >= self.config.consecutive

    def reset(self) -> None:
        self.count = 0
        self.evidence = self._pending = 0.0
        self.born_before = None
