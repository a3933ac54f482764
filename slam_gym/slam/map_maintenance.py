"""The map maintenance of a trusted scan that rests on evidence across scans: candidates for the
observations that can be neither paired nor initialised (``candidates.py``) and the merging of
duplicate features (``duplicates.py``), applied to the filter (``FeatureEKF``) and its feature
table (``FeatureTable``). ``FeatureSLAM._finish`` calls these in order: ``ambiguous_observations``
before the update, ``merge_duplicates`` after it, ``sight_candidates`` before new features start.
"""

from __future__ import annotations

import numpy as np

from .candidates import CandidateList, placed_points
from .config import CandidateConfig, SensorModel
from .duplicates import DuplicateMerger
from .ekf import FeatureEKF
from .feature_table import FeatureTable
from .scan_association import ScanAssociation, features_in_view, points_in_view
from . import sensor_noise


def ambiguous_observations(scan: ScanAssociation, n_features: int):
    """(ambiguous, distinct), each (m,) bool, or (None, None) when the association made no such
    test: the unpaired observations between the gates (``ScanAssociation.between_gates``, which
    also holds those whose pairing was undone under a heading too uncertain to trust it), and
    those of them that cannot be the mapped feature they fall beside, since every such neighbour
    paired another observation (one observation per landmark and scan)."""
    if scan.between_gates is None:
        return None, None
    assoc = scan.assoc
    paired = assoc >= 0
    ambiguous = scan.between_gates & ~paired
    distinct = np.zeros(len(assoc), bool)
    if np.count_nonzero(ambiguous):
        unpaired_features = np.ones(n_features, bool)
        unpaired_features[assoc[paired]] = False
        distinct[ambiguous] = ~(scan.near[ambiguous][:, unpaired_features]).any(axis=1)
    return ambiguous, distinct


def sight_candidates(cands: CandidateList, config: CandidateConfig, ekf: FeatureEKF, sensor: SensorModel, z, R,
                     assoc, new, ambiguous, distinct, step: int, gate: float, new_sightings: int) -> np.ndarray:
    """The candidates' evidence from a trusted scan, at the updated pose: the features paired
    (``assoc``, at the current indices) explain (merge) the candidates within their ``gate``;
    ``ambiguous`` observations (None: none) re-sight or start candidates, counting towards a
    feature where ``distinct``; with ``new_sightings`` > 1 (``CandidateConfig.new_sightings``, or
    2 in clutter) so do the ``new`` ones (beyond every new-feature gate). Returns (m,) bool: the
    observations that start a feature now."""
    delayed = new_sightings > 1
    kept = np.zeros(len(z), bool) if ambiguous is None else ambiguous.copy()
    if delayed:
        kept |= new
    if len(cands) == 0 and not np.count_nonzero(kept):
        return np.zeros(len(z), bool) if delayed else new  # most scans
    pose, pose_cov = ekf.x[:3], ekf.P[:3, :3]
    idx = assoc[assoc >= 0]
    if len(cands) and len(idx):
        cands.explain(ekf.feature_means[idx], ekf.feature_covs(idx), gate)
    telling = np.zeros(len(z), bool) if distinct is None else distinct.copy()
    needed = np.full(len(z), config.sightings, dtype=np.int64)
    if delayed:
        telling |= new
        needed[new] = new_sightings
    if np.count_nonzero(kept):
        pts, covs, scatters = placed_points(pose, pose_cov, z[kept], sensor_noise.rows(R, kept), scatter=True)
    else:
        pts, covs, scatters = np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 2, 2))
    in_view = points_in_view(pose, cands.points, sensor)
    out = np.zeros(len(z), bool) if delayed else new.copy()
    out[kept.nonzero()[0][cands.observe(pts, covs, telling[kept], needed[kept], step, gate, in_view, scatters)]] = True
    return out


def merge_duplicates(merger: DuplicateMerger, ekf: FeatureEKF, table: FeatureTable, sensor: SensorModel, assoc,
                     near, z, R, noise_scale: float) -> tuple[np.ndarray, int]:
    """Merge the feature pairs the scans show to be one landmark; the more often seen feature
    stays, with the other's sightings, visits and age (and its permanence, if it had one).
    ``near``: the scan's (m, n) new-feature gates (None: no evidence); ``z`` (m, 2) and ``R`` the
    scan and its noise as the filter scaled it for this step (by ``noise_scale``): a feature born
    under a scale more than ``MergeConfig.noise_growth`` times smaller is tested at the scan's
    scatter too (``DuplicateMerger.observe``).
    Returns ``assoc`` remapped to the indices after the merges, and how many were merged."""
    if near is None or len(assoc) == 0:
        return assoc, 0
    growth = merger.config.noise_growth
    undersized = scatter = None
    # Birth scales are at least 1 (the scale never falls below it): on most steps none can qualify.
    if growth is not None and noise_scale > growth:
        undersized = table.noise_scale * growth < noise_scale

        def scatter():
            return placed_points(ekf.x[:3], np.zeros((3, 3)), z, R)[1]
    merges = merger.observe(ekf.feature_means, ekf.P, table.handles, assoc, near,
                            lambda: features_in_view(ekf, sensor), undersized, scatter)
    merger.forget(table.handles)
    if not merges:
        return assoc, 0
    memory = table.memory
    pairs = [(a, b) if memory.n_seen[a] >= memory.n_seen[b] else (b, a) for a, b in merges]
    target = np.arange(ekf.n_features)
    for keep, drop in pairs:
        memory.n_seen[keep] += memory.n_seen[drop]
        memory.last_seen[keep] = max(memory.last_seen[keep], memory.last_seen[drop])
        memory.n_visits[keep] = max(memory.n_visits[keep], memory.n_visits[drop])
        memory.has_freshness[keep] &= memory.has_freshness[drop]
        table.born[keep] = min(table.born[keep], table.born[drop])
        table.noise_scale[keep] = min(table.noise_scale[keep], table.noise_scale[drop])
        table.misses[keep] = 0
        target[drop] = keep
    # One pair at a time in the filter (each conditions the state the next one sees); a
    # feature's index drops by one for each removed feature before it.
    drops = np.array([d for _, d in pairs], dtype=np.intp)
    for i, (keep, drop) in enumerate(pairs):
        done = drops[:i]
        ekf.merge_features(keep - int((done < keep).sum()), drop - int((done < drop).sum()))
    _, remap = table.remove(drops)
    return np.where(assoc >= 0, remap[target[np.maximum(assoc, 0)]], -1), len(pairs)
