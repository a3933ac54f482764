"""Delayed initialisation of observations that can be neither paired nor initialised yet, and
(``CandidateConfig.new_sightings`` > 1) of new features.

An observation outside every individual gate of the map, but inside the new-feature gate of a
mapped feature (``GateConfig.new_feature_confidence``), is ambiguous: pairing it would break the
gate, starting a feature from it may duplicate the neighbour. Instead of dropping it, the filter
keeps it as a *candidate*: a world point with the covariance of the pose and the observation
that placed it. So is an observation the association paired under a heading too uncertain for
its pairing to be trusted (``FeatureSLAM``'s heading split). Later scans decide
(``CandidateConfig``), in the manner of delayed feature initialisation (a landmark enters the
map once several observations agree on it; Bailey,
"Constrained initialisation for bearing-only SLAM", ICRA 2003; Sola et al., "Undelayed
initialization in bearing only SLAM", IROS 2005, discuss both schools):

- re-seen at one place (an ambiguous observation within the candidate's individual gate) in
  ``sightings`` scans in which it cannot be the mapped feature it falls beside (each such
  feature paired another observation of the scan: a landmark gives one observation per scan),
  or, if set, in ``persistent_sightings`` scans of any kind: the observation of that scan starts
  a feature;
- explained by the map (a feature the scan paired now holds the candidate within its individual
  gate): the candidate merges into that feature and is removed;
- missed in ``max_misses`` scans that should have seen it (clutter), or undecided ``max_age``
  steps after its first sighting (never told from its neighbour: most likely that neighbour,
  seen where a drifted estimate does not expect it): it is removed.

With ``new_sightings`` > 1 every new landmark goes the same way: an observation beyond the
new-feature gate of every mapped feature becomes a candidate that needs that many sightings
(each telling, since it falls beside nothing) before it starts a feature, so that clutter, which
does not come back to one place, never enters the map.

Arrays in, arrays out: poses, observations and covariances, no filter state.
"""

from __future__ import annotations

import numpy as np

from .association import mahalanobis_2d
from .config import CandidateConfig
from .feature_columns import FeatureColumns
from .geometry import polar_to_world


def placed_points(pose, pose_cov, z, R, scatter: bool = False):
    """World points (k, 2) of observations ``z`` (k, 2) [range, bearing] from ``pose`` and their
    covariances (k, 2, 2): G_r P_pose G_r^T + G_z R G_z^T, ``R`` (k, 2, 2) or (2, 2). With
    ``scatter`` also the sensor's share G_z R G_z^T alone (k, 2, 2)."""
    pts, Gr, Gz = polar_to_world(pose, z)
    sensor = Gz @ np.asarray(R, float) @ Gz.transpose(0, 2, 1)
    cov = Gr @ np.asarray(pose_cov, float) @ Gr.transpose(0, 2, 1) + sensor
    return (pts, cov, sensor) if scatter else (pts, cov)


def _pair_d2(d, S):
    """Mahalanobis distances of differences ``d`` (..., 2) under covariances ``S`` (..., 2, 2)."""
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    return mahalanobis_2d(d[..., 0], d[..., 1], S[..., 0, 0], S[..., 0, 1], S[..., 1, 1], np.maximum(det, 1e-300))


def gated_pairs(a, a_cov, b, b_cov, gate: float, rank=None):
    """One-to-one pairs (i, j) of points ``a`` (k, 2) and ``b`` (n, 2) whose difference is within
    the chi-square ``gate`` of the sum of their covariances, nearest first (greedy). ``rank``:
    (a_rank_cov, b_rank_cov), the covariances that measure "nearest" instead (the gate stays the
    sum of ``a_cov`` and ``b_cov``). Returns two index arrays."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    d = a[:, None, :] - b[None, :, :]
    d2 = _pair_d2(d, a_cov[:, None] + b_cov[None, :])
    ii, jj = np.nonzero(d2 <= gate)
    # ranked only among the gated pairs
    near = d2[ii, jj] if rank is None else _pair_d2(d[ii, jj], rank[0][ii] + rank[1][jj])
    order = np.argsort(near, kind="stable")
    used_a, used_b = set(), set()
    out_a, out_b = [], []
    for i, j in zip(ii[order], jj[order]):
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out_a.append(i)
            out_b.append(j)
    return np.asarray(out_a, np.intp), np.asarray(out_b, np.intp)


class CandidateList(FeatureColumns):
    """The candidates: world position ``points`` (n, 2) and covariance ``covs`` (n, 2, 2) of the
    latest sighting, ``scatters`` (the sensor's share of that covariance), ``sightings`` (scans
    that saw it), ``distinct`` (those of them in which it could not be the mapped feature it falls
    beside), ``needed`` (telling sightings that make it a feature), ``first_seen`` and
    ``last_seen`` (steps) and ``misses``.

    The position is the latest sighting's, not an average of them: sightings from one drifting
    pose estimate are correlated, and an average would be overconfident."""

    COLUMNS = (("points", float, (2,)), ("covs", float, (2, 2)), ("scatters", float, (2, 2)), ("sightings", np.int64),
               ("distinct", np.int64), ("needed", np.int64), ("first_seen", np.int64), ("last_seen", np.int64),
               ("misses", np.int64))

    def __init__(self, config: CandidateConfig):
        super().__init__()
        self.config = config
        self.n_promoted = 0  # totals over the run, for reports and tests
        self.n_merged = 0
        self.n_dropped = 0

    def clear(self) -> None:
        """Forget every candidate (their world positions assumed a pose that proved wrong)."""
        self.remove(np.arange(len(self)))

    def explain(self, means, covs, gate: float) -> None:
        """The mapped features this scan paired, at ``means`` (k, 2) with marginal ``covs``
        (k, 2, 2): a candidate now inside the individual gate of one of them was that feature (its
        estimate, or the pose the candidate was placed from, has moved since) and is removed,
        merged into it."""
        _, j = gated_pairs(means, covs, self.points, self.covs, gate)
        if len(j):
            self.n_merged += len(j)
            self.remove(j)

    def observe(self, pts, covs, distinct, needed, step: int, gate: float, in_view, scatters=None) -> np.ndarray:
        """The unpaired observations of one scan kept for evidence, at world points ``pts`` (k, 2)
        with ``covs``: each re-sights the candidate within its gate or becomes a new one (where
        several are within a candidate's gate, the nearest by ``scatters``, the sensor's share of
        ``covs`` (None: by ``covs``). The pose's share is left out of that choice: the pose error
        moves every observation of a scan alike, and the candidate's placement shares most of it,
        since it came from the same drifting estimate, a few steps earlier. Counted in, it would
        make an offset across the line of sight look as likely as a far smaller one along it);
        ``distinct`` (k,): the sighting cannot be a mapped feature (it falls beside none, or each
        it falls beside paired another observation); ``needed`` (k,): the telling sightings that
        make its candidate a feature (a candidate keeps the fewest any of its sightings asked).
        Candidates ``in_view`` ((n,) bool over the list before this scan) that no observation
        re-sighted count a miss. Returns (k,) bool: the observations whose candidate has its
        telling sightings, or ``persistent_sightings`` of any kind (they start features; their
        candidates are removed). Candidates missed ``max_misses`` times, or first seen more than
        ``max_age`` steps ago, are dropped."""
        c = self.config
        n_before = len(self)
        promote = np.zeros(len(pts), bool)
        seen = np.zeros(n_before, bool)
        done = np.zeros(n_before, bool)
        if len(pts):
            distinct = np.asarray(distinct, bool)
            needed = np.asarray(needed, np.int64)
            rank = None if scatters is None else (scatters, self.scatters)
            if scatters is None:
                scatters = covs
            i, j = gated_pairs(pts, covs, self.points, self.covs, gate, rank=rank)
            if len(j):
                self.points[j], self.covs[j], self.scatters[j] = pts[i], covs[i], scatters[i]
                self.sightings[j] += 1
                self.distinct[j] += distinct[i]
                self.needed[j] = np.minimum(self.needed[j], needed[i])
                self.last_seen[j] = step
                self.misses[j] = 0
                ready = self.distinct[j] >= self.needed[j]
                if c.persistent_sightings is not None:
                    ready |= self.sightings[j] >= c.persistent_sightings
                promote[i[ready]] = True
                seen[j] = True
                done[j[ready]] = True
            fresh = np.ones(len(pts), bool)
            fresh[i] = False
        if n_before:
            self.misses[np.asarray(in_view, bool) & ~seen] += 1
            stale = ((self.misses >= c.max_misses) | (step - self.first_seen > c.max_age)) & ~done
            self.n_promoted += int(done.sum())
            self.n_dropped += int(stale.sum())
            drop = done | stale
            if drop.any():
                self.remove(np.flatnonzero(drop))
        if len(pts) and fresh.any():
            self._append(int(fresh.sum()), points=pts[fresh], covs=covs[fresh], scatters=scatters[fresh], sightings=1,
                         distinct=distinct[fresh],
                         needed=needed[fresh], first_seen=step, last_seen=step, misses=0)
            over = len(self) - c.capacity
            if over > 0:  # the oldest sightings go first
                oldest = np.argsort(self.last_seen, kind="stable")[:over]
                self.n_dropped += over
                self.remove(oldest)
        return promote
