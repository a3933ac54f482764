"""EKF over [robot pose, point features] (Kahn & Mazor 2002, section II: "linearized stochastic
mapping"; the standard formulation is Smith, Self & Cheeseman 1990 and Dissanayake et al. 2001).

State x = [x, y, theta, f1x, f1y, f2x, f2y, ...], covariance P (dense, symmetric PSD).

Cost per call, with N = 3 + 2n the state size and k the number of observations in a batch:
- ``predict``: O(n). Odometry only moves the pose, so only the 3 pose rows/columns change.
- ``update``: O(N k^2) to form P H^T (H has non-zeros only in the pose and the k observed features,
  so P H^T is a product with the 3 + 2k affected columns, never a dense N x N by N x 2k one), plus the
  unavoidable O(N^2 k) rank-2k covariance correction.
- ``add_features``: O(N^2) copy into the grown matrix (cross-covariances are exact, not zeroed).
- ``remove_features``: marginalisation of a Gaussian = deleting the rows/columns.
"""

from __future__ import annotations

import numpy as np

from .geometry import observe_points, wrap_angle


def _feature_cols(idx) -> np.ndarray:
    idx = np.asarray(idx, dtype=np.intp)
    return np.stack([3 + 2 * idx, 4 + 2 * idx], axis=1).ravel()


def block_diag_stack(blocks: np.ndarray) -> np.ndarray:
    """(k, a, b) stack -> (k*a, k*b) block-diagonal matrix."""
    k, a, b = blocks.shape
    out = np.zeros((k, a, k, b))
    ar = np.arange(k)
    out[ar, :, ar, :] = blocks
    return out.reshape(k * a, k * b)


class FeatureEKF:
    """Extended Kalman filter for feature-based concurrent mapping and localisation.

    Parameters
    ----------
    pose0 : initial pose [x, y, theta].
    pose_cov0 : initial 3x3 pose covariance (zeros: the map frame is defined by the start pose).
    joseph : use the Joseph-form covariance update instead of the (cheaper) symmetric
        P - W W^T form. Both are exact for the optimal gain; Joseph also tolerates a suboptimal one.
    """

    def __init__(self, pose0, pose_cov0=None, joseph: bool = False):
        self.x = np.asarray(pose0, dtype=float).reshape(3).copy()
        self.x[2] = wrap_angle(self.x[2])
        self.P = np.zeros((3, 3)) if pose_cov0 is None else np.array(pose_cov0, dtype=float).reshape(3, 3)
        self.joseph = bool(joseph)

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
        idx = np.arange(n) if idx is None else np.asarray(idx, dtype=np.intp)
        Pf = self.P[3:, 3:].reshape(n, 2, n, 2)
        return Pf[idx, :, idx, :]

    # ------------------------------------------------------------------ prediction
    def predict(self, u, Q) -> None:
        """Odometry prediction with increment ``u`` = [dx, dy, dtheta] in the previous pose's frame."""
        dx, dy, dth = np.asarray(u, dtype=float)
        th = self.x[2]
        c, s = np.cos(th), np.sin(th)
        F = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.x[0] += c * dx - s * dy
        self.x[1] += s * dx + c * dy
        self.x[2] = wrap_angle(th + dth)
        P = self.P
        P[:3, :3] = F @ P[:3, :3] @ F.T + G @ np.asarray(Q, dtype=float) @ G.T
        P[:3, :3] = 0.5 * (P[:3, :3] + P[:3, :3].T)
        if len(self.x) > 3:
            P[:3, 3:] = F @ P[:3, 3:]
            P[3:, :3] = P[:3, 3:].T

    # ------------------------------------------------------------------ observation model
    def predict_observations(self, idx):
        """Predicted [range, bearing] of features ``idx`` with Jacobians (k,2,3) and (k,2,2)."""
        idx = np.asarray(idx, dtype=np.intp)
        return observe_points(self.x[:3], self.feature_means[idx])

    def predicted_covariance(self, idx, Hr=None, Hf=None) -> np.ndarray:
        """Joint covariance H P H^T (2k x 2k, without sensor noise) of the predicted observations of
        features ``idx``; the blocks between different features are what joint compatibility needs."""
        idx = np.asarray(idx, dtype=np.intp)
        if Hr is None or Hf is None:
            _, Hr, Hf = self.predict_observations(idx)
        cols = np.concatenate([np.arange(3), _feature_cols(idx)])
        Hs = self._sparse_block(Hr, Hf)
        S = Hs @ self.P[np.ix_(cols, cols)] @ Hs.T
        return 0.5 * (S + S.T)

    @staticmethod
    def _sparse_block(Hr, Hf) -> np.ndarray:
        k = len(Hr)
        Hs = np.zeros((2 * k, 3 + 2 * k))
        Hs[:, :3] = Hr.reshape(2 * k, 3)
        Hs[:, 3:] = block_diag_stack(Hf)
        return Hs

    # ------------------------------------------------------------------ update
    def update(self, idx, z, R) -> float:
        """Batch update with observations ``z`` (k, 2) of features ``idx`` (k,), noise ``R`` (2x2).

        Bearing innovations are wrapped. Returns the normalised innovation squared of the batch.
        """
        idx = np.asarray(idx, dtype=np.intp)
        if len(idx) == 0:
            return 0.0
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        k = len(idx)
        zhat, Hr, Hf = self.predict_observations(idx)
        nu = z - zhat
        nu[:, 1] = wrap_angle(nu[:, 1])
        nu = nu.ravel()
        cols = np.concatenate([np.arange(3), _feature_cols(idx)])
        Hs = self._sparse_block(Hr, Hf)
        PHt = self.P[:, cols] @ Hs.T  # N x 2k, the only place the whole state is touched per column
        Rb = np.kron(np.eye(k), np.asarray(R, dtype=float))
        S = Hs @ PHt[cols] + Rb
        S = 0.5 * (S + S.T)
        L = np.linalg.cholesky(S)
        # The 2k x 2k inverse factor is tiny; multiplying by it is cheaper than a triangular solve
        # with N right-hand sides (the solver's threading overhead dominates at these sizes).
        Linv = np.linalg.inv(L)
        # W = P H^T L^-T, so K = W L^-1 and K S K^T = W W^T (symmetric by construction).
        W = PHt @ Linv.T
        v = Linv @ nu
        self.x += W @ v
        self.x[2] = wrap_angle(self.x[2])
        if self.joseph:
            K = W @ Linv
            A = self.P - K @ PHt.T  # (I - K H) P
            AHt = A[:, cols] @ Hs.T  # (I - K H) P H^T
            self.P = A - AHt @ K.T + K @ Rb @ K.T
        else:
            self.P -= W @ W.T
        self.P = 0.5 * (self.P + self.P.T)
        return float(v @ v)

    # ------------------------------------------------------------------ map management
    def add_features(self, z, R) -> np.ndarray:
        """Initialise new features from observations ``z`` (k, 2) with full cross-covariance.

        The new features are a deterministic function of the pose and fresh noise, so their
        covariance with every existing state is G_r P[pose, :], and between themselves
        G_r P_rr G_r^T plus each one's own G_z R G_z^T. Returns the new feature indices.
        """
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        k = len(z)
        n0 = self.n_features
        if k == 0:
            return np.zeros(0, dtype=np.intp)
        x, y, th = self.x[:3]
        a = th + z[:, 1]
        c, s = np.cos(a), np.sin(a)
        f = np.stack([x + z[:, 0] * c, y + z[:, 0] * s], axis=1)
        Gr = np.zeros((k, 2, 3))
        Gr[:, 0, 0] = 1.0
        Gr[:, 1, 1] = 1.0
        Gr[:, 0, 2] = -z[:, 0] * s
        Gr[:, 1, 2] = z[:, 0] * c
        Gz = np.empty((k, 2, 2))
        Gz[:, 0, 0] = c
        Gz[:, 0, 1] = -z[:, 0] * s
        Gz[:, 1, 0] = s
        Gz[:, 1, 1] = z[:, 0] * c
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

    def reset_pose(self, pose, pose_cov) -> None:
        """Replace the pose and its covariance, dropping its correlation with the map.

        Used after relocation: the kidnap destroyed the old pose-map correlation; the update with the
        relocation pairings that follows rebuilds it.
        """
        self.x[:3] = np.asarray(pose, dtype=float)
        self.x[2] = wrap_angle(self.x[2])
        self.P[:3, :3] = np.asarray(pose_cov, dtype=float)
        self.P[:3, 3:] = 0.0
        self.P[3:, :3] = 0.0


def dense_textbook_update(x, P, H, nu, Rb):
    """Reference EKF update with a dense H over the whole state (benchmark and test peer only)."""
    S = H @ P @ H.T + Rb
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ nu
    P = P - K @ S @ K.T
    return x, 0.5 * (P + P.T)


__all__ = ["FeatureEKF", "dense_textbook_update", "block_diag_stack"]
