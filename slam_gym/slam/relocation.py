"""Relocation by random-sampling "guess and proof" (Kahn & Mazor 2002, section III-C), built on the unary / binary / joint-compatibility tests of Neira & Tardos (2001) and
in the spirit of RANSAC (Fischler & Bolles 1981).

Guess: from a random subset of p observations, pairs of observations are matched to pairs of map
features *anywhere in the map* using only pose-free constraints: the unary test on bar length and the
binary test on the distance between the two points. Each surviving pair of pairings fixes a candidate
pose (two points determine a 2D rigid transform); the bar angles, which are relative to the heading,
are checked under that pose. Candidates are scored cheaply by how many of the observations land on a
compatible feature (a k-d tree query).
Proof: the best few distinct candidates are refined by least squares on their supporting
pairings and proved by JCBB over all observations, with the hypothesis pose given a loose covariance
and the map's own covariance. A candidate is accepted when its jointly compatible support is large
enough in absolute and relative terms and clearly beats every other distinct candidate (otherwise
the situation is ambiguous and the search continues on later scans).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from slam_gym.angles import wrap_angle, wrap_half

from .association import chi2_threshold, individual_test, point_distance_var, unary_test
from .config import RelocationConfig, SensorModel
from .geometry import observe_points, polar_to_local, rigid_fit
from .jcbb import jcbb
from . import sensor_noise


@dataclass(frozen=True)
class RelocationResult:
    success: bool
    pose: np.ndarray
    pose_cov: np.ndarray
    assoc: np.ndarray  # (m,) map index or -1
    support: int
    second_support: int
    n_hypotheses: int


class MapIndex:
    """Pose-free view of the map, built once and reused while the robot is lost (the map is frozen).

    ``P_ff`` (2k x 2k) is the joint covariance of the first k features (the filter's); the other
    n - k, if ``extra_covs`` ((n - k, 2, 2)) is given, are uncorrelated with everything (the archive
    of forgotten features): only their own 2x2 blocks are stored, so the index costs O(n^2) scalars
    (the pairwise distances ``D`` and their variances ``Dvar``), not a dense (2n)^2 covariance.
    Those two tables are computed on first use: an index kept in case it is needed (the thin-scan
    watch's, ``thin_watch``) and never searched costs only the copy of its inputs.
    """

    def __init__(self, means, P_ff, bar_angle, bar_angle_var, bar_length, bar_length_var, extra_covs=None):
        self.means = np.asarray(means, float).reshape(-1, 2)
        n = len(self.means)
        extra = np.zeros((0, 2, 2)) if extra_covs is None else np.asarray(extra_covs, float).reshape(-1, 2, 2)
        k = n - len(extra)
        self.n_joint = k
        self.P_ff = np.asarray(P_ff, float).reshape(2 * k, 2 * k)
        self.bar_angle = np.asarray(bar_angle, float)
        self.bar_angle_var = np.asarray(bar_angle_var, float)
        self.bar_length = np.asarray(bar_length, float)
        self.bar_length_var = np.asarray(bar_length_var, float)
        P4 = self.P_ff.reshape(k, 2, k, 2)
        ar = np.arange(k)
        self.covs = np.concatenate([P4[ar, :, ar, :], extra])
        self.pos_var = 0.5 * np.trace(self.covs, axis1=1, axis2=2)

    @cached_property
    def tree(self) -> cKDTree | None:
        """k-d tree of ``means`` (None for an empty map)."""
        return cKDTree(self.means) if len(self.means) else None

    @property
    def D(self) -> np.ndarray:
        """(n, n) distance of every feature pair."""
        return self._pair_tables[0]

    @property
    def Dvar(self) -> np.ndarray:
        """(n, n) first-order variance of each distance in ``D``."""
        return self._pair_tables[1]

    @cached_property
    def _pair_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """Distance of every feature pair and its first-order variance u^T (C_j + C_l - C_jl - C_lj) u
        (u the unit vector between them; ``association.point_distance_var``), entry by entry in
        (n, n) arrays: no (n, n, 2, 2) stack of cross blocks is formed."""
        if not len(self.means):
            return np.zeros((0, 0)), np.zeros((0, 0))
        k = self.n_joint
        P4 = self.P_ff.reshape(k, 2, k, 2)
        d = self.means[None, :, :] - self.means[:, None, :]
        r = np.sqrt(np.maximum(np.einsum("jli,jli->jl", d, d), 1e-18))
        u0, u1 = d[..., 0] / r, d[..., 1] / r
        uu00, uu01, uu11 = u0 * u0, 2.0 * u0 * u1, u1 * u1

        def quad(c00, c01, c11):
            return uu00 * c00 + uu01 * c01 + uu11 * c11

        C = self.covs
        own = quad(C[:, None, 0, 0], C[:, None, 0, 1], C[:, None, 1, 1])
        var = own + own.T  # u is odd in (j, l), so u^T C u is the same for both orders
        if k:
            # u^T C_jl u = u^T C_lj u: the cross term counts twice.
            var[:k, :k] -= 2.0 * (uu00[:k, :k] * P4[:, 0, :, 0] + 0.5 * uu01[:k, :k] * (P4[:, 0, :, 1] + P4[:, 1, :, 0])
                                  + uu11[:k, :k] * P4[:, 1, :, 1])
        return r, var

    def joint_cov(self, idx) -> np.ndarray:
        """Joint covariance (2c x 2c) of features ``idx`` (c,)."""
        idx = np.asarray(idx, dtype=np.intp)
        c = len(idx)
        out = np.zeros((c, 2, c, 2))
        joint = np.flatnonzero(idx < self.n_joint)
        if len(joint):
            rows = np.stack([2 * idx[joint], 2 * idx[joint] + 1], axis=1).ravel()
            block = self.P_ff[np.ix_(rows, rows)].reshape(len(joint), 2, len(joint), 2)
            out[np.ix_(joint, [0, 1], joint, [0, 1])] = block
        rest = np.flatnonzero(idx >= self.n_joint)
        out[rest, :, rest, :] = self.covs[idx[rest]]
        return out.reshape(2 * c, 2 * c)

    def __len__(self) -> int:
        return len(self.means)


def _fail(m, n_hyp=0, support=0, second=0) -> RelocationResult:
    return RelocationResult(False, np.full(3, np.nan), np.full((3, 3), np.nan), np.full(m, -1, dtype=np.intp),
                            support, second, n_hyp)


def prove(pose, z, attrs, R, index: MapIndex, sensor: SensorModel, params: RelocationConfig):
    """JCBB of all observations against the map features near ``pose`` (loose pose covariance);
    ``R`` (2, 2) or (m, 2, 2)."""
    m = len(z)
    P_h = np.diag(np.square(params.proof_pose_std))
    radius = float(np.max(z[:, 0])) + 3.0 * max(params.proof_pose_std[0], params.proof_pose_std[1]) + 0.5
    near = np.asarray(index.tree.query_ball_point(pose[:2], radius), dtype=np.intp)
    if len(near) == 0:
        return np.full(m, -1, dtype=np.intp), 0
    near.sort()
    zhat, Hr, Hf = observe_points(pose, index.means[near])
    c = len(near)
    Hr2 = Hr.reshape(2 * c, 3)
    Pf = index.joint_cov(near).reshape(c, 2, c, 2)
    # H_f P_ff H_f^T block by block (H_f is block diagonal), plus the pose term.
    S = Hr2 @ P_h @ Hr2.T + np.einsum("aij,ajbk,blk->aibl", Hf, Pf, Hf).reshape(2 * c, 2 * c)
    S = 0.5 * (S + S.T)
    ic_d2, ic_ok = individual_test(z, zhat, S, R, params.confidence)
    un = unary_test(attrs, index.bar_angle[near] - pose[2], index.bar_angle_var[near], index.bar_length[near],
                    index.bar_length_var[near], sensor.sigma_bar_angle, sensor.sigma_bar_length,
                    sensor.bar_min_length, params.confidence, angle_var_extra=P_h[2, 2])
    ok = ic_ok & un
    order = np.argsort(ok.sum(axis=1), kind="stable")  # fewest candidates first: the bound bites early
    res = jcbb(z[order], zhat, S, sensor_noise.rows(R, order), ok[order], params.confidence, params.max_nodes,
               ic_d2[order])
    a = np.full(m, -1, dtype=np.intp)
    a[order] = res.assoc
    assoc = np.where(a >= 0, near[np.maximum(a, 0)], -1)
    return assoc, res.n_pairs


def _guesses(pts, C_obs, var_obs, attrs, len_ok, index: MapIndex, sensor: SensorModel, params: RelocationConfig,
             rng: np.random.Generator, need: int) -> tuple[list, int]:
    """The guess stage of ``relocate``: poses from random observation pairs matched to map feature
    pairs (bar length, pairwise distance, bar angles), scored cheaply on all observations, the best
    refitted and re-scored; returns up to ``n_proofs`` distinct poses to prove, and the number of
    hypotheses formed."""
    m, n = len(pts), len(index)
    thr1 = chi2_threshold(params.confidence, 1)
    gate2 = chi2_threshold(params.confidence, 2)
    # ---------------- guess
    guess = rng.choice(m, size=min(params.sample_size, m), replace=False)
    pairs = [(i, k) for a, i in enumerate(guess) for k in guess[a + 1:]
             if np.hypot(*(pts[i] - pts[k])) >= params.min_pair_distance]
    rng.shuffle(pairs)
    pairs = pairs[:params.max_pairs]
    th_l, t_l, sth_l, st_l, mid_l = [], [], [], [], []
    eye = np.eye(n, dtype=bool)
    for i, k in pairs:
        d_o, v_o = point_distance_var(pts[i], pts[k], C_obs[i], C_obs[k])
        mask = len_ok[i][:, None] & len_ok[k][None, :] & ~eye
        mask &= (d_o - index.D) ** 2 <= thr1 * (v_o + index.Dvar)
        j, l = np.nonzero(mask)
        if len(j) == 0:
            continue
        dl = index.means[l] - index.means[j]
        do = pts[k] - pts[i]
        th = wrap_angle(np.arctan2(dl[:, 1], dl[:, 0]) - np.arctan2(do[1], do[0]))
        # Bars are relative to the heading: under each hypothesis they must agree with the map.
        ok = np.ones(len(j), bool)
        for o, f in ((i, j), (k, l)):
            informative = (attrs[o, 1] >= sensor.bar_min_length) & (index.bar_length[f] >= sensor.bar_min_length)
            nu = wrap_half(attrs[o, 0] - (index.bar_angle[f] - th))
            s = sensor.sigma_bar_angle**2 + index.bar_angle_var[f]
            ok &= ~informative | (nu * nu <= thr1 * s)
        j, l, th = j[ok], l[ok], th[ok]
        if len(j) == 0:
            continue
        c, s = np.cos(th), np.sin(th)
        mid_o = 0.5 * (pts[i] + pts[k])
        mid_m = 0.5 * (index.means[j] + index.means[l])
        t = mid_m - np.stack([c * mid_o[0] - s * mid_o[1], s * mid_o[0] + c * mid_o[1]], axis=1)
        vpt = var_obs[i] + var_obs[k] + index.pos_var[j] + index.pos_var[l]
        th_l.append(th)
        t_l.append(t)
        sth_l.append(vpt / max(d_o**2, 1e-6))
        st_l.append(vpt / 4.0)
        mid_l.append(np.broadcast_to(mid_o, (len(j), 2)))
    if not th_l:
        return [], 0
    th = np.concatenate(th_l)
    t = np.concatenate(t_l)
    vth = np.concatenate(sth_l)
    vt = np.concatenate(st_l)
    mid = np.concatenate(mid_l)
    n_hyp = len(th)
    if n_hyp > params.max_hypotheses:
        sel = rng.choice(n_hyp, size=params.max_hypotheses, replace=False)
        th, t, vth, vt, mid = th[sel], t[sel], vth[sel], vt[sel], mid[sel]

    # ---------------- cheap scoring of every hypothesis
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    wx = c * pts[None, :, 0] - s * pts[None, :, 1] + t[:, 0:1]
    wy = s * pts[None, :, 0] + c * pts[None, :, 1] + t[:, 1:2]
    W = np.stack([wx, wy], axis=-1)  # (H, m, 2)
    lever2 = np.sum((pts[None, :, :] - mid[:, None, :]) ** 2, axis=-1)
    var = var_obs[None, :] + vt[:, None] + lever2 * vth[:, None]
    dist, nn = index.tree.query(W.reshape(-1, 2), k=1)
    dist = dist.reshape(W.shape[:2])
    nn = nn.reshape(W.shape[:2])
    var = var + index.pos_var[nn]
    inl = (dist**2 <= gate2 * var) & len_ok[np.arange(m)[None, :], nn]
    support = inl.sum(axis=1)

    # ---------------- refine the most promising: a 2-point pose has a poor heading when the two points
    # are close, which can hide the true hypothesis behind a lucky wrong one; a least-squares refit on
    # each candidate's own inliers, re-scored, puts them on an equal footing before the proofs.
    order = np.argsort(-support, kind="stable")[:params.n_refine]
    order = order[support[order] >= need]
    refined = []
    for h in order:
        sel = inl[h]
        pose = rigid_fit(pts[sel], index.means[nn[h, sel]]) if sel.sum() >= 2 else np.array([*t[h], th[h]])
        c1, s1 = np.cos(pose[2]), np.sin(pose[2])
        Wr = np.stack([c1 * pts[:, 0] - s1 * pts[:, 1] + pose[0], s1 * pts[:, 0] + c1 * pts[:, 1] + pose[1]], axis=1)
        d_r, nn_r = index.tree.query(Wr, k=1)
        ok_r = (d_r**2 <= gate2 * (2.0 * var_obs + 2.0 * index.pos_var[nn_r] + 1e-4)) & len_ok[np.arange(m), nn_r]
        refined.append((int(ok_r.sum()), pose))
    refined.sort(key=lambda r: -r[0])
    chosen = []
    for sup, pose in refined:
        if sup < need or len(chosen) >= params.n_proofs:
            break
        if any(_near(pose, q) for q in chosen):
            continue
        chosen.append(pose)
    return chosen, n_hyp


def _near(a, b) -> bool:
    """Two poses are one place: within 0.5 m and 0.3 rad."""
    return bool(np.hypot(*(a[:2] - b[:2])) < 0.5 and abs(wrap_angle(a[2] - b[2])) < 0.3)


def relocate(z, attrs, R, index: MapIndex, sensor: SensorModel, params: RelocationConfig,
             rng: np.random.Generator, prior=None) -> RelocationResult:
    """One guess-and-proof attempt on one scan. Never touches the map.

    ``prior`` (optional pose): the filter's own dead-reckoned belief, proved alongside the sampled
    guesses. A robot that lost track without being moved (through a doorway into a room its map does
    not hold) is then found where it believes it is as soon as it sees mapped features again, and a
    look-alike elsewhere has to beat that place by the ambiguity margin."""
    z = np.asarray(z, float).reshape(-1, 2)
    attrs = np.asarray(attrs, float).reshape(-1, 2)
    m, n = len(z), len(index)
    need = max(params.min_support, 2)
    if m < need or n < need:
        return _fail(m)
    R = np.asarray(R, float)
    pts, J = polar_to_local(z)
    C_obs = J @ R @ J.transpose(0, 2, 1)
    var_obs = 0.5 * np.trace(C_obs, axis1=1, axis2=2)
    # Unary test that needs no pose: the bar length.
    s_l = sensor.sigma_bar_length**2 + index.bar_length_var[None, :]
    len_ok = (attrs[:, 1:2] - index.bar_length[None, :]) ** 2 / s_l <= chi2_threshold(params.confidence, 1)
    chosen, n_hyp = _guesses(pts, C_obs, var_obs, attrs, len_ok, index, sensor, params, rng, need)
    if prior is not None and not any(_near(prior, q) for q in chosen):
        chosen.append(np.asarray(prior, float))
    proved = []
    for pose in chosen:
        assoc, sup = prove(pose, z, attrs, R, index, sensor, params)
        if sup >= 2:
            paired = assoc >= 0
            pose = rigid_fit(pts[paired], index.means[assoc[paired]])
            assoc, sup = prove(pose, z, attrs, R, index, sensor, params)
        proved.append((sup, pose, assoc))
    if not proved:
        return _fail(m, n_hyp)
    proved.sort(key=lambda p: -p[0])
    best_sup, best_pose, best_assoc = proved[0]
    second = 0
    for sup, pose, _ in proved[1:]:
        if not _near(pose, best_pose):
            second = max(second, sup)
    ok = (best_sup >= need and best_sup >= params.min_inlier_fraction * m
          and best_sup - second >= params.ambiguity_margin)
    if not ok:
        return _fail(m, n_hyp, best_sup, second)
    return RelocationResult(True, best_pose, np.diag(np.square(params.pose_std)), best_assoc, best_sup, second, n_hyp)


def relocate_known(z, known_assoc, index: MapIndex, params: RelocationConfig) -> RelocationResult:
    """With simulator identities (association="known") relocation is trivial: fit the pose to the
    identified features (the paper's remark that ids make the relocation problem trivial)."""
    z = np.asarray(z, float).reshape(-1, 2)
    m = len(z)
    paired = np.asarray(known_assoc) >= 0
    if paired.sum() < 2:
        return _fail(m)
    pts, _ = polar_to_local(z)
    pose = rigid_fit(pts[paired], index.means[np.asarray(known_assoc)[paired]])
    return RelocationResult(True, pose, np.diag(np.square(params.pose_std)), np.asarray(known_assoc, dtype=np.intp),
                            int(paired.sum()), 0, 1)
