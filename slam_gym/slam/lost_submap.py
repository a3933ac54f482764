"""Relocation from the map built while lost: the features a filter has mapped since it lost
track, seen from its own pose as one scan with their estimated uncertainty.

A narrow camera in a sparse building sees one to four features a scan, and a few held scans
(``RelocationConfig.scans``) hold two or three distinct points: too few for a proof (five or
more), however long the robot drives past mapped places. While lost, a second filter (with no
relocation of its own) maps what the robot sees from the pose at the loss, so that the features
it passes keep their geometry relative to each other and to the robot, with the covariance the
filter gives them (the odometry between sightings included, and corrected where a feature is
seen again; held scans merged by dead reckoning carry neither). Those features, expressed as
range and bearing from the second filter's pose, with the marginal covariance of their relative
position as noise, are proved against the map as it was at the loss (``relocation.relocate``,
the same guess and proof as for one scan). The proof's pose is then the robot's pose in the map.

The relative positions of the features share the second filter's pose error, which the proof
takes as independent noise per point. The proof fits the pose to its pairings (a rigid fit), and
that fit takes up the shared part of the error, so what is left at each point is less than its
marginal covariance says: the proof's gates are looser than they need be, which the support and
ambiguity tests of the proof then have to make up for.
"""

from __future__ import annotations

import numpy as np

from slam_gym.angles import wrap_half

from .bars import BarMap
from .ekf import FeatureEKF
from .geometry import observe_points

# Features of the lost map seen at least this many times make up its scan: one seen once may be
# clutter.
MIN_SEEN = 2
# At most this many of them, the most recently seen: more than a proof needs (five to six points)
# and than a narrow camera holds in a scan, few enough that a proof each step stays cheap once a
# wide camera has mapped a room while lost.
MAX_POINTS = 12


def submap_points(n_seen, last_seen) -> np.ndarray:
    """Indices (sorted) of the features of a map that make up its scan: those seen at least
    ``MIN_SEEN`` times (``n_seen`` (n,)), at most the ``MAX_POINTS`` last seen (``last_seen`` (n,),
    steps; ties by index)."""
    keep = np.flatnonzero(np.asarray(n_seen) >= MIN_SEEN)
    if len(keep) > MAX_POINTS:
        newest = np.argsort(-np.asarray(last_seen)[keep], kind="stable")[:MAX_POINTS]
        keep = np.sort(keep[newest])
    return keep


def submap_scan(ekf: FeatureEKF, bars: BarMap, keep) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features ``keep`` (k,) of a filter's map (``submap_points``) as one scan from its pose:
    [range, bearing] (k, 2), bars [angle relative to the heading, length] (k, 2) and noise
    (k, 2, 2), the marginal covariance of each predicted observation (H P H^T, without sensor
    noise: the estimate's own uncertainty)."""
    keep = np.asarray(keep, dtype=np.intp)
    if ekf.n_features == 0 or len(keep) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2))
    # at the latest estimates (not the first ones a first-estimates EKF linearises at): the
    # covariance of where the features are now
    zhat, _, Hf = observe_points(ekf.x[:3], ekf.feature_means)
    s00, s01, s11 = ekf.marginal_predicted_covariances(Hf)
    R = np.stack([np.stack([s00, s01], axis=-1), np.stack([s01, s11], axis=-1)], axis=-2)
    attrs = np.stack([wrap_half(bars.angle - ekf.x[2]), bars.length], axis=1)
    return zhat[keep], attrs[keep], R[keep]
