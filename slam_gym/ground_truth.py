"""Judging a SLAM's map against ground truth the SLAM never sees.

``MapView`` is the estimated map with, row by row, the truth it should match. ``FeatureTruth`` is
the bookkeeping behind it for the feature SLAM: which true feature created each mapped feature
(its handle), and so which pairings were false. The environment (``envs/slam_adapters.py``) and
the offline replay of a recorded trace (``slam_trace.py``) share it.

True features closer together than ``COINCIDENT_DISTANCE`` are one landmark for the accounting
of false pairings: no sensor of this package can part them, and an observation of either paired
with a feature created from the other is a right pairing (the appearance SLAM's revisits are
judged by distance in the same way, ``AppearanceSLAMAdapter.FALSE_REVISIT_DISTANCE``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

# Metres. The feature sensor's range SD is 2 cm; where two walls meet, the office holds pairs of
# features 0.2, 0.9 and 2.5 cm apart, one point to any estimator.
COINCIDENT_DISTANCE = 0.05


@dataclass
class MapView:
    """The estimated map and, row by row, the truth it should match (NaN where it has none)."""

    positions: np.ndarray  # (n, 2)
    covariances: np.ndarray  # (n, 2, 2)
    true_positions: np.ndarray  # (n, 2); NaN rows: spurious features (born from clutter)
    links: np.ndarray | None = None  # (k, 2, 2) segments to draw (revisit links), or None
    true_ids: np.ndarray | None = None  # (n,) the true feature (or place) of each row, -1 for none

    @classmethod
    def empty(cls) -> "MapView":
        return cls(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 2)), true_ids=np.zeros(0, dtype=np.intp))


class FeatureTruth:
    """For each feature handle of a ``FeatureSLAM`` (handles count up from 0 and are never reused),
    the true id of the observation that created it: -1 clutter, -2 not created yet.

    ``true_positions`` (N, 2), the world's features, if known: a pairing is false only between
    features more than ``COINCIDENT_DISTANCE`` apart (module docstring); without them, between
    any two ids."""

    def __init__(self, true_positions: np.ndarray | None = None):
        self._origin = np.full(64, -2, dtype=np.intp)
        # one slot more, so that clutter's id -1 looks up -1 (no other id is negative here)
        self._landmark = None if true_positions is None else np.append(coincident_landmarks(true_positions), -1)

    def observe(self, report, true_ids: np.ndarray) -> int:
        """Book the features a step's ``report`` (``StepReport``) created from observations with
        ``true_ids`` (m,); returns the number of its pairings that were false (an observation of one
        true feature, or clutter, paired with a feature created from another)."""
        return int(np.count_nonzero(self.observe_pairings(report, true_ids)))

    def observe_pairings(self, report, true_ids: np.ndarray) -> np.ndarray:
        """``observe``, pairing by pairing: (k,) bool, whether each of the step's pairings (in
        observation order) was false."""
        handles = report.observation_handles
        new = report.new_feature.nonzero()[0]
        if len(new):
            top = int(handles[new].max())
            if top >= len(self._origin):
                grown = max(top + 1, 2 * len(self._origin))
                self._origin = np.concatenate([self._origin, np.full(grown - len(self._origin), -2, np.intp)])
            self._origin[handles[new]] = true_ids[new]
        paired = (report.associations >= 0).nonzero()[0]
        ids = np.asarray(true_ids)[paired]
        origin = self._origin[handles[paired]]
        if self._landmark is not None:
            ids, origin = self._landmark[ids], self._landmark[origin]
        return (ids < 0) | (origin != ids)

    def map_view(self, report, true_positions: np.ndarray) -> MapView:
        """The confirmed (seen at least twice) features of ``report`` with the true positions
        (F, 2) of the features they were created from."""
        keep = report.feature_confirmed
        origin = self._origin[report.feature_handles[keep]]
        truth = np.full((len(origin), 2), np.nan)
        truth[origin >= 0] = true_positions[origin[origin >= 0]]
        return MapView(report.feature_means[keep], report.feature_covs[keep], truth, true_ids=np.maximum(origin, -1))


def coincident_landmarks(true_positions: np.ndarray, distance: float = COINCIDENT_DISTANCE) -> np.ndarray:
    """(N,) for each true feature the smallest id of the features within ``distance`` of it,
    chained (features closer than ``distance`` to one another form one landmark)."""
    points = np.asarray(true_positions, dtype=float).reshape(-1, 2)
    landmark = np.arange(len(points))
    if len(points) < 2:
        return landmark

    def root(i: int) -> int:
        while landmark[i] != i:
            i = landmark[i]
        return i

    for a, b in sorted(cKDTree(points).query_pairs(distance)):
        ra, rb = root(a), root(b)
        landmark[max(ra, rb)] = min(ra, rb)
    return np.array([root(i) for i in range(len(points))], dtype=np.intp)
