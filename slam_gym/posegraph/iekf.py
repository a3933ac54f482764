"""Iterated Extended Kalman Filter over the pose-augmented state (the paper's IEKF estimator).

The state is the stack of all poses so far, in global coordinates ``(x, y, theta)``, with its full
covariance; the first pose is the gauge (known exactly, zero covariance). Poses are processed in
index order:

* **Augmentation** (motion cost, eq. 1, 7-12): pose k joins the state through its odometry edge
  (the SE(2) edge linking k and k-1; failing that, the first SE(2) edge linking k to an earlier
  pose): ``X_k = X_a * Z`` with the edge noise on the tangent space, ``X_a Z Exp(n)``,
  ``n ~ N(0, Omega^-1)`` (the noise model of GTSAM's residual ``Log(Z^-1 X_a^-1 X_k)``). The new
  cross-covariances are ``F P_a,:`` with ``F = dX_k/dX_a``; ``P_kk = F P_aa F^T + G Q G^T``.
* **Revisit update** (sensor cost, eq. 2, 13-15, and any other SE(2) edge): every other edge is a
  measurement processed as soon as both of its poses are in the state; all edges that close at
  pose k form one stacked update. The update is iterated (Gauss-Newton on the posterior, Bell &
  Cathey 1993)::

      x_{l+1} = x_0 + K_l (-r(x_l) - H_l (x_0 - x_l)),   K_l = P H_l^T (H_l P H_l^T + R)^-1

  re-linearising ``r`` and ``H`` at each iterate, and ``P <- P - K_l H_l P`` after the last one.
  With ``iterations=1`` this is exactly the plain EKF update ``x_1 = x_0 - K_0 r(x_0)``.

Complexity is O(N^2) memory and O(N^2) time per update (the paper's Table I), so the dense state is
capped by ``max_dimension``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from slam_gym import se2
from slam_gym import validation as check

from .graph import PoseGraph
from .residuals import position_residuals, se2_residuals_and_jacobians
from .result import OptimizationResult


def _schedule(graph: PoseGraph) -> tuple[np.ndarray, list[list[int]], list[list[int]]]:
    """Augmenting SE(2) edge of each pose, and the other edges grouped by the pose that closes them."""
    n = graph.n_poses
    aug = np.full(n, -1, dtype=np.int64)
    fallback = np.full(n, -1, dtype=np.int64)
    for e, (a, b) in enumerate(zip(graph.i.tolist(), graph.j.tolist())):
        lo, hi = min(a, b), max(a, b)
        if hi - lo == 1 and aug[hi] < 0:
            aug[hi] = e
        elif fallback[hi] < 0:
            fallback[hi] = e
    aug = np.where(aug >= 0, aug, fallback)
    missing = np.flatnonzero(aug[1:] < 0)
    if len(missing):
        raise ValueError(
            f"iekf: pose {int(missing[0]) + 1} has no SE(2) edge to an earlier pose, so it cannot "
            "be added to the filter state (poses must be ordered so each one links back)"
        )
    se2_updates: list[list[int]] = [[] for _ in range(n)]
    is_aug = np.zeros(graph.n_edges, dtype=bool)
    is_aug[aug[1:]] = True
    for e in np.flatnonzero(~is_aug).tolist():
        se2_updates[max(int(graph.i[e]), int(graph.j[e]))].append(e)
    pos_updates: list[list[int]] = [[] for _ in range(n)]
    for e, (a, b) in enumerate(zip(graph.position_i.tolist(), graph.position_j.tolist())):
        pos_updates[max(a, b)].append(e)
    return aug, se2_updates, pos_updates


def _global_frame(theta: np.ndarray) -> np.ndarray:
    """``d(delta)/d(x_global)`` = blockdiag(R(theta)^T, 1), shape (K, 3, 3).

    Residual Jacobians are taken in right-perturbation coordinates; the filter state is additive
    global coordinates, and to first order ``X Exp(delta) = (t + R delta_rho, theta + delta_theta)``.
    """
    c, s = np.cos(theta), np.sin(theta)
    m = np.zeros((len(theta), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, s, -s, c
    m[:, 2, 2] = 1.0
    return m


class _Update:
    """The stacked measurement of one revisit step: residual, global Jacobian, noise."""

    def __init__(self, graph: PoseGraph, se2_edges: list[int], pos_edges: list[int]):
        self.graph = graph
        self.e = np.asarray(se2_edges, dtype=np.int64)
        self.p = np.asarray(pos_edges, dtype=np.int64)
        ends = np.concatenate(
            [graph.i[self.e], graph.j[self.e], graph.position_i[self.p], graph.position_j[self.p]]
        )
        self.poses = np.unique(ends)
        self.cols = (3 * self.poses[:, None] + np.arange(3)).ravel()
        local = {int(k): n for n, k in enumerate(self.poses)}
        self.li = np.array([local[int(k)] for k in graph.i[self.e]], dtype=np.int64)
        self.lj = np.array([local[int(k)] for k in graph.j[self.e]], dtype=np.int64)
        self.lpi = np.array([local[int(k)] for k in graph.position_i[self.p]], dtype=np.int64)
        self.lpj = np.array([local[int(k)] for k in graph.position_j[self.p]], dtype=np.int64)
        self.m = 3 * len(self.e) + 2 * len(self.p)
        noise = [np.linalg.inv(w) for w in graph.information[self.e]]
        noise += [np.linalg.inv(w) for w in graph.position_information[self.p]]
        self.noise = sla.block_diag(*noise) if noise else np.zeros((0, 0))

    def linearize(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual (m,) and Jacobian (m, 3 * n_involved) in global coordinates at state ``x``."""
        g = self.graph
        xp = x[self.cols].reshape(-1, 3)
        r, ji, jj = se2_residuals_and_jacobians(xp, self.li, self.lj, g.measurements[self.e])
        frame = _global_frame(xp[:, 2])
        ji = np.matmul(ji, frame[self.li])
        jj = np.matmul(jj, frame[self.lj])
        h = np.zeros((self.m, len(self.cols)))
        rows = 3 * np.arange(len(self.e))
        for k in range(3):
            for q in range(3):
                h[rows + k, 3 * self.li + q] += ji[:, k, q]
                h[rows + k, 3 * self.lj + q] += jj[:, k, q]
        rp = position_residuals(xp, self.lpi, self.lpj, g.position_measurements[self.p])
        prow = 3 * len(self.e) + 2 * np.arange(len(self.p))
        for k in range(2):
            h[prow + k, 3 * self.lpi + k] -= 1.0
            h[prow + k, 3 * self.lpj + k] += 1.0
        return np.concatenate([r.ravel(), rp.ravel()]), h


def optimize_iekf(
    graph: PoseGraph,
    *,
    iterations: int = 10,
    tol: float = 1e-8,
    max_dimension: int = 6000,
) -> OptimizationResult:
    """Run the (iterated) EKF through the graph; see the module docstring.

    Args:
        iterations: linearisations per revisit update (1 = the plain EKF).
        tol: an iterated update stops early once no state entry moves more than this.
        max_dimension: largest state size (3 N) accepted; the dense covariance needs
            8 (3N)^2 bytes.

    The graph's initial poses are not used except the first (the gauge): the filter dead-reckons.
    ``converged`` is True when every iterated update met ``tol`` within ``iterations``
    (always True with ``iterations=1``, where there is nothing to iterate). ``history`` holds the
    linearisations each revisit update used. ``covariance`` is the final (3N, 3N) covariance.
    """
    check.integer("iterations", iterations, 1)
    check.number("tol", tol, 0.0)
    check.integer("max_dimension", max_dimension, 3)
    n = graph.n_poses
    dim = 3 * n
    if dim > max_dimension:
        raise ValueError(
            f"iekf: state dimension {dim} exceeds max_dimension={max_dimension} (dense covariance of "
            f"{8 * dim * dim / 1e6:.0f} MB); use method='batch' or raise max_dimension"
        )
    aug, se2_updates, pos_updates = _schedule(graph)
    x = np.zeros(dim)
    x[:3] = graph.poses[0]
    cov = np.zeros((dim, dim))
    total_linearizations = 0
    per_update: list[int] = []
    converged = True
    for k in range(1, n):
        e = int(aug[k])
        a = int(graph.j[e] if graph.i[e] == k else graph.i[e])
        z = graph.measurements[e]
        xa = x[3 * a : 3 * a + 3]
        if graph.i[e] == a:
            xk = se2.compose(xa, z)
            # X_k = X_a Z Exp(n): the tangent noise enters rotated into the world by R_k.
            g = _global_frame(xk[None, 2])[0].T
        else:
            # The edge measures X_k^-1 X_a, so X_k = X_a Z^-1 Exp(-Ad_Z n).
            xk = se2.compose(xa, se2.inverse(z))
            g = -_global_frame(xk[None, 2])[0].T @ se2.adjoint(z)
        f = np.eye(3)
        f[0, 2] = -(xk[1] - xa[1])
        f[1, 2] = xk[0] - xa[0]
        s, sk = 3 * k, slice(3 * k, 3 * k + 3)
        sa = slice(3 * a, 3 * a + 3)
        x[sk] = xk
        cross = f @ cov[sa, :s]
        cov[sk, :s] = cross
        cov[:s, sk] = cross.T
        cov[sk, sk] = f @ cov[sa, sa] @ f.T + g @ np.linalg.inv(graph.information[e]) @ g.T

        if not se2_updates[k] and not pos_updates[k]:
            continue
        upd = _Update(graph, se2_updates[k], pos_updates[k])
        size = 3 * (k + 1)
        x0 = x[:size].copy()
        xl = x0.copy()
        p = cov[:size, :size]
        used = 0
        for _ in range(iterations):
            r, h = upd.linearize(xl)
            pht = p[:, upd.cols] @ h.T
            innovation_cov = h @ pht[upd.cols] + upd.noise
            # numpy's LAPACK, not scipy's: scipy links a second OpenBLAS whose threads contend
            # with numpy's after every large product.
            gain = np.linalg.solve(innovation_cov, pht.T).T
            nxt = x0 + gain @ (-r - h @ (x0[upd.cols] - xl[upd.cols]))
            moved = np.abs(nxt - xl).max()
            xl = nxt
            used += 1
            if moved <= tol:
                break
        else:
            converged = converged and iterations == 1
        x[:size] = xl
        p -= gain @ pht.T
        # The update is symmetric in exact arithmetic; re-symmetrising keeps rounding from
        # accumulating over hundreds of revisits.
        p[...] = 0.5 * (p + p.T)
        total_linearizations += used
        per_update.append(used)

    poses = x.reshape(n, 3)
    return OptimizationResult.of(graph, poses, "iekf", total_linearizations, converged, graph.cost(), per_update,
                                 covariance=cov)
