"""The 2D pose-graph type.

A :class:`PoseGraph` is immutable: its arrays are read-only copies, validated once on
construction, and the ``add_*`` / ``with_poses`` helpers return new graphs. Indices ``i``, ``j``
are row indices into ``poses`` (not vertex ids; ``ids`` keeps the ids of a g2o file).

The cost it defines is the paper's complete cost function (eq. 1 + eq. 2, i.e. eq. 3) with the
residuals of :mod:`slam_gym.posegraph.residuals`::

    cost(X) = 0.5 * sum_SE2 r^T Omega r + 0.5 * sum_position r^T Omega r

which is exactly GTSAM's ``NonlinearFactorGraph.error(values)`` for the same graph built from
``BetweenFactorPose2`` factors with Gaussian noise of information Omega (plus a zero-error prior or
a fixed first pose for the gauge).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from slam_gym import se2

from .residuals import position_residuals, se2_residuals, weighted_cost

# Information matrices are symmetrised when their asymmetry is rounding-sized; larger asymmetry is
# a caller error rather than something to average away silently.
_SYMMETRY_RTOL = 1e-9
# The most poses a graph built from edges may hold (10 M poses: 240 MB of estimates).
MAX_POSES = 10_000_000


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


def _check_information(info: np.ndarray, dim: int, what: str) -> np.ndarray:
    """Return symmetric positive-definite copies of ``info`` (K, dim, dim) or raise ValueError."""
    info = np.asarray(info, dtype=float)
    if info.ndim != 3 or info.shape[1:] != (dim, dim):
        raise ValueError(f"{what} must have shape (K, {dim}, {dim}), got {info.shape}")
    if not np.all(np.isfinite(info)):
        bad = int(np.flatnonzero(~np.isfinite(info).all(axis=(1, 2)))[0])
        raise ValueError(f"{what}[{bad}] is not finite")
    asym = np.abs(info - np.swapaxes(info, 1, 2)).max(axis=(1, 2)) if len(info) else np.zeros(0)
    scale = np.abs(info).max(axis=(1, 2)) if len(info) else np.zeros(0)
    if np.any(asym > _SYMMETRY_RTOL * np.maximum(scale, 1e-300)):
        bad = int(np.flatnonzero(asym > _SYMMETRY_RTOL * np.maximum(scale, 1e-300))[0])
        raise ValueError(f"{what}[{bad}] is not symmetric")
    info = 0.5 * (info + np.swapaxes(info, 1, 2))
    bad = not_positive_definite(info)
    if len(bad):
        raise ValueError(f"{what}[{int(bad[0])}] is not positive definite")
    return info


def not_positive_definite(info: np.ndarray) -> np.ndarray:
    """Indices of the matrices in the stack ``info`` (K, d, d) that are not positive definite."""
    if len(info) == 0:
        return np.zeros(0, dtype=int)
    # Eigenvalues rather than Cholesky: a batched Cholesky raises on the first failure without
    # saying which matrix failed, and this runs once per graph.
    lam = np.linalg.eigvalsh(info)
    scale = np.abs(lam).max(axis=1)
    # eigvalsh is accurate to a few ulps of the largest eigenvalue: a smallest one above that is
    # positive (diag(1e13, 1, 1) is positive definite), one below it cannot be told from zero.
    return np.flatnonzero(~(lam[:, 0] > 16 * np.finfo(float).eps * np.maximum(scale, 1e-300)))


def _check_measurements(values, k: int, width: int, what: str) -> np.ndarray:
    """``values`` as a finite (k, width) float array, or ValueError naming ``what``."""
    z = np.asarray(values, dtype=float)
    if k == 0:
        z = z.reshape(0, width)
    if z.shape != (k, width):
        raise ValueError(f"{what} must have shape ({k}, {width}), got {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError(f"{what}: row {int(np.flatnonzero(~np.isfinite(z).all(1))[0])} is not finite")
    return z


def _per_edge(matrices, k: int, dim: int, what: str) -> np.ndarray:
    """``matrices`` as k (dim, dim) matrices (their values are checked by ``_check_information``)."""
    m = np.asarray(matrices, dtype=float)
    if k == 0:
        m = m.reshape(0, dim, dim)
    if len(m) != k:
        raise ValueError(f"{what} must have {k} matrices, got {len(m)}")
    return m


def _check_indices(i, j, n: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    i = np.asarray(i)
    j = np.asarray(j)
    if i.ndim != 1 or j.shape != i.shape:
        raise ValueError(f"{what} index arrays must be 1-D of equal length, got {i.shape}, {j.shape}")
    if len(i) and not (np.issubdtype(i.dtype, np.integer) and np.issubdtype(j.dtype, np.integer)):
        raise ValueError(f"{what} indices must be integers")
    i = i.astype(np.int64)
    j = j.astype(np.int64)
    out = (i < 0) | (i >= n) | (j < 0) | (j >= n)
    if np.any(out):
        k = int(np.flatnonzero(out)[0])
        raise ValueError(f"{what} {k} ({i[k]} -> {j[k]}) refers to a pose outside 0..{n - 1}")
    if np.any(i == j):
        k = int(np.flatnonzero(i == j)[0])
        raise ValueError(f"{what} {k} connects pose {i[k]} to itself")
    return i, j


@dataclass(frozen=True, eq=False)
class PoseGraph:
    """A 2D pose graph: poses (the current estimate) plus SE(2) and position-only edges.

    Attributes:
        poses: (N, 3) ``x, y, theta`` of every pose (the initial estimate for optimisers).
        i, j: (E,) pose indices of each SE(2) edge, measuring ``X_i^-1 X_j``.
        measurements: (E, 3) relative poses ``Z`` (``dx, dy, dtheta`` in the frame of pose i).
        information: (E, 3, 3) information (inverse covariance) of each SE(2) edge, order x, y,
            theta, on the tangent-space residual ``Log(Z^-1 X_i^-1 X_j)``.
        ids: (N,) vertex ids (g2o ids); default ``0..N-1``.
        position_i, position_j: (P,) pose indices of each position-only edge (place revisits).
        position_measurements: (P, 2) world-frame ``p_j - p_i`` measured (0 for a revisit).
        position_information: (P, 2, 2) information of the place locus (eq. 15's covariance^-1).

    The first pose is the gauge: every optimiser keeps it at its value here.
    """

    poses: np.ndarray
    i: np.ndarray
    j: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    ids: np.ndarray | None = None
    position_i: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    position_j: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    position_measurements: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    position_information: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
            raise ValueError(f"poses must have shape (N >= 1, 3), got {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise ValueError(f"pose {int(np.flatnonzero(~np.isfinite(poses).all(1))[0])} is not finite")
        n = len(poses)
        i, j = _check_indices(self.i, self.j, n, "edge")
        z = _check_measurements(self.measurements, len(i), 3, "measurements")
        info = _check_information(_per_edge(self.information, len(i), 3, "information"), 3, "information")

        ids = np.arange(n, dtype=np.int64) if self.ids is None else np.asarray(self.ids)
        if ids.shape != (n,) or (n and not np.issubdtype(ids.dtype, np.integer)):
            raise ValueError(f"ids must be {n} integers, got shape {ids.shape} dtype {ids.dtype}")
        if len(np.unique(ids)) != n:
            raise ValueError("ids must be unique")

        pi, pj = _check_indices(self.position_i, self.position_j, n, "position edge")
        pz = _check_measurements(self.position_measurements, len(pi), 2, "position_measurements")
        pinfo = _check_information(_per_edge(self.position_information, len(pi), 2, "position_information"), 2,
                                   "position_information")

        for name, value in (
            ("poses", poses),
            ("i", i),
            ("j", j),
            ("measurements", z),
            ("information", info),
            ("ids", ids.astype(np.int64)),
            ("position_i", pi),
            ("position_j", pj),
            ("position_measurements", pz),
            ("position_information", pinfo),
        ):
            object.__setattr__(self, name, _readonly(value))

    # -- sizes -------------------------------------------------------------------------------
    @property
    def n_poses(self) -> int:
        return len(self.poses)

    @property
    def n_edges(self) -> int:
        """Number of SE(2) edges."""
        return len(self.i)

    @property
    def n_position_edges(self) -> int:
        return len(self.position_i)

    # -- cost ---------------------------------------------------------------------------------
    def residuals(self, poses: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """SE(2) residuals (E, 3) and position residuals (P, 2) at ``poses`` (default: own)."""
        x = self.poses if poses is None else self._check_poses(poses)
        return (
            se2_residuals(x, self.i, self.j, self.measurements),
            position_residuals(x, self.position_i, self.position_j, self.position_measurements),
        )

    def cost(self, poses: np.ndarray | None = None) -> float:
        """``0.5 * sum r^T Omega r`` over all edges (eq. 3), GTSAM's ``graph.error(values)``."""
        r, rp = self.residuals(poses)
        return weighted_cost(r, self.information) + weighted_cost(rp, self.position_information)

    def _check_poses(self, poses: np.ndarray) -> np.ndarray:
        x = np.asarray(poses, dtype=float)
        if x.shape != self.poses.shape:
            raise ValueError(f"poses must have shape {self.poses.shape}, got {x.shape}")
        return x

    def check_connected(self) -> None:
        """Raise ValueError unless every pose is linked to pose 0 (the gauge) through edges."""
        n = self.n_poses
        a = np.concatenate([self.i, self.position_i])
        b = np.concatenate([self.j, self.position_j])
        adj = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
        _, labels = csgraph.connected_components(adj, directed=False)
        if np.any(labels != labels[0]):
            raise ValueError(
                f"pose {int(np.flatnonzero(labels != labels[0])[0])} is not connected to pose 0; "
                "its position is not determined"
            )

    # -- building -----------------------------------------------------------------------------
    def with_poses(self, poses: np.ndarray) -> PoseGraph:
        """The same edges with another pose estimate."""
        return self._replace(poses=self._check_poses(poses))

    def add_pose(self, pose, vertex_id: int | None = None) -> PoseGraph:
        """Append a pose; its id defaults to one more than the largest id."""
        new_id = int(self.ids.max()) + 1 if vertex_id is None else int(vertex_id)
        return self._replace(
            poses=np.vstack([self.poses, np.asarray(pose, dtype=float).reshape(1, 3)]),
            ids=np.append(self.ids, new_id),
        )

    def add_edge(self, i: int, j: int, measurement, information) -> PoseGraph:
        """Append one SE(2) edge (pose indices, relative pose ``X_i^-1 X_j``, 3x3 information)."""
        return self.add_edges([i], [j], np.reshape(measurement, (1, 3)), np.reshape(information, (1, 3, 3)))

    def add_edges(self, i, j, measurements, information) -> PoseGraph:
        """Append several SE(2) edges at once (arrays shaped like the attributes)."""
        return self._replace(
            i=np.concatenate([self.i, np.asarray(i, dtype=np.int64)]),
            j=np.concatenate([self.j, np.asarray(j, dtype=np.int64)]),
            measurements=np.vstack([self.measurements, np.reshape(measurements, (-1, 3))]),
            information=np.concatenate([self.information, np.reshape(information, (-1, 3, 3))]),
        )

    def add_position_edge(self, i: int, j: int, information, measurement=(0.0, 0.0)) -> PoseGraph:
        """Append a position-only edge: the virtual place sensor's revisit (eq. 13-15, z = 0)."""
        return self._replace(
            position_i=np.append(self.position_i, int(i)),
            position_j=np.append(self.position_j, int(j)),
            position_measurements=np.vstack(
                [self.position_measurements, np.reshape(np.asarray(measurement, float), (1, 2))]
            ),
            position_information=np.concatenate(
                [self.position_information, np.reshape(np.asarray(information, float), (1, 2, 2))]
            ),
        )

    def _replace(self, **changes) -> PoseGraph:
        fields = dict(
            poses=self.poses,
            i=self.i,
            j=self.j,
            measurements=self.measurements,
            information=self.information,
            ids=self.ids,
            position_i=self.position_i,
            position_j=self.position_j,
            position_measurements=self.position_measurements,
            position_information=self.position_information,
        )
        fields.update(changes)
        return PoseGraph(**fields)

    @classmethod
    def from_edges(
        cls,
        i,
        j,
        measurements,
        information,
        n_poses: int | None = None,
        first_pose=(0.0, 0.0, 0.0),
        **position_edges,
    ) -> PoseGraph:
        """A graph whose initial estimate chains the SE(2) edges outward from the first pose.

        See :func:`chained_poses`; ``position_edges`` are the ``position_*`` keyword fields.
        """
        i = _integral(np.asarray(i))
        j = _integral(np.asarray(j))
        if i.size and not (np.issubdtype(i.dtype, np.integer) and np.issubdtype(j.dtype, np.integer)):
            raise ValueError("SE(2) edge indices must be integers")
        i, j = i.astype(np.int64).reshape(-1), j.astype(np.int64).reshape(-1)
        z = np.reshape(np.asarray(measurements, dtype=float), (-1, 3))
        needed = int(max(i.max(initial=-1), j.max(initial=-1)) + 1)
        if n_poses is not None and (isinstance(n_poses, bool) or not isinstance(n_poses, (int, np.integer))):
            raise ValueError(f"n_poses={n_poses!r} must be an integer")
        if n_poses is None and needed == 0:
            raise ValueError("no SE(2) edges and no n_poses: a graph needs at least one pose")
        n = needed if n_poses is None else int(n_poses)
        if n < max(needed, 1) or n > MAX_POSES:
            named = f" (the edges name poses up to {needed - 1})" if needed else ""
            raise ValueError(f"n_poses={n} must be in [{max(needed, 1)}, {MAX_POSES}]{named}")
        poses = chained_poses(n, i, j, z, first_pose)
        return cls(poses, i, j, z, information, **position_edges)


def _integral(a: np.ndarray) -> np.ndarray:
    """Integral floats (indices read as numbers, e.g. by ``np.loadtxt``) as int64; other arrays
    as they are."""
    if a.dtype.kind == "f" and np.isfinite(a).all() and (a == np.round(a)).all():
        return a.astype(np.int64)
    return a


def chained_poses(n: int, i: np.ndarray, j: np.ndarray, z: np.ndarray, first_pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Dead-reckoned poses: compose edges outward from pose 0 (odometry chain first).

    Pose k is placed from pose k-1 when an edge joins them (the odometry chain); poses not reached
    that way are placed breadth-first through any edge from an already placed pose. Raises
    ValueError if some pose is not connected to pose 0 by SE(2) edges.
    """
    poses = np.full((n, 3), np.nan)
    poses[0] = np.asarray(first_pose, dtype=float)
    placed = np.zeros(n, dtype=bool)
    placed[0] = True
    adjacency: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    for e, (a, b) in enumerate(zip(i.tolist(), j.tolist())):
        adjacency[a].append((e, b))
        adjacency[b].append((e, a))

    def place(frm: int, to: int, e: int) -> None:
        step = z[e] if i[e] == frm else se2.inverse(z[e])
        poses[to] = se2.compose(poses[frm], step)
        placed[to] = True

    queue = deque([0])
    while queue:
        a = queue.popleft()
        # Walk the odometry chain greedily before branching, so a loop closure never seeds a pose
        # that odometry reaches directly.
        k = a
        while k + 1 < n and not placed[k + 1]:
            e = next((e for e, b in adjacency[k] if b == k + 1), None)
            if e is None:
                break
            place(k, k + 1, e)
            queue.append(k + 1)
            k += 1
        for e, b in adjacency[a]:
            if not placed[b]:
                place(a, b, e)
                queue.append(b)
    if not placed.all():
        raise ValueError(
            f"pose {int(np.flatnonzero(~placed)[0])} is not connected to pose 0 by SE(2) edges"
        )
    return poses
