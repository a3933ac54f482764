"""Merging duplicate features: one landmark mapped twice (``MergeConfig``).

A landmark re-seen after the pose drifted beyond the new-feature gate of its feature starts a
second feature. Once a loop closes, the two estimates come together, with correlated errors:
the filter's own joint estimate of their difference d = f_a - f_b then has covariance
P_aa + P_bb - P_ab - P_ba, and d ~ 0 within it is the test that they may be one point.

The test alone cannot tell one landmark from two close ones while both are uncertain; the scans
can. A scan in which a single observation falls near both (inside their new-feature gates) and
no other near either, while both are in view and the test passes, is evidence of one landmark
(a landmark gives one observation per scan; the association pairs it with one of the two, or
leaves it out as ambiguous); a scan that pairs both, with two observations, proves two
landmarks, and the pair is never merged.
After ``MergeConfig.scans`` scans of evidence the filter is conditioned on d = 0 (an exact
observation of the difference) and the duplicate is removed.

A filter given too small a sensor noise maps duplicates beside true features from its first
scans (its new-feature gate is narrower than the sightings' scatter), and the scans then split
between the two: each converges to the mean of its share of the sightings, about 1.6 sighting
SDs apart, while the joint covariance of their difference shrinks with every sighting, so the
test above refuses them ever more firmly. Once the noise scale has grown
(``noise_adaptation.SensorNoiseScale``) more than ``MergeConfig.noise_growth`` times since a
feature's birth, a pair with that feature is tested against the joint covariance plus the
scatter of the scan's observation at the pairing gate instead: one landmark if that
observation could be paired with either.

Features are named by their stable handles here, so the evidence survives index changes.
"""

from __future__ import annotations

import numpy as np

from .association import chi2_threshold, mahalanobis_2d
from .config import MergeConfig


class DuplicateMerger:
    """Evidence about close feature pairs across scans, and the pairs it merges."""

    def __init__(self, config: MergeConfig, pairing_confidence: float = 0.99):
        self.config = config
        self.gate = float(chi2_threshold(config.confidence, 2))
        self.pairing_gate = float(chi2_threshold(pairing_confidence, 2))
        self.evidence: dict[tuple[int, int], int] = {}
        self.distinct: set[tuple[int, int]] = set()
        self.n_merged = 0

    def observe(self, means, P, handles, assoc, near, in_view, undersized=None,
                scatter=None) -> list[tuple[int, int]]:
        """One trusted scan's evidence. ``means`` (n, 2) and the state covariance ``P`` (3 + 2n
        square, pose first) of the features, ``handles`` (n,), the scan's ``assoc`` (m,) (feature
        index or -1), ``near`` (m, n) (observation inside the feature's new-feature gate) and
        ``in_view`` (a callable giving (n,) bool, called only when some observation is near two
        features). A scan is evidence that two close features are one landmark when exactly one
        observation falls near either, near both (whether the association paired it with one of
        them or left it out as ambiguous), both are in view, and their difference is consistent
        with zero; two observations of the scan paired with them prove them two.
        ``undersized`` (n,) bool (None: none): features initialised under a sensor noise smaller
        than the one the filter now assumes (``MergeConfig.noise_growth``). The scans that re-see
        such a feature's landmark can split between it and a duplicate born beside it, each
        estimate converging to the mean of its share of the observations, about 1.6 observation
        SDs apart, with a joint covariance that shrinks with every sighting; so for a pair with
        one, their difference is tested against the joint covariance plus the scatter of the
        observation near both (``scatter``, a callable giving (m, 2, 2) world covariances of the
        scan's observations from the estimated pose), at the pairing gate
        (``pairing_confidence``, the association's individual gate): the scan's observation could
        be paired with either.

        Returns the (index, index) pairs to merge now, each index at most once."""
        if len(means) < 2 or len(assoc) == 0:
            return []
        multi = (near.sum(axis=1) >= 2).nonzero()[0]
        if len(multi) == 0:  # most scans: every observation falls near one feature at most
            return []
        paired = np.zeros(len(means), bool)
        paired[assoc[assoc >= 0]] = True
        view = spread = None
        radius2 = self.config.radius ** 2
        merges, used, seen = [], set(), set()
        for o in multi:
            feats = np.flatnonzero(near[o])
            for x, a in enumerate(feats):
                for b in feats[x + 1:]:
                    key = (int(min(handles[a], handles[b])), int(max(handles[a], handles[b])))
                    if key in seen or key in self.distinct:
                        continue
                    seen.add(key)
                    d = means[a] - means[b]
                    if d @ d >= radius2:
                        continue
                    if paired[a] and paired[b]:
                        # Both paired with two observations of one scan: two landmarks.
                        self.distinct.add(key)
                        self.evidence.pop(key, None)
                        continue
                    if (near[:, a] | near[:, b]).sum() != 1:
                        continue
                    if view is None:
                        view = in_view()
                    extra = None
                    if undersized is not None and (undersized[a] or undersized[b]):
                        if spread is None:
                            spread = scatter()
                        extra = spread[o]
                    if not (view[a] and view[b]) or not self._same(means, P, a, b, extra):
                        continue
                    count = self.evidence.get(key, 0) + 1
                    if count >= self.config.scans and a not in used and b not in used:
                        merges.append((int(a), int(b)))
                        used.update((int(a), int(b)))
                        self.evidence.pop(key, None)
                    else:
                        self.evidence[key] = count
        self.n_merged += len(merges)
        return merges

    def _same(self, means, P, a: int, b: int, extra=None) -> bool:
        """d = f_a - f_b is consistent with zero under the filter's joint covariance at the
        merge confidence; or, given ``extra`` (2, 2), under their sum at the pairing confidence."""
        ca, cb = 3 + 2 * a, 3 + 2 * b
        S = P[ca:ca + 2, ca:ca + 2] + P[cb:cb + 2, cb:cb + 2] - P[ca:ca + 2, cb:cb + 2] - P[cb:cb + 2, ca:ca + 2]
        if extra is not None:
            S = S + extra
        d = means[a] - means[b]
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        if det <= 0.0:
            return bool(d @ d < 1e-12)
        d2 = mahalanobis_2d(d[0], d[1], S[0, 0], S[0, 1], S[1, 1], det)
        return bool(d2 <= (self.gate if extra is None else self.pairing_gate))

    def forget(self, handles) -> None:
        """Drop the evidence about features that left the map (``handles``: those still in it)."""
        if len(self.evidence) + len(self.distinct) <= 4 * len(handles) + 16:
            return
        live = set(int(h) for h in handles)
        self.evidence = {k: v for k, v in self.evidence.items() if k[0] in live and k[1] in live}
        self.distinct = {k for k in self.distinct if k[0] in live and k[1] in live}
