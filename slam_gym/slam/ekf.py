"""EKF over [robot pose, point features] (Kahn & Mazor 2002, section II: "linearized stochastic
mapping"; the standard formulation is Smith, Self & Cheeseman 1990 and Dissanayake et al. 2001).

State x = [x, y, theta, f1x, f1y, f2x, f2y, ...], covariance P (dense, symmetric PSD).

Cost per call, with N = 3 + 2n the state size and k the number of observations in a batch:
- ``predict``: O(n). Odometry only moves the pose, so only the 3 pose rows/columns change.
- ``update``: O(N k^2) to form P H^T (H has non-zeros only in the pose and the k observed features,
  so P H^T is a product with the 3 + 2k affected columns, never a dense N x N by N x 2k one), plus the
  unavoidable O(N^2 k) rank-2k covariance correction; with ``invariant`` an O(N^2) rank-2
  re-expression of the covariance at the corrected estimate.
- ``add_features``: O(N^2) copy into the grown matrix (cross-covariances are exact, not zeroed).
- ``remove_features``: marginalisation of a Gaussian = deleting the rows/columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs, dtrtri

from slam_gym import se2
from slam_gym.angles import wrap_angle

from .geometry import observe_points, polar_to_world, range_bearing
from .sensor_noise import block_diag_stack, block_diagonal, repeated_block_diag


def _feature_cols(idx) -> np.ndarray:
    idx = np.asarray(idx, dtype=np.intp)
    cols = np.empty(2 * len(idx), dtype=np.intp)
    cols[0::2] = 3 + 2 * idx
    cols[1::2] = 4 + 2 * idx
    return cols


_POSE_COLS = np.arange(3)
_XY = np.array([3, 4])


def _state_cols(idx) -> np.ndarray:
    """State columns touched by observing features ``idx``: the pose, then each feature's x, y."""
    idx = np.asarray(idx, dtype=np.intp)
    return np.concatenate((_POSE_COLS, (2 * idx[:, None] + _XY).ravel()))


def _diag_blocks(A: np.ndarray, offset: int, k: int) -> np.ndarray:
    """(k, 2, 2) view of the 2x2 blocks on the diagonal of C-contiguous A, starting at
    A[offset_row, offset_row + ...] given as a flat element ``offset``; writes go through to A."""
    if k == 0:
        return np.zeros((0, 2, 2), dtype=A.dtype)
    w = A.shape[1]
    it = A.itemsize
    return np.ndarray((k, 2, 2), dtype=A.dtype, buffer=A, offset=offset * it,
                      strides=((2 * w + 2) * it, w * it, it))


@dataclass(frozen=True, eq=False)
class PreparedUpdate:
    """A factorised batch update (``FeatureEKF.prepare_update``), valid until the state changes."""

    idx: np.ndarray  # (k,) observed features
    R: np.ndarray  # sensor noise, (2, 2) or (k, 2, 2) (``sensor_noise``)
    cols: np.ndarray  # (3 + 2k,) state columns the observations touch
    Hs: np.ndarray  # (2k, 3 + 2k) Jacobian on those columns
    PHt: np.ndarray  # (N, 2k) P H^T
    Linv: np.ndarray  # (2k, 2k) inverse Cholesky factor of S
    W: np.ndarray  # (N, 2k) P H^T L^-T
    v: np.ndarray  # (2k,) whitened innovation L^-1 nu

    def pose_offset_along(self, direction) -> tuple[float, float] | None:
        """The pose error the innovations imply, projected on a unit ``direction`` (2,) of the plane,
        and its variance.

        The offset is the weighted least-squares delta with H_pose delta ~ nu under S (what the scan
        says, before the gain weighs it against the prediction); its variance comes from
        (H_pose^T S^-1 H_pose)^-1. S = H P H^T + R holds the prior pose uncertainty too, so this is a
        marginal variance, never below the pose's own. None if the scan does not determine the pose
        (fewer than two observations, or a degenerate geometry).
        """
        A = self.Linv @ self.Hs[:, :3]
        if len(A) < 4:
            return None
        L, info = dpotrf(A.T @ A, lower=1)
        if info != 0:
            return None
        e = np.array([direction[0], direction[1], 0.0])
        x, info = dpotrs(L, np.column_stack([A.T @ self.v, e]), lower=1)
        if info != 0:
            return None
        return float(e @ x[:, 0]), float(e @ x[:, 1])

    @property
    def log_det_S(self) -> float:
        """log det of the innovation covariance S (from its inverse Cholesky factor)."""
        return -2.0 * float(np.log(np.abs(self.Linv.diagonal())).sum())

    @property
    def log_density(self) -> float:
        """log N(nu; 0, S): the Gaussian density of the innovations under their covariance."""
        return -0.5 * (float(self.v @ self.v) + self.log_det_S + len(self.v) * math.log(2.0 * math.pi))

    @property
    def prefix_d2(self) -> np.ndarray:
        """(k,) joint Mahalanobis distance of the first 1, 2, ..., k observations."""
        v2 = self.v * self.v
        return (v2[0::2] + v2[1::2]).cumsum()


class FeatureEKF:
    """Extended Kalman filter for feature-based concurrent mapping and localisation.

    Parameters
    ----------
    pose0 : initial pose [x, y, theta].
    pose_cov0 : initial 3x3 pose covariance (zeros: the map frame is defined by the start pose).
    joseph : use the Joseph-form covariance update instead of the (cheaper) symmetric
        P - W W^T form. Both are exact for the optimal gain; Joseph also tolerates a suboptimal one.
    first_estimates : evaluate the Jacobians at first estimates (the FEJ-EKF of Huang, Mourikis and
        Roumeliotis, "Observability-based rules for designing consistent EKF SLAM estimators", IJRR
        29(5), 2010): the prediction's at the position predicted before the last update, each
        observation's at its feature's first estimate. The standard EKF linearises at the latest
        estimates, which makes the global heading look observable: with poor odometry the filter
        grows overconfident (pose NEES far above its chi-square band) over a long run. Predictions
        of the observations (innovations) always use the latest estimates.
    invariant : the right-invariant EKF (Barrau and Bonnabel, "An EKF-SLAM algorithm with
        consistency properties", arXiv:1510.06263, 2015): the state is an element X of the group
        SE_{1+n}(2) (heading, robot position, feature positions) and the error ``xi`` with
        ``X_est = Exp(xi) X_true`` lives in its Lie algebra, where a rotation of the whole map
        about the origin and its translation are the constant directions ``e_theta`` and (``t``
        on every position) whatever the estimate. Odometry leaves ``xi`` unchanged (F = I) and the
        observations' Jacobian in ``xi`` has no heading column, so no linearisation point makes
        those directions look observable (the standard EKF's inconsistency; FEJ's cure instead
        freezes the linearisation points). ``P`` stays the covariance of the ordinary error
        ``delta = T(x) xi`` (``delta_theta = xi_theta``, ``delta_q = xi_q + xi_theta J q`` for every
        position ``q``, ``J`` the 90-degree rotation), so the filter's predict, update and
        association formulas are the standard ones: the invariant filter differs only where the
        estimate moves, which applies a correction ``delta`` as ``Exp(T(x)^-1 delta) X`` (a rotation
        of the whole state about the origin and a translation) and re-expresses ``P`` at the
        corrected estimate, ``P <- M P M^T``, ``M = T(x+) T(x)^-1 = I + J (q+ - q) e_theta^T``.
        Excludes ``first_estimates``.
    """

    def __init__(self, pose0, pose_cov0=None, joseph: bool = False, first_estimates: bool = False,
                 invariant: bool = False):
        self.x = np.asarray(pose0, dtype=float).reshape(3).copy()
        self.x[2] = wrap_angle(self.x[2])
        self.P = np.zeros((3, 3)) if pose_cov0 is None else np.array(pose_cov0, dtype=float).reshape(3, 3)
        self.joseph = bool(joseph)
        self.first_estimates = bool(first_estimates)
        self.invariant = bool(invariant)
        if self.invariant and self.first_estimates:
            raise ValueError("invariant=True and first_estimates=True exclude each other: the invariant EKF "
                             "linearises at the latest estimates")
        self.first_means = np.zeros((0, 2))  # (n, 2) each feature's position when added (first_estimates)
        self._predicted_xy = self.x[:2].copy()  # the position the last prediction gave

    # ------------------------------------------------------------------ accessors
    @property
    def n_features(self) -> int:
        return (len(self.x) - 3) // 2

    @property
    def pose(self) -> np.ndarray:
        return self.x[:3]

    @property
    def pose_cov(self) -> np.ndarray:
        return self.P[:3, :3]

    @property
    def feature_means(self) -> np.ndarray:
        return self.x[3:].reshape(-1, 2)

    def feature_covs(self, idx=None) -> np.ndarray:
        """(k, 2, 2) marginal covariances of features ``idx`` (all if None)."""
        n = self.n_features
        if idx is None and self.P.flags.c_contiguous:
            # The diagonal 2x2 blocks as a strided view of P, copied.
            return _diag_blocks(self.P, 3 * len(self.x) + 3, n).copy()
        idx = np.arange(n) if idx is None else np.asarray(idx, dtype=np.intp)
        Pf = self.P[3:, 3:].reshape(n, 2, n, 2)
        return Pf[idx, :, idx, :]

    # ------------------------------------------------------------------ prediction
    def predict(self, u, Q) -> np.ndarray:
        """Odometry prediction with increment ``u`` = [dx, dy, dtheta] in the previous pose's frame.

        Returns the process noise G Q G^T (3x3, world frame) it added to the pose covariance."""
        dx, dy, dth = (float(v) for v in np.asarray(u, dtype=float).reshape(3))
        th = float(self.x[2])
        F, G = se2.compose_jacobians(self.x[:3], (dx, dy, dth))  # x (+) u w.r.t. x and u
        c, s = G[0, 0], G[1, 0]
        self.x[0] += c * dx - s * dy
        self.x[1] += s * dx + c * dy
        self.x[2] = wrap_angle(th + dth)
        if self.first_estimates:
            # d(p')/d(theta) = J (p' - p), with p the position the last prediction gave, not the
            # updated one (FEJ, Huang et al. 2010, eq. 28).
            F[0, 2] = -(self.x[1] - self._predicted_xy[1])
            F[1, 2] = self.x[0] - self._predicted_xy[0]
            self._predicted_xy = self.x[:2].copy()
        P = self.P
        noise = G @ np.asarray(Q, dtype=float) @ G.T
        Ppp = F @ P[:3, :3] @ F.T + noise
        P[:3, :3] = 0.5 * (Ppp + Ppp.T)
        if len(self.x) > 3:
            # F = I except its last column, so F @ P[:3, 3:] only adds multiples of the heading row.
            Prf = P[:3, 3:]
            Prf[0] += F[0, 2] * Prf[2]
            Prf[1] += F[1, 2] * Prf[2]
            P[3:, :3] = Prf.T
        return noise

    # ------------------------------------------------------------------ observation model
    def predict_observations(self, idx=None):
        """Predicted [range, bearing] of features ``idx`` (all if None) with their Jacobians (k,2,3)
        and (k,2,2): at the latest estimates, or (``first_estimates``) at the features' first ones."""
        means = self.feature_means if idx is None else self.feature_means[np.asarray(idx, dtype=np.intp)]
        if not self.first_estimates:
            return observe_points(self.x[:3], means)
        first = self.first_means if idx is None else self.first_means[np.asarray(idx, dtype=np.intp)]
        _, Hr, Hf = observe_points(self.x[:3], first)
        return range_bearing(self.x[:3], means), Hr, Hf

    def predicted_covariance(self, idx, Hr=None, Hf=None) -> np.ndarray:
        """Joint covariance H P H^T (2k x 2k, without sensor noise) of the predicted observations of
        features ``idx``; the blocks between different features are what joint compatibility needs."""
        idx = np.asarray(idx, dtype=np.intp)
        if Hr is None or Hf is None:
            _, Hr, Hf = self.predict_observations(idx)
        cols = _state_cols(idx)
        Hs = self._sparse_block(Hr, Hf)
        S = Hs @ self.P[cols][:, cols] @ Hs.T
        return 0.5 * (S + S.T)

    def marginal_predicted_covariances(self, Hf):
        """Marginal H P H^T of each feature's predicted observation, O(n), as its three distinct
        entries (s00, s01, s11), each (n,); ``Hf`` (n, 2, 2) the feature Jacobians of every feature.

        The prediction depends on the pose only through d = f - p (with Jacobian Hf) and the heading
        (bearing row -1), so H P H^T = Hf Sd Hf^T - Hf c e2^T - e2 c^T Hf^T + P_tt e2 e2^T with
        Sd = cov(d) and c = cov(d, theta): a few batched 2x2 products instead of 5x5 ones.
        """
        P = self.P
        n = self.n_features
        Pff = self.feature_covs()
        Pfp = P[3:, :2].reshape(n, 2, 2)  # cov(f_j, p_xy)
        Sd = Pff - Pfp - Pfp.transpose(0, 2, 1) + P[:2, :2]
        c = P[3:, 2].reshape(n, 2) - P[:2, 2]
        S = Hf @ Sd @ Hf.transpose(0, 2, 1)
        hc = (Hf @ c[:, :, None])[:, :, 0]
        return S[:, 0, 0], S[:, 0, 1] - hc[:, 0], S[:, 1, 1] - 2.0 * hc[:, 1] + P[2, 2]

    @staticmethod
    def _sparse_block(Hr, Hf) -> np.ndarray:
        """(2k, 3 + 2k) Jacobian of k observations w.r.t. [pose, their k features]."""
        k = len(Hr)
        Hs = np.zeros((2 * k, 3 + 2 * k))
        Hs[:, :3] = Hr.reshape(2 * k, 3)
        # Feature a's 2x2 block sits at rows 2a..2a+1, columns 3+2a..4+2a.
        _diag_blocks(Hs, 3, k)[...] = Hf
        return Hs

    # ------------------------------------------------------------------ update
    def update(self, idx, z, R, predicted=None, prepared: "PreparedUpdate | None" = None) -> float:
        """Batch update with observations ``z`` (k, 2) of features ``idx`` (k,), noise ``R`` (2, 2)
        shared or (k, 2, 2) one per observation (``sensor_noise``).

        Bearing innovations are wrapped. Returns the normalised innovation squared of the batch.
        ``predicted``: optional (zhat, Hr, Hf) of features ``idx`` at the current state, as returned by
        ``predict_observations(idx)`` (data association has already computed them).
        ``prepared``: the ``prepare_update`` of these same observations at the current state (data
        association may have factorised it already to test the hypothesis); it is applied as is.
        """
        if prepared is None:
            prepared = self.prepare_update(idx, z, R, predicted)
        if prepared is None:
            return 0.0
        W, v = prepared.W, prepared.v
        if W.shape[0] != len(self.x):
            raise ValueError(f"prepared update is for a state of size {W.shape[0]}, the filter's is {len(self.x)}: "
                             "prepare it again after adding or removing features")
        correction = W @ v
        if self.joseph:
            Rb = block_diagonal(prepared.R, len(prepared.idx))
            K = W @ prepared.Linv
            A = self.P - K @ prepared.PHt.T  # (I - K H) P
            AHt = A[:, prepared.cols] @ prepared.Hs.T  # (I - K H) P H^T
            self.P = A - AHt @ K.T + K @ Rb @ K.T
            self.P = 0.5 * (self.P + self.P.T)
        else:
            # numpy evaluates A @ A.T with a symmetric rank-k update (syrk) and mirrors the triangle, so
            # W W^T is exactly symmetric and P (exactly symmetric on entry) stays so: no re-symmetrising.
            self.P -= W @ W.T
        self._correct(correction)
        return float(v @ v)

    def _correct(self, delta: np.ndarray) -> None:
        """Move the estimate by the correction ``delta`` (N,) of an update: added, or with
        ``invariant`` applied on the group, ``P`` (already updated) re-expressed at the moved
        estimate (the class docstring)."""
        if not self.invariant:
            self.x += delta
            self.x[2] = wrap_angle(float(self.x[2]))
            return
        omega = float(delta[2])
        # xi = T(x)^-1 delta: each position q's translation part is dq - omega J q, and the
        # position moves to Rot q + V(omega) (dq - omega J q) = q + V dq, since omega V J = Rot - I.
        V = se2.exp_translation_matrix(omega)
        x = self.x
        shift_robot = V @ delta[:2]
        shift = delta[3:].reshape(-1, 2) @ V.T  # the features'
        x[:2] += shift_robot
        x[2] = wrap_angle(float(x[2]) + omega)
        x[3:] += shift.ravel()
        # P <- M P M^T with M = I + u e_theta^T, u = J (q+ - q) on the position rows (exactly symmetric).
        u = np.zeros(len(x))
        u[0], u[1] = -shift_robot[1], shift_robot[0]
        turned = u[3:].reshape(-1, 2)
        turned[:, 0] = -shift[:, 1]
        turned[:, 1] = shift[:, 0]
        # M P M^T = P + u v^T + v u^T with v = P e_theta + (P_theta_theta / 2) u: one outer product.
        v = self.P[2] + 0.5 * self.P[2, 2] * u
        uv = np.outer(u, v)
        self.P += uv + uv.T

    def moved(self, delta, P=None) -> "FeatureEKF":
        """A copy of the filter with covariance ``P`` (N, N) (None: this one's), its estimate moved
        by ``delta`` (N,) as an update's correction moves it: added, or with ``invariant`` on the
        group, where the robot and the features correlated with its heading turn together about
        the origin (their relative geometry kept exactly, not to first order), ``P`` re-expressed
        at the moved estimate in a new array. Without ``invariant`` the copy holds ``P`` itself
        (for reading: the heading split builds one such copy per component). The filter itself is
        not changed."""
        other = type(self).__new__(type(self))
        other.__dict__.update(self.__dict__)
        other.x = self.x.copy()
        P = self.P if P is None else P
        other.P = np.array(P, dtype=float) if self.invariant else P
        other._correct(np.asarray(delta, dtype=float))
        return other

    def prepare_update(self, idx, z, R, predicted=None) -> "PreparedUpdate | None":
        """Everything ``update`` needs short of changing the state: the innovation covariance
        S = H P H^T + R factorised (S = L L^T), the whitened innovation v = L^-1 nu and
        W = P H^T L^-T, so that K = W L^-1 and K S K^T = W W^T. None when ``idx`` is empty.

        The running sums of v^2 over consecutive observation pairs are the joint Mahalanobis distances
        of the hypothesis' prefixes (``PreparedUpdate.prefix_d2``), which is how association tests an
        unambiguous scan with the update's own factorisation.
        """
        idx = np.asarray(idx, dtype=np.intp)
        if len(idx) == 0:
            return None
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        R = np.asarray(R, dtype=float)
        k = len(idx)
        zhat, Hr, Hf = self.predict_observations(idx) if predicted is None else predicted
        nu = z - zhat
        nu[:, 1] = wrap_angle(nu[:, 1])
        nu = nu.ravel()
        cols = _state_cols(idx)
        Hs = self._sparse_block(Hr, Hf)
        PHt = self.P[:, cols] @ Hs.T  # N x 2k, the only place the whole state is touched per column
        S = Hs @ PHt[cols]
        S = 0.5 * (S + S.T)
        S += block_diagonal(R, k)
        L, info = dpotrf(S, lower=1, clean=1)
        if info != 0:
            raise np.linalg.LinAlgError("innovation covariance is not positive definite")
        # The 2k x 2k inverse factor is tiny; multiplying by it is cheaper than a triangular solve
        # with N right-hand sides (the solver's threading overhead dominates at these sizes).
        Linv, info = dtrtri(L, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError("singular Cholesky factor")
        return PreparedUpdate(idx, R, cols, Hs, PHt, Linv, PHt @ Linv.T, Linv @ nu)

    # ------------------------------------------------------------------ map management
    def add_features(self, z, R) -> np.ndarray:
        """Initialise new features from observations ``z`` (k, 2), noise ``R`` (2, 2) or (k, 2, 2),
        with full cross-covariance.

        The new features are a deterministic function of the pose and fresh noise, so their
        covariance with every existing state is G_r P[pose, :], and between themselves
        G_r P_rr G_r^T plus each one's own G_z R G_z^T. Returns the new feature indices.
        """
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        k = len(z)
        n0 = self.n_features
        if k == 0:
            return np.zeros(0, dtype=np.intp)
        f, Gr, Gz = polar_to_world(self.x[:3], z)
        Gr2 = Gr.reshape(2 * k, 3)
        N = len(self.x)
        cross = Gr2 @ self.P[:3, :]  # 2k x N
        Pnn = Gr2 @ self.P[:3, :3] @ Gr2.T + block_diag_stack(Gz @ np.asarray(R, float) @ Gz.transpose(0, 2, 1))
        Pnew = np.empty((N + 2 * k, N + 2 * k))
        Pnew[:N, :N] = self.P
        Pnew[N:, :N] = cross
        Pnew[:N, N:] = cross.T
        Pnew[N:, N:] = 0.5 * (Pnn + Pnn.T)
        self.P = Pnew
        self.x = np.concatenate([self.x, f.ravel()])
        if self.first_estimates:
            self.first_means = np.concatenate([self.first_means, f])
        return np.arange(n0, n0 + k)

    def remove_features(self, idx) -> None:
        """Marginalise features ``idx`` out: for a Gaussian, drop their rows and columns."""
        idx = np.asarray(idx, dtype=np.intp)
        if len(idx) == 0:
            return
        keep = np.ones(len(self.x), dtype=bool)
        keep[_feature_cols(idx)] = False
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        if self.first_estimates:
            self.first_means = np.delete(self.first_means, idx, axis=0)

    def merge_features(self, keep: int, drop: int) -> None:
        """Condition the state on features ``keep`` and ``drop`` being one point, then remove
        ``drop``: the update with the exact observation h(x) = f_keep - f_drop = 0 (H = [.. I .. -I ..],
        no noise), S = H P H^T, K = P H^T S^-1, written K S K^T = W W^T as in ``update``. Every
        estimate correlated with either feature moves with them."""
        ck, cd = _feature_cols(np.array([keep])), _feature_cols(np.array([drop]))
        PHt = self.P[:, ck] - self.P[:, cd]  # N x 2
        S = PHt[ck] - PHt[cd]
        S = 0.5 * (S + S.T) + 1e-12 * np.eye(2)  # a duplicate's difference may be known almost exactly
        L, info = dpotrf(S, lower=1, clean=1)
        if info == 0:
            Linv, _ = dtrtri(L, lower=1)
            W = PHt @ Linv.T
            correction = W @ (Linv @ (self.x[cd] - self.x[ck]))
            self.P -= W @ W.T
            self.P = 0.5 * (self.P + self.P.T)
            self._correct(correction)
        self.remove_features(np.array([drop]))

    def reset_pose(self, pose, pose_cov) -> None:
        """Replace the pose and its covariance, dropping its correlation with the map.

        Used after relocation: the kidnap destroyed the old pose-map correlation; the update with the
        relocation pairings that follows rebuilds it.
        """
        self.x[:3] = np.asarray(pose, dtype=float)
        self.x[2] = wrap_angle(self.x[2])
        C = np.asarray(pose_cov, dtype=float)
        self.P[:3, :3] = 0.5 * (C + C.T)  # keeps P exactly symmetric (``update`` relies on it)
        self.P[:3, 3:] = 0.0
        self.P[3:, :3] = 0.0
        self._predicted_xy = self.x[:2].copy()


__all__ = ["FeatureEKF", "PreparedUpdate", "block_diag_stack", "repeated_block_diag"]
