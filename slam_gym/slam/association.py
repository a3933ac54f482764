"""Data association for feature CML (Kahn & Mazor 2002, section III-A/B), implementing the tests of
Neira & Tardos, "Data Association in Stochastic Mapping Using the Joint Compatibility Test",
IEEE Trans. Robotics and Automation 17(6), 2001:

- unary test on the bar attributes (chi-square on angle and length innovations),
- individual compatibility (Mahalanobis distance of one range/bearing innovation, chi-square gate),
- binary test on pairwise geometry (distance between two observed points vs between two features),
- joint compatibility (Mahalanobis distance of the stacked innovation of a whole hypothesis, with
  the map's cross-covariances) and its chi-square gates,
- the removal of pairings a twin feature explains as well (``drop_ambiguous``),
- the nearest-neighbour and known-identity baselines.

The search over hypotheses, JCBB, is in ``slam_gym.slam.jcbb``.

Everything here is pose-frame algebra on arrays: ``zhat`` (c, 2) are the predicted observations of c
candidate features, ``S_pred`` (2c, 2c) their joint covariance H P H^T *without* sensor noise, ``R`` the
sensor noise, (2, 2) shared or (m, 2, 2) one per observation (``sensor_noise``). Associations are returned as int arrays with, per observation, the candidate index
or -1.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from slam_gym.angles import wrap_angle, wrap_half

from . import sensor_noise


@lru_cache(maxsize=4096)
def chi2_threshold(confidence: float, dof: int) -> float:
    return float(chi2.ppf(confidence, dof))


# ---------------------------------------------------------------------------- unary
def unary_test(obs_attrs, pred_angle_rel, map_angle_var, map_length, map_length_var,
               sigma_angle, sigma_length, min_length, confidence, angle_var_extra=0.0):
    """Unary test on the bar attributes: (m, c) bool, True where the pair passes.

    ``obs_attrs`` (m, 2): observed [bar_angle relative to heading, bar_length].
    ``pred_angle_rel`` (c,): the feature's world bar angle minus the estimated heading.
    The statistic is the chi-square of the length innovation, plus that of the (mod pi) angle
    innovation when both the observed and the mapped bar reach ``min_length`` (the angle of a
    near zero-length bar, a corner, means nothing); the gate is that of its degrees of freedom
    (1 or 2) at ``confidence``.
    """
    a = np.asarray(obs_attrs, float).reshape(-1, 2)
    ml = np.asarray(map_length, float)
    nu_a = wrap_half(a[:, 0:1] - np.asarray(pred_angle_rel, float))
    nu_l = a[:, 1:2] - ml
    s_a = sigma_angle**2 + np.asarray(map_angle_var, float) + angle_var_extra
    s_l = sigma_length**2 + np.asarray(map_length_var, float)
    use_angle = (a[:, 1:2] >= min_length) & (ml >= min_length)
    d2_len = nu_l**2 / s_l
    return np.where(use_angle, d2_len + nu_a**2 / s_a <= chi2_threshold(confidence, 2),
                    d2_len <= chi2_threshold(confidence, 1))


# ---------------------------------------------------------------------------- individual
def innovations(z, zhat):
    """(m, c, 2) innovations z_i - zhat_j, bearing wrapped."""
    nu = np.asarray(z, float)[:, None, :] - np.asarray(zhat, float)[None, :, :]
    nu[..., 1] = wrap_angle(nu[..., 1])
    return nu


def mahalanobis_2d(n0, n1, s00, s01, s11, det):
    """nu^T S^-1 nu for 2-vectors nu = (n0, n1) and symmetric S = [[s00, s01], [s01, s11]] with
    determinant ``det``, in closed form, elementwise over arrays (broadcasting)."""
    return (s11 * n0 * n0 - 2.0 * s01 * n0 * n1 + s00 * n1 * n1) / det


def individual_d2(z, zhat, S_pred, R):
    """Individual-compatibility Mahalanobis distances (m, c); ``R`` (2, 2) or (m, 2, 2)."""
    c = len(zhat)
    if c == 0 or len(z) == 0:
        return np.zeros((len(z), c))
    blocks = np.asarray(S_pred).reshape(c, 2, c, 2)[np.arange(c), :, np.arange(c), :]
    nu = innovations(z, zhat)
    R = np.asarray(R, float)
    if sensor_noise.is_shared(R):
        return np.einsum("mci,cij,mcj->mc", nu, np.linalg.inv(blocks + R), nu)
    return np.einsum("mci,mcij,mcj->mc", nu, np.linalg.inv(blocks[None] + R[:, None]), nu)


def individual_test(z, zhat, S_pred, R, confidence):
    d2 = individual_d2(z, zhat, S_pred, R)
    return d2, d2 <= chi2_threshold(confidence, 2)


# ---------------------------------------------------------------------------- binary
def binary_d2(d_obs, var_obs, d_map, var_map):
    """Binary (pairwise-geometry) statistic, 1 dof: (|p_i - p_k| - |f_j - f_l|)^2 / (sum of variances)."""
    return (np.asarray(d_obs) - np.asarray(d_map)) ** 2 / (np.asarray(var_obs) + np.asarray(var_map))


def point_distance_var(p1, p2, C1, C2, C12=None):
    """Distance between points (..., 2) and its first-order variance, with optional cross-cov C12."""
    d = np.asarray(p2) - np.asarray(p1)
    r = np.sqrt(np.maximum(np.sum(d * d, axis=-1), 1e-18))
    u = d / r[..., None]
    C = np.asarray(C1) + np.asarray(C2)
    if C12 is not None:
        C = C - C12 - np.swapaxes(C12, -1, -2)
    return r, np.einsum("...i,...ij,...j->...", u, C, u)


# ---------------------------------------------------------------------------- joint
def joint_d2(z, zhat, S_pred, R, assoc) -> float:
    """Joint Mahalanobis distance of a hypothesis (direct, non-incremental form)."""
    assoc = np.asarray(assoc)
    obs = np.flatnonzero(assoc >= 0)
    if len(obs) == 0:
        return 0.0
    feats = assoc[obs]
    nu = np.asarray(z, float)[obs] - np.asarray(zhat, float)[feats]
    nu[:, 1] = wrap_angle(nu[:, 1])
    rows = np.stack([2 * feats, 2 * feats + 1], axis=1).ravel()
    S = np.asarray(S_pred)[np.ix_(rows, rows)] + sensor_noise.block_diagonal(sensor_noise.rows(np.asarray(R, float), obs),
                                                                             len(obs))
    nu = nu.ravel()
    try:
        return float(nu @ np.linalg.solve(S, nu))
    except np.linalg.LinAlgError:
        return math.inf  # singular to working precision: no pairing the test could pass


def joint_test(z, zhat, S_pred, R, assoc, confidence) -> bool:
    h = int(np.sum(np.asarray(assoc) >= 0))
    return h == 0 or joint_d2(z, zhat, S_pred, R, assoc) <= chi2_threshold(confidence, 2 * h)


def is_one_to_one(compatible) -> bool:
    """Whether every observation (row) has at most one allowed feature and every feature (column)
    at most one allowed observation: then no choice of feature is left, only which to pair."""
    compatible = np.asarray(compatible, bool)
    if compatible.size == 0:
        return False
    # at most one allowed pair per row and per column: as many pairs as rows with one, and as columns
    n = np.count_nonzero(compatible)
    return n == np.count_nonzero(compatible.any(axis=1)) and n == np.count_nonzero(compatible.any(axis=0))


@lru_cache(maxsize=256)
def joint_thresholds(confidence: float, m: int):
    """chi-square gates of hypotheses with 1..m pairings (2h dof), as an array and a list."""
    thr = [chi2_threshold(confidence, 2 * h) for h in range(1, m + 1)]
    arr = np.array(thr)
    arr.flags.writeable = False
    return arr, thr


def joint_gates(confidence: float, m: int) -> np.ndarray:
    """(m,) joint-compatibility gates of hypotheses with 1..m pairings (chi-square, 2h dof), read-only."""
    return joint_thresholds(confidence, m)[0]


def log_chance_fits(log_det_S: float, k: int, density: float, confidence: float) -> float:
    """Log of the expected number of k-tuples of spurious detections that would fit a hypothesis
    of ``k`` pairings by chance: ``density`` (detections per m rad, a Poisson process uniform in
    range and bearing) to the power k times the volume of its joint gate, the 2k-dimensional
    ellipsoid nu^T S^-1 nu <= gamma, pi^k / k! gamma^k sqrt(det S) (gamma the chi-square
    ``confidence`` gate with 2k dof). For k = 1 it is the "expected number of false
    measurements in the validation gate" of the PDA filter (Bar-Shalom & Fortmann 1988,
    sec. 6.4). ``log_det_S``: log det of the hypothesis' 2k x 2k innovation covariance.
    -inf for k = 0 or no clutter. (In logs: an extreme det S neither overflows nor underflows.)"""
    if k == 0 or density <= 0.0:
        return -math.inf
    gamma = chi2_threshold(confidence, 2 * k)
    log_v = k * math.log(math.pi) - math.lgamma(k + 1) + k * math.log(gamma) + 0.5 * log_det_S
    return k * math.log(density) + log_v


def chance_fits(log_det_S: float, k: int, density: float, confidence: float) -> float:
    """``exp(log_chance_fits(...))``: the expected number of chance fits itself."""
    return math.exp(min(log_chance_fits(log_det_S, k, density, confidence), 700.0))


def drop_ambiguous(z, zhat, S_pred, R, compatible, assoc, margin: float, scores=None) -> np.ndarray:
    """Null the pairings of a hypothesis that another feature, another observation, or an
    exchange with another pairing explains about as well.

    JCBB resolves the ambiguity that a shared pose error creates (every pairing shifts together), but
    not that of two features a few centimetres apart, such as the corners on either side of a door
    jamb. Whichever of the twins it picks, the hypothesis stays jointly compatible, and a wrong pick
    pulls the map by the twins' separation. Nor that of two observations a few centimetres apart, a
    landmark and a spurious detection beside it, of which JCBB keeps the closer to the prediction.
    Nearest neighbour picks among them without a joint test at all.

    The swaps of a pairing (i, j): (i, j') in place of (i, j), for each other feature j' that
    observation i allows (``compatible`` (m, c) bool) and the hypothesis does not use; else
    (i', j) in place of (i, j), for each unpaired observation i' that allows feature j; else
    (i, j') and (i', j) in place of (i, j) and (i', j'), for each other pairing (i', j') whose
    feature and observation the two could exchange (the same trial then nulls (i', j') too). A
    pairing is dropped (its observation gets the null pairing) when some swap's joint distance
    (``joint_d2``, with the map's cross-covariances: a swap that breaks the common pose error
    costs much) comes within ``margin`` of the hypothesis' own.
    ``scores``: optional {tuple(assoc): joint distance} of hypotheses already scored (from
    ``jcbb_few_nulls``); the others are computed.
    Returns the new ``assoc`` (m,), candidate index or -1.
    """
    assoc = np.asarray(assoc, dtype=np.intp).copy()
    compatible = np.asarray(compatible, bool)
    paired = np.flatnonzero(assoc >= 0)
    if len(paired) == 0 or (compatible[paired].sum(axis=1).max() < 2
                            and compatible[:, assoc[paired]].sum(axis=0).max() < 2):
        return assoc
    scores = {} if scores is None else scores

    def score(hyp):
        key = tuple(hyp.tolist())
        d2 = scores.get(key)
        if d2 is None:
            d2 = scores[key] = joint_d2(z, zhat, S_pred, R, hyp)
        return d2

    best = score(assoc)
    used = set(assoc[paired].tolist())
    ambiguous = []
    for i in paired:
        for j in np.flatnonzero(compatible[i]).tolist():
            if j in used:
                continue
            trial = assoc.copy()
            trial[i] = j
            if score(trial) - best < margin:
                ambiguous.append(i)
                break
        else:
            # another observation, unpaired, that the feature explains about as well
            for k in np.flatnonzero(compatible[:, assoc[i]] & (assoc < 0)).tolist():
                trial = assoc.copy()
                trial[k], trial[i] = assoc[i], -1
                if score(trial) - best < margin:
                    ambiguous.append(i)
                    break
            else:
                # another pairing whose feature and observation it could exchange with
                for k in np.flatnonzero(compatible[:, assoc[i]] & (assoc >= 0)).tolist():
                    if k == i or not compatible[i, assoc[k]]:
                        continue
                    trial = assoc.copy()
                    trial[k], trial[i] = assoc[i], assoc[k]
                    if score(trial) - best < margin:
                        ambiguous.append(i)
                        break
    assoc[ambiguous] = -1
    return assoc


# ---------------------------------------------------------------------------- baselines
def nearest_neighbour(ic_d2, compatible) -> np.ndarray:
    """Nearest-neighbour baseline: each observation takes its closest (Mahalanobis) compatible feature,
    closest pairs first so that a feature is used at most once. No joint test (the scan's
    association then leaves out the ambiguous pairings with ``drop_ambiguous``, when
    ``GateConfig.ambiguity_margin`` is set)."""
    ic_d2 = np.asarray(ic_d2, float)
    m, c = ic_d2.shape
    assoc = np.full(m, -1, dtype=np.intp)
    if m == 0 or c == 0:
        return assoc
    d = np.where(compatible, ic_d2, np.inf)
    order = np.argsort(d, axis=None, kind="stable")
    used_o = np.zeros(m, bool)
    used_f = np.zeros(c, bool)
    for flat in order:
        i, j = divmod(int(flat), c)
        if not np.isfinite(d[i, j]):
            break
        if used_o[i] or used_f[j]:
            continue
        assoc[i] = j
        used_o[i] = True
        used_f[j] = True
    return assoc


def known_association(known_ids, feature_true_ids) -> np.ndarray:
    """Known-identity baseline (the paper's original implementation): map index of the feature that
    carries the same simulator id, or -1 (clutter, id -1, or a feature not mapped yet)."""
    known_ids = np.asarray(known_ids, dtype=np.int64)
    feature_true_ids = np.asarray(feature_true_ids, dtype=np.int64)
    lut = {int(t): k for k, t in enumerate(feature_true_ids) if t >= 0}
    return np.array([lut.get(int(t), -1) if t >= 0 else -1 for t in known_ids], dtype=np.intp)
