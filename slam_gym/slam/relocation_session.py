"""The relocation state of the feature CML between losing track and finding itself again
(Kahn & Mazor 2002, section III-C), and what it keeps for that moment while tracking.

- Held-back scans: a scan that may come from a kidnap does not touch the map; it is kept, in the
  dead-reckoned frame (wrong in absolute terms, right relative to the other held scans), and the
  last ``RelocationConfig.scans`` of them are merged into one for the proof. A small robot's scan
  holds few features, and more of them make a coincidental match in a large map far less likely.
- The archive of forgotten features (positions, marginal covariances, bars; never back into the
  filter): relocation searches it together with the live map, so that a place whose features were
  forgotten makes the proof ambiguous, or wins it and is refused (``attempt``), instead of letting
  a look-alike place still in memory win. Either way the search goes on, on later scans, until the
  robot sees a place that is still in its map.
- The map index (``relocation.MapIndex``), built once per loss of track: the map is frozen while
  lost.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from slam_gym.angles import wrap_angle, wrap_half

from .association import known_association
from .bars import BarMap
from .config import RelocationConfig, SensorModel
from .ekf import FeatureEKF
from .relocation import MapIndex, RelocationResult, relocate, relocate_known
from . import sensor_noise


class RelocationSession:
    """Held-back scans, the archive of forgotten features and the map index of one filter."""

    def __init__(self, config: RelocationConfig, sensor: SensorModel, identified: bool):
        self.config = config
        self.sensor = sensor
        self.identified = identified  # association="known": fit the identified live features only
        self.scans: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # points, bar angles, lengths, R
        # means (g, 2), covariances (g, 2, 2), bars (g, 4): angle, its variance, length, its variance
        self.archive = (np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 4)))
        self._index: MapIndex | None = None

    # ------------------------------------------------------------------ while tracking
    def hold(self, z, attrs, R, pose) -> None:
        """Keep a scan (m, 2) [range, bearing] with bars (m, 2) and noise ``R`` ((2, 2) or (m, 2, 2))
        taken at the estimated ``pose``."""
        if len(z) == 0:
            return
        self.scans.append(scan_in_world(z, attrs, R, pose))
        del self.scans[:-self.config.scans]

    def clear_scans(self) -> None:
        self.scans = []

    def archive_features(self, means, covs, bars) -> None:
        """Keep the last estimates of features about to be forgotten (the newest ``archive``)."""
        keep = self.config.archive
        if not keep:
            return
        old_means, old_covs, old_bars = self.archive
        self.archive = (np.concatenate([old_means, means])[-keep:], np.concatenate([old_covs, covs])[-keep:],
                        np.concatenate([old_bars, bars])[-keep:])

    # ------------------------------------------------------------------ while lost
    def begin(self) -> None:
        """The filter has lost track: the next attempt indexes the map as it is now."""
        self._index = None

    def attempt(self, z, attrs, R, ekf: FeatureEKF, bars: BarMap, rng: np.random.Generator,
                known_ids=None, true_ids=None) -> RelocationResult | None:
        """One relocation attempt with this scan; None if it fails.

        Without identities: guess and proof on this scan merged with the held ones, the filter's
        own dead-reckoned pose proved alongside the sampled guesses (a robot that lost track
        without being moved is then found where it believes it is); a proof that rests mostly on
        archived features is refused (the archive only stops a look-alike from winning). With
        identities (``identified``; ``known_ids`` (m,) of the scan, ``true_ids`` of the map): the
        pose fitted to the identified live features.
        """
        if self.identified:
            if self._index is None:
                self._index = self.map_index(ekf, bars)
            res = relocate_known(z, known_association(known_ids, true_ids), self._index, self.config)
            return res if res.success and not self.mostly_archived(res.assoc, ekf.n_features) else None
        self.hold(z, attrs, R, ekf.x[:3])
        z_acc, a_acc, R_acc = merge_scans(self.scans, ekf.x[:3], self.config.merge_radius)
        return self.attempt_points(z_acc, a_acc, R_acc, ekf, bars, rng, ekf.x[:3])

    def attempt_points(self, z, attrs, R, ekf: FeatureEKF, bars: BarMap, rng: np.random.Generator,
                       prior) -> RelocationResult | None:
        """One guess-and-proof attempt on points ``z`` (k, 2) [range, bearing] with bars ``attrs``
        (k, 2) and noise ``R`` ((2, 2) or (k, 2, 2)) seen from one pose, ``prior`` the filter's
        belief of that pose, proved alongside the guesses (``relocation.relocate``): the held
        scans merged (``attempt``), or the map built while lost (``lost_submap``). None if it
        fails or rests mostly on archived features."""
        if self._index is None:
            self._index = self.map_index(ekf, bars)
        res = relocate(z, attrs, R, self._index, self.sensor, self.config, rng, prior=np.array(prior, dtype=float))
        return res if res.success and not self.mostly_archived(res.assoc, ekf.n_features) else None

    def end(self) -> None:
        """Forget the index and the held scans: the robot is localised again."""
        self._index = None
        self.scans = []

    @staticmethod
    def mostly_archived(assoc, n_live: int) -> bool:
        """Whether a proof pairs more archived features (index >= ``n_live``) than live ones."""
        assoc = np.asarray(assoc)
        paired = assoc[assoc >= 0]
        return bool(len(paired)) and int((paired >= n_live).sum()) * 2 > len(paired)

    def map_index(self, ekf: FeatureEKF, bars: BarMap) -> MapIndex:
        """The filter's features with their joint covariance, then the archived features not within
        ``merge_radius`` of a live one, each with its own marginal covariance (plus ``archive_std``
        of slack: forgotten estimates are no longer corrected) and no correlation (they left the
        state)."""
        means, covs, archived = self.archive
        if self.identified:
            means, covs, archived = means[:0], covs[:0], archived[:0]
        elif len(means) and ekf.n_features:
            d, _ = cKDTree(ekf.feature_means).query(means, k=1)
            far = d > self.config.merge_radius
            means, covs, archived = means[far], covs[far], archived[far]
        return MapIndex(np.concatenate([ekf.feature_means, means]), ekf.P[3:, 3:].copy(),
                        np.concatenate([bars.angle, archived[:, 0]]), np.concatenate([bars.angle_var, archived[:, 1]]),
                        np.concatenate([bars.length, archived[:, 2]]), np.concatenate([bars.length_var, archived[:, 3]]),
                        extra_covs=covs + self.config.archive_std**2 * np.eye(2))


def scan_in_world(z, attrs, R, pose):
    """A scan (m, 2) [range, bearing] with bars (m, 2) and noise ``R`` ((2, 2) or (m, 2, 2)) taken
    at ``pose``, kept for relocation: (world points (m, 2), world bar angles (m,), bar lengths
    (m,), noise (m, 2, 2))."""
    x, y, th = pose
    a = th + z[:, 1]
    pts = np.stack([x + z[:, 0] * np.cos(a), y + z[:, 0] * np.sin(a)], axis=1)
    return pts, wrap_half(attrs[:, 0] + th), attrs[:, 1].copy(), np.array(sensor_noise.stack(R, len(z)))


def merge_scans(scans, pose, merge_radius: float):
    """Kept scans (``scan_in_world``), newest first, merged (one point per feature within
    ``merge_radius``) and expressed as [range, bearing] + bar attributes in the robot frame at
    ``pose``, with each kept observation's noise (collapsed to one (2, 2) when all agree)."""
    if not scans:
        raise ValueError("merge_scans: no scans to merge")
    pts = np.vstack([s[0] for s in reversed(scans)])
    noise = np.concatenate([s[3] for s in reversed(scans)])
    ang = np.concatenate([s[1] for s in reversed(scans)])
    length = np.concatenate([s[2] for s in reversed(scans)])
    keep = distinct_points(pts, merge_radius)
    x, y, th = pose
    d = pts[keep] - [x, y]
    z = np.stack([np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - th)], axis=1)
    attrs = np.stack([wrap_half(ang[keep] - th), length[keep]], axis=1)
    # Each observation keeps the noise it was measured with, though it is re-expressed from
    # another pose: an approximation, as is leaving out the odometry between the kept scans.
    return z, attrs, sensor_noise.checked(noise[keep], len(keep))


def distinct_points(pts, merge_radius: float, distinct: int = 0) -> np.ndarray:
    """Indices of ``pts`` (k, 2) kept greedily in order, each farther than ``merge_radius`` from
    every one kept before it. ``distinct``: the first this many are known to be kept already
    (the result of an earlier call), so only the points after them are tested."""
    keep = list(range(distinct))
    for i in range(distinct, len(pts)):
        if not keep or (np.hypot(*(pts[keep] - pts[i]).T) > merge_radius).all():
            keep.append(i)
    return np.asarray(keep, dtype=np.intp)
