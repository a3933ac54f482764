"""Data association for feature CML (Kahn & Mazor 2002, section III-A/B), implementing the tests of
Neira & Tardos, "Data Association in Stochastic Mapping Using the Joint Compatibility Test",
IEEE Trans. Robotics and Automation 17(6), 2001:

- unary test on the bar attributes (chi-square on angle and length innovations),
- individual compatibility (Mahalanobis distance of one range/bearing innovation, chi-square gate),
- binary test on pairwise geometry (distance between two observed points vs between two features),
- joint compatibility (Mahalanobis distance of the stacked innovation of a whole hypothesis, with
  the map's cross-covariances), computed incrementally (each pairing conditions the candidates'
  predicted-observation covariance on it, a rank-2 downdate; ``jcbb_reference`` extends a Cholesky
  factor instead),
- JCBB: branch and bound over observation -> feature pairings including the null pairing for spurious
  observations, maximising the number of pairings, tie-broken on the joint Mahalanobis distance, with
  a shortcut for one-to-one (unambiguous) candidate sets whose full hypothesis is jointly compatible,
- the nearest-neighbour and known-identity baselines.

Everything here is pose-frame algebra on arrays: ``zhat`` (c, 2) are the predicted observations of c
candidate features, ``S_pred`` (2c, 2c) their joint covariance H P H^T *without* sensor noise, ``R`` the
2x2 sensor noise. Associations are returned as int arrays with, per observation, the candidate index
or -1.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg.lapack import dpotrf as _dpotrf, dtrtrs as _dtrtrs
from scipy.stats import chi2

from .ekf import repeated_block_diag
from .geometry import wrap_angle, wrap_half


@lru_cache(maxsize=4096)
def chi2_threshold(confidence: float, dof: int) -> float:
    return float(chi2.ppf(confidence, dof))


# ---------------------------------------------------------------------------- unary
def unary_d2(obs_attrs, pred_angle_rel, map_angle_var, map_length, map_length_var,
             sigma_angle: float, sigma_length: float, min_length: float, angle_var_extra=0.0):
    """Chi-square statistic of each (observation, feature) bar pair and its degrees of freedom.

    ``obs_attrs`` (m, 2): observed [bar_angle relative to heading, bar_length].
    ``pred_angle_rel`` (c,): the feature's world bar angle minus the estimated heading.
    The bar angle of a (near) zero-length bar is meaningless (a corner), so the angle term is used only
    when both the observed and the mapped lengths reach ``min_length``; otherwise the test is on the
    length alone (1 dof). Returns (d2 (m, c), dof (m, c)).
    """
    a = np.asarray(obs_attrs, float).reshape(-1, 2)
    nu_a = wrap_half(a[:, 0:1] - np.asarray(pred_angle_rel, float)[None, :])
    nu_l = a[:, 1:2] - np.asarray(map_length, float)[None, :]
    s_a = sigma_angle**2 + np.asarray(map_angle_var, float)[None, :] + angle_var_extra
    s_l = sigma_length**2 + np.asarray(map_length_var, float)[None, :]
    use_angle = (a[:, 1:2] >= min_length) & (np.asarray(map_length, float)[None, :] >= min_length)
    d2 = nu_l**2 / s_l + np.where(use_angle, nu_a**2 / s_a, 0.0)
    return d2, 1 + use_angle.astype(int)


def unary_test(obs_attrs, pred_angle_rel, map_angle_var, map_length, map_length_var,
               sigma_angle, sigma_length, min_length, confidence, angle_var_extra=0.0):
    """``unary_d2(...) <= chi2 gate of its dof``, computed without materialising d2 and dof."""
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


def individual_d2(z, zhat, S_pred, R):
    """Individual-compatibility Mahalanobis distances (m, c)."""
    c = len(zhat)
    if c == 0 or len(z) == 0:
        return np.zeros((len(z), c))
    blocks = np.asarray(S_pred).reshape(c, 2, c, 2)[np.arange(c), :, np.arange(c), :] + np.asarray(R)
    Sinv = np.linalg.inv(blocks)  # (c, 2, 2)
    nu = innovations(z, zhat)
    return np.einsum("mci,cij,mcj->mc", nu, Sinv, nu)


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
    S = np.asarray(S_pred)[np.ix_(rows, rows)] + np.kron(np.eye(len(obs)), R)
    nu = nu.ravel()
    return float(nu @ np.linalg.solve(S, nu))


def joint_test(z, zhat, S_pred, R, assoc, confidence) -> bool:
    h = int(np.sum(np.asarray(assoc) >= 0))
    return h == 0 or joint_d2(z, zhat, S_pred, R, assoc) <= chi2_threshold(confidence, 2 * h)


def drop_ambiguous(z, zhat, S_pred, R, compatible, assoc, margin: float, scores=None) -> np.ndarray:
    """Null the pairings of a jointly compatible hypothesis that another feature explains about as well.

    JCBB resolves the ambiguity that a shared pose error creates (every pairing shifts together), but
    not that of two features a few centimetres apart, such as the corners on either side of a door
    jamb. Whichever of the twins it picks, the hypothesis stays jointly compatible, and a wrong pick
    pulls the map by the twins' separation. (On the office tour most false associations were such
    pairs, 7-13 cm apart; leaving them out cut them from 1165 to 429 on one tour and halved its map
    error.)
    For each pairing (i, j) and each other allowed feature j' of observation i that the hypothesis
    does not use, the hypothesis with (i, j') is scored. The pairing is dropped (the observation gets
    the null pairing) when some swap's joint distance comes within ``margin`` of the hypothesis' own.
    ``scores``: optional {tuple(assoc): joint distance} of hypotheses already scored (from
    ``jcbb_few_nulls``); the others are computed.
    Returns the new ``assoc`` (m,), candidate index or -1.
    """
    assoc = np.asarray(assoc, dtype=np.intp).copy()
    compatible = np.asarray(compatible, bool)
    paired = np.flatnonzero(assoc >= 0)
    if len(paired) == 0 or compatible[paired].sum(axis=1).max() < 2:
        return assoc
    scores = {} if scores is None else scores

    def score(hyp):
        key = tuple(hyp.tolist())
        d2 = scores.get(key)
        return joint_d2(z, zhat, S_pred, R, hyp) if d2 is None else d2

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
    assoc[ambiguous] = -1
    return assoc


@dataclass(frozen=True)
class JCBBResult:
    assoc: np.ndarray  # (m,) candidate index or -1
    n_pairs: int
    d2: float  # joint Mahalanobis distance of the best hypothesis
    nodes: int  # search-tree nodes visited
    complete: bool  # False if max_nodes stopped the search (result = best found so far)


def jcbb(z, zhat, S_pred, R, compatible, confidence: float = 0.95, max_nodes: int = 50_000,
         ic_d2=None) -> JCBBResult:
    """Joint Compatibility Branch and Bound (Neira & Tardos 2001).

    ``compatible`` (m, c) bool: pairings allowed by the unary and individual tests. Observations are
    processed in the given order; a hypothesis is admissible when every pairing is allowed, no feature
    is used twice, and every prefix of it that ends with a pairing is jointly compatible (the pruning
    rule of the algorithm). Among admissible hypotheses the result has the most pairings and, among
    those, the smallest joint Mahalanobis distance.

    Same search tree, node count and result as ``jcbb_reference``; two things make it cheaper:

    - Unambiguous scans: when every observation has exactly one allowed feature and every feature
      exactly one allowed observation, the hypothesis pairing all of them is the only one with m
      pairings, and JCBB's first descent reaches it (m + 1 nodes). It is therefore the answer as soon
      as all its prefixes pass the joint test, which one Cholesky factorisation of its innovation
      covariance checks (the prefix distances are the partial sums of the whitened innovation).
      Otherwise the full search below runs.
    - Joint distances are extended incrementally without per-candidate matrix products: the search
      keeps, per depth, the covariance of all candidate features' predicted observations conditioned
      on the current hypothesis (Sc) and their conditional mean shift (E). The Schur complement of a
      candidate pairing (i, j) is then Sc_jj + R and its conditional innovation nu_ij - E_j, so testing
      a candidate is a few scalar operations (a 2x2 Cholesky), and accepting one is a rank-2 downdate
      of Sc. This is the same incremental joint Mahalanobis distance as the Cholesky-extension form.
    """
    z = np.asarray(z, float).reshape(-1, 2)
    compatible = np.asarray(compatible, bool)
    m, c = compatible.shape
    if m == 0 or c == 0:
        return JCBBResult(np.full(m, -1, dtype=np.intp), 0, 0.0, 0, True)
    S_pred = np.asarray(S_pred, float)
    R = np.asarray(R, float)
    zhat = np.asarray(zhat, float).reshape(-1, 2)
    thr_arr, thr = _joint_thresholds(confidence, m)

    if max_nodes >= m + 1 and compatible.any(axis=1).all() and is_one_to_one(compatible):
        feats = compatible.argmax(axis=1)
        prefix = _prefix_d2(z, zhat, S_pred, R, np.arange(m)[None, :], feats[None, :])
        if prefix is not None and (prefix[0] <= thr_arr).all():
            return JCBBResult(feats.astype(np.intp), m, float(prefix[0, -1]), m + 1, True)
    nu_all = innovations(z, zhat)

    if ic_d2 is None:
        ic_d2 = individual_d2(z, zhat, S_pred, R)
    # Trying the most likely pairing first finds a good "best" early, which is what makes the bound bite.
    cands = _ordered_candidates(compatible, ic_d2)
    # Per (observation, feature) scalars as Python floats: the tree is walked in Python, where
    # indexing a list is much cheaper than indexing an array.
    nu0, nu1 = nu_all[..., 0].tolist(), nu_all[..., 1].tolist()
    r00, r10, r11 = float(R[0, 0]), float(R[1, 0]), float(R[1, 1])
    # Level h state, A[h] = [Sc | E]: Sc = S_pred conditioned on the first h pairings (2c x 2c) and
    # E = the conditional mean shift of every predicted observation (column 2c); ``diag[h]`` holds
    # Sc's 2x2 diagonal blocks and E as lists.
    w = 2 * c + 1
    A = np.zeros((m + 1, 2 * c, w))
    A[0, :, :2 * c] = S_pred
    k2 = 2 * np.arange(c) * w
    diag_idx = np.concatenate([k2 + 2 * np.arange(c), k2 + 2 * np.arange(c) + 1, k2 + w + 2 * np.arange(c) + 1,
                               k2 + 2 * c, k2 + w + 2 * c])
    diag = [None] * (m + 1)

    def _lists(h):
        d = A[h].ravel().take(diag_idx).tolist()
        diag[h] = (d[:c], d[c:2 * c], d[2 * c:3 * c], d[3 * c:4 * c], d[4 * c:])

    _lists(0)
    cur = [-1] * m
    used = [False] * c
    state = [0, 0.0, list(cur), 0, True]  # n, d2, assoc, nodes, complete

    def rec(i: int, h: int, d2: float) -> None:
        state[3] += 1
        if i == m or state[3] > max_nodes:
            if i < m:
                state[4] = False
            if h > state[0] or (h == state[0] and d2 < state[1]):
                state[0], state[1], state[2] = h, d2, list(cur)
            return
        remaining = m - i
        bound = h + remaining
        if bound > state[0] or (bound == state[0] and d2 < state[1]):
            s00, s01, s11, e0s, e1s = diag[h]
            n0, n1 = nu0[i], nu1[i]
            t_h = thr[h]
            for j in cands[i]:
                if used[j]:
                    continue
                a = s00[j] + r00
                if a <= 0.0:
                    continue
                l11 = math.sqrt(a)
                l21 = (s01[j] + r10) / l11
                dd = s11[j] + r11 - l21 * l21
                if dd <= 0.0:
                    continue
                l22 = math.sqrt(dd)
                t1 = (n0[j] - e0s[j]) / l11
                t2 = (n1[j] - e1s[j] - l21 * t1) / l22
                d2n = d2 + t1 * t1 + t2 * t2
                if d2n > t_h or not (bound > state[0] or (bound == state[0] and d2n < state[1])):
                    continue
                # Condition on the pairing: with L = [[l11, 0], [l21, l22]] the factor of its innovation
                # covariance, mn = L^-1 Sc[h][j rows] and Sc[h+1] = Sc[h] - mn^T mn.
                # (Appending -t to mn makes the same product update E: E[h+1] = E[h] + mn^T t.)
                i11, i22 = 1.0 / l11, 1.0 / l22
                mn = np.dot(((i11, 0.0), (-l21 * i11 * i22, i22)), A[h, 2 * j:2 * j + 2])
                mn[:, -1] = (-t1, -t2)
                np.subtract(A[h], mn[:, :-1].T @ mn, out=A[h + 1])
                _lists(h + 1)
                cur[i] = j
                used[j] = True
                rec(i + 1, h + 1, d2n)
                used[j] = False
                cur[i] = -1
        if bound - 1 > state[0] or (bound - 1 == state[0] and d2 < state[1]):
            rec(i + 1, h, d2)

    rec(0, 0, 0.0)
    return JCBBResult(np.asarray(state[2], dtype=np.intp), int(state[0]), float(state[1]), int(state[3]),
                      bool(state[4]))


def is_one_to_one(compatible) -> bool:
    """Whether every observation (row) has at most one allowed feature and every feature (column)
    at most one allowed observation: then no choice of feature is left, only which to pair."""
    compatible = np.asarray(compatible, bool)
    return compatible.size > 0 and compatible.sum(axis=1).max() <= 1 and compatible.sum(axis=0).max() <= 1


@lru_cache(maxsize=256)
def _joint_thresholds(confidence: float, m: int):
    """chi-square gates of hypotheses with 1..m pairings (2h dof), as an array and a list."""
    thr = [chi2_threshold(confidence, 2 * h) for h in range(1, m + 1)]
    arr = np.array(thr)
    arr.flags.writeable = False
    return arr, thr


def joint_gates(confidence: float, m: int) -> np.ndarray:
    """(m,) joint-compatibility gates of hypotheses with 1..m pairings (chi-square, 2h dof), read-only."""
    return _joint_thresholds(confidence, m)[0]


def jcbb_few_nulls(z, zhat, S_pred, R, compatible, confidence: float = 0.95, ic_d2=None,
                   max_nulls: int = 1, max_hypotheses: int = 64):
    """JCBB's answer found by scoring whole hypotheses, when it pairs all but ``max_nulls`` of the
    observations that have a candidate; ``None`` when it does not (or the hypotheses are too many):
    then the tree search (``jcbb``) decides.

    JCBB returns the admissible hypothesis (every pairing allowed, no feature twice, every prefix
    ending in a pairing jointly compatible) with the most pairings, then the smallest joint distance
    (see ``jcbb``). Let m' be the number of observations with at least one allowed feature. Level
    L = 0, 1, ..., ``max_nulls`` holds the injective hypotheses that pair all but L of them. If some
    hypothesis of level L is admissible and none of a lower level is, the answer is the admissible
    one of level L with the smallest distance. Each level is scored in one batch (stacked innovation
    covariances, Cholesky-factorised together; a hypothesis' prefix distances are the running sums
    of its whitened innovation). On the office scans this settles the common cases at a fraction of
    the tree's cost: the one-to-one scan, the one whose full hypothesis fails a prefix test by
    chance (about 1 scan in 8 at the 95% gate), and the scan with a twin feature or two (door jambs).

    Returns ``(result, scores)``: ``scores`` maps the tuple ``assoc`` of every hypothesis scored at the
    answer's level to its joint distance (for ``drop_ambiguous``); ``result.nodes`` counts the
    hypotheses scored. Distances agree with the search's to rounding; exact ties go to the first
    hypothesis enumerated, which need not be the tree's first. There is no node limit: where a
    ``max_nodes`` would have stopped ``jcbb`` early, this gives the complete search's answer.
    ``tests/test_slam_speed_equivalence.py`` checks it against ``jcbb_reference`` and the exhaustive
    search.
    """
    z = np.asarray(z, float).reshape(-1, 2)
    compatible = np.asarray(compatible, bool)
    m, c = compatible.shape
    live = np.flatnonzero(compatible.any(axis=1)) if m and c else np.zeros(0, np.intp)
    if len(live) == 0:
        return JCBBResult(np.full(m, -1, dtype=np.intp), 0, 0.0, 1, True), {(-1,) * m: 0.0}
    zhat = np.asarray(zhat, float).reshape(-1, 2)
    S_pred = np.asarray(S_pred, float)
    R = np.asarray(R, float)
    thr, _ = _joint_thresholds(confidence, m)
    one_to_one = is_one_to_one(compatible)
    if one_to_one:
        # No choice of feature: level 0 is the full hypothesis; level 1 (appended below) drops one.
        full = np.where(compatible.any(axis=1), compatible.argmax(axis=1), -1)[None, :]
        levels = [full]
    else:
        if ic_d2 is None:
            ic_d2 = individual_d2(z, zhat, S_pred, R)
        cands = _ordered_candidates(compatible, ic_d2)
        levels = (_hypotheses(cands, live.tolist(), nulls, max_hypotheses)
                  for nulls in range(min(max_nulls, len(live) - 1) + 1))
    scored = 0
    for H in levels:
        if H is None:
            return None
        if len(H) == 0:
            continue
        scored += len(H)
        mask = H >= 0
        h = int(mask[0].sum())
        prefix = _prefix_d2(z, zhat, S_pred, R, np.nonzero(mask)[1].reshape(len(H), h), H[mask].reshape(len(H), h))
        if prefix is None:
            return None
        fail = prefix > thr[:h]
        ok = ~fail.any(axis=1)
        if ok.any():
            d2 = prefix[:, -1]
            best = int(np.flatnonzero(ok)[np.argmin(d2[ok])])
            scores = dict(zip(map(tuple, H.tolist()), d2.tolist()))
            return JCBBResult(H[best].copy(), h, float(d2[best]), scored, True), scores
        if one_to_one and len(levels) == 1 and max_nulls >= 1 and len(live) > 1:
            # Dropping an observation after the full hypothesis' first failing prefix leaves that
            # prefix as it was: only those up to it can make an admissible hypothesis.
            drop = live[:int(fail[0].argmax()) + 1]
            H1 = np.repeat(full, len(drop), axis=0)
            H1[np.arange(len(drop)), drop] = -1
            levels.append(H1)
    return None


def _ordered_candidates(compatible, ic_d2) -> list:
    """Per observation, its allowed features as a list, most likely (smallest individual distance)
    first: the order in which the search tries them, which finds a good bound early."""
    m = compatible.shape[0]
    cands = [[] for _ in range(m)]
    ii, jj = np.nonzero(compatible)
    for i, j, v in zip(ii.tolist(), jj.tolist(), np.asarray(ic_d2)[ii, jj].tolist()):
        cands[i].append((v, j))
    return [[j for _, j in sorted(ci, key=lambda t: t[0])] if len(ci) > 1 else [ci[0][1]] if ci else []
            for ci in cands]


def _hypotheses(cands, live, nulls: int, limit: int):
    """(K, m) injective hypotheses (-1 = null) pairing all ``live`` observations but ``nulls`` of them;
    None if there would be more than ``limit``."""
    m = len(cands)
    total = 0
    for dropped in itertools.combinations(live, nulls):
        k = 1
        for i in live:
            if i not in dropped:
                k *= len(cands[i])
        total += k
        if total > limit:
            return None
    out = []
    for dropped in itertools.combinations(live, nulls):
        choices = [[-1] if (i in dropped or not cands[i]) else cands[i] for i in range(m)]
        for combo in itertools.product(*choices):
            paired = [j for j in combo if j >= 0]
            if len(set(paired)) == len(paired):
                out.append(combo)
    return np.array(out, dtype=np.intp).reshape(-1, m)


def _prefix_d2(z, zhat, S_pred, R, obs, feats):
    """(K, h) prefix joint distances of K hypotheses with h pairings each (observation ``obs[k]``
    (K, h) with feature ``feats[k]``, in observation order): column i is the distance of the first
    i + 1 pairings. None if an innovation covariance is not positive definite."""
    K, h = feats.shape
    nu = z[obs] - zhat[feats]
    nu[..., 1] = wrap_angle(nu[..., 1])
    rows = np.empty((K, 2 * h), dtype=np.intp)
    rows[:, 0::2] = 2 * feats
    rows[:, 1::2] = 2 * feats + 1
    if K == 1:
        # One hypothesis (the usual one-to-one scan): LAPACK directly, without the batch machinery.
        r = rows[0]
        S = S_pred[r][:, r]
        S += repeated_block_diag(h, R)
        L, info = _dpotrf(S, lower=1, clean=1)
        if info != 0 or not (L.diagonal() > 0.0).all():
            return None
        w, info = _dtrtrs(L, nu.ravel(), lower=1)
        if info != 0:
            return None
        w = w[None, :]
    else:
        S = S_pred[rows[:, :, None], rows[:, None, :]]
        S += repeated_block_diag(h, R)
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            return None
        w = np.linalg.solve(L, nu.reshape(K, 2 * h, 1))[..., 0]
    w2 = w * w
    return np.cumsum(w2[:, 0::2] + w2[:, 1::2], axis=1)


def jcbb_reference(z, zhat, S_pred, R, compatible, confidence: float = 0.95, max_nodes: int = 50_000,
         ic_d2=None) -> JCBBResult:
    """Straightforward JCBB (Neira & Tardos 2001), kept as the reference that ``jcbb`` is tested against.

    ``compatible`` (m, c) bool: pairings allowed by the unary and individual tests. Observations are
    processed in the given order; a hypothesis is admissible when every pairing is allowed, no feature
    is used twice, and every prefix of it that ends with a pairing is jointly compatible (the pruning
    rule of the algorithm). Among admissible hypotheses the result has the most pairings and, among
    those, the smallest joint Mahalanobis distance. Joint distances are extended incrementally: adding
    a pairing appends a 2-row block to the Cholesky factor of the hypothesis' innovation covariance,
    O(h^2) instead of refactorising O(h^3).
    """
    z = np.asarray(z, float).reshape(-1, 2)
    compatible = np.asarray(compatible, bool)
    m, c = compatible.shape
    if m == 0 or c == 0:
        return JCBBResult(np.full(m, -1, dtype=np.intp), 0, 0.0, 0, True)
    S_pred = np.asarray(S_pred, float)
    R = np.asarray(R, float)
    nu_all = innovations(z, zhat)
    if ic_d2 is None:
        ic_d2 = individual_d2(z, zhat, S_pred, R)
    # Trying the most likely pairing first finds a good "best" early, which is what makes the bound bite.
    cands = [np.flatnonzero(compatible[i])[np.argsort(ic_d2[i, compatible[i]], kind="stable")] for i in range(m)]
    thr = np.array([chi2_threshold(confidence, 2 * h) for h in range(1, m + 1)])
    # Linv is the inverse of the Cholesky factor of the current hypothesis' innovation covariance;
    # keeping the inverse (not the factor) turns each extension into small matrix products, which
    # for these tiny blocks is much cheaper than calling a triangular solver per node.
    Linv = np.zeros((2 * m, 2 * m))
    w = np.zeros(2 * m)
    rows = np.zeros(2 * m, dtype=np.intp)
    cur = np.full(m, -1, dtype=np.intp)
    used = np.zeros(c, dtype=bool)
    state = {"n": 0, "d2": 0.0, "assoc": cur.copy(), "nodes": 0, "complete": True}

    def better(n_possible, d2):
        return n_possible > state["n"] or (n_possible == state["n"] and d2 < state["d2"])

    def rec(i: int, h: int, d2: float) -> None:
        state["nodes"] += 1
        if i == m or state["nodes"] > max_nodes:
            if i < m:
                state["complete"] = False
            if better(h, d2):
                state["n"], state["d2"], state["assoc"] = h, d2, cur.copy()
            return
        remaining = m - i
        r0 = 2 * h
        if better(h + remaining, d2):
            Li = Linv[:r0, :r0]
            for j in cands[i]:
                if used[j]:
                    continue
                C = S_pred[2 * j:2 * j + 2, 2 * j:2 * j + 2] + R
                nu = nu_all[i, j]
                if h > 0:
                    y = Li @ S_pred[rows[:r0], 2 * j:2 * j + 2]  # L^-1 B
                    sc = C - y.T @ y  # Schur complement: covariance of the new innovation given H
                    e = nu - y.T @ w[:r0]
                else:
                    y = None
                    sc = C
                    e = nu
                a = sc[0, 0]
                if a <= 0.0:
                    continue
                l11 = np.sqrt(a)
                l21 = sc[1, 0] / l11
                dd = sc[1, 1] - l21 * l21
                if dd <= 0.0:
                    continue
                l22 = np.sqrt(dd)
                t1 = e[0] / l11
                t2 = (e[1] - l21 * t1) / l22
                d2n = d2 + t1 * t1 + t2 * t2
                if d2n > thr[h] or not better(h + remaining, d2n):
                    continue
                # inverse of the 2x2 lower factor [[l11, 0], [l21, l22]]
                i11, i22 = 1.0 / l11, 1.0 / l22
                i21 = -l21 * i11 * i22
                Linv[r0, r0], Linv[r0, r0 + 1], Linv[r0 + 1, r0], Linv[r0 + 1, r0 + 1] = i11, 0.0, i21, i22
                if y is not None:
                    Ls_inv = Linv[r0:r0 + 2, r0:r0 + 2]
                    Linv[r0:r0 + 2, :r0] = -Ls_inv @ (y.T @ Li)
                w[r0], w[r0 + 1] = t1, t2
                rows[r0], rows[r0 + 1] = 2 * j, 2 * j + 1
                cur[i] = j
                used[j] = True
                rec(i + 1, h + 1, d2n)
                used[j] = False
                cur[i] = -1
        if better(h + remaining - 1, d2):
            rec(i + 1, h, d2)

    rec(0, 0, 0.0)
    return JCBBResult(state["assoc"], int(state["n"]), float(state["d2"]), int(state["nodes"]), bool(state["complete"]))


def exhaustive_jc(z, zhat, S_pred, R, compatible, confidence: float = 0.95) -> JCBBResult:
    """Reference for tests: enumerate every injective hypothesis (with nulls) and apply the JCBB
    admissibility rule with direct, non-incremental joint distances. Exponential: tiny inputs only."""
    compatible = np.asarray(compatible, bool)
    m, c = compatible.shape
    best = (0, 0.0, np.full(m, -1, dtype=np.intp))
    count = 0
    for combo in itertools.product(range(-1, c), repeat=m):
        count += 1
        a = np.array(combo, dtype=np.intp)
        paired = a[a >= 0]
        if len(set(paired.tolist())) != len(paired):
            continue
        if any(a[i] >= 0 and not compatible[i, a[i]] for i in range(m)):
            continue
        ok = True
        prefix = np.full(m, -1, dtype=np.intp)
        for i in range(m):
            if a[i] >= 0:
                prefix[i] = a[i]
                if not joint_test(z, zhat, S_pred, R, prefix, confidence):
                    ok = False
                    break
        if not ok:
            continue
        h = len(paired)
        d2 = joint_d2(z, zhat, S_pred, R, a)
        if h > best[0] or (h == best[0] and d2 < best[1]):
            best = (h, d2, a)
    return JCBBResult(best[2], best[0], best[1], count, True)


# ---------------------------------------------------------------------------- baselines
def nearest_neighbour(ic_d2, compatible) -> np.ndarray:
    """Nearest-neighbour baseline: each observation takes its closest (Mahalanobis) compatible feature,
    closest pairs first so that a feature is used at most once. No joint test."""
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
