"""Batch linearised maximum likelihood: Gauss-Newton on the sparse normal equations (paper eq. 6).

The paper's recursion (eq. 4-6) linearises every motion and sensor term about the current estimate
and solves ``(sum H^T P^-1 H + sum H^T R^-1 H) dX = sum H^T P^-1 (y - h) + ...`` for the update. Here:

* residuals and Jacobians come from :mod:`slam_gym.posegraph.residuals` (GTSAM's
  ``Log(Z^-1 X_i^-1 X_j)`` convention for SE(2) edges, eq. 13-15 for place edges), computed for all
  edges at once;
* the update lives in the tangent space and is applied with the retraction ``X Exp(dx)``, the chart
  the Jacobians are taken in (and GTSAM's);
* the gauge is fixed by leaving the first pose out of the unknowns;
* the normal matrix is assembled straight into CSC form from a sparsity pattern computed once per
  graph, with its unknowns pre-ordered by a fill-reducing ordering (minimum degree on the pose
  graph), then factorised (``linear_solvers``: qdldl's sparse LDL^T or MKL PARDISO's Cholesky,
  their ordering and symbolic factorisation computed once per graph and reused by every
  iteration, or SuperLU in symmetric mode);
* a Gauss-Newton step that raises the cost is retried with Levenberg-Marquardt damping
  ``H + lambda diag(H)``, and damping is dropped again once steps succeed, so poor initial
  estimates (M3500's) still converge.

Iteration stops when the relative cost decrease of an accepted step falls below ``rel_tol``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from slam_gym import se2
from slam_gym import validation as check

from .graph import PoseGraph
from .linear_solvers import SuperLUSolver, check_linear_solver, make_solver, resolve_linear_solver
from .residuals import position_jacobians, position_residuals, se2_residuals_and_jacobians
from .result import OptimizationResult

ORDERINGS = ("pose_mmd", "MMD_AT_PLUS_A", "COLAMD", "NATURAL")


def _pose_ordering(n: int, a: np.ndarray, b: np.ndarray, spec: str) -> np.ndarray:
    """Elimination order of the free poses 1..n-1 (as indices 0..n-2).

    Ordering the poses rather than the 3(n-1) scalar unknowns keeps each pose's 3x3 block together
    (as GTSAM does) and costs a ninth of the work; it is computed once per graph, so the
    factorisations themselves run with the natural order.
    """
    m = n - 1
    if spec == "NATURAL" or m <= 1:
        return np.arange(m)
    keep = (a > 0) & (b > 0)
    rows = np.concatenate([a[keep] - 1, b[keep] - 1, np.arange(m)])
    cols = np.concatenate([b[keep] - 1, a[keep] - 1, np.arange(m)])
    vals = np.concatenate([np.full(2 * keep.sum(), -1.0), np.zeros(m)])
    lap = sp.csc_matrix((vals, (rows, cols)), shape=(m, m))
    # A diagonally dominant stand-in with the graph's sparsity; SuperLU only reads its structure.
    lap = lap + sp.diags(np.asarray(abs(lap).sum(axis=1)).ravel() + 1.0, format="csc")
    lu = spla.splu(lap, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return lu.perm_c


class _NormalEquations:
    """Sparsity pattern of the Gauss-Newton normal matrix of one graph, and its assembly."""

    def __init__(self, graph: PoseGraph, ordering: str):
        n = graph.n_poses
        self.graph = graph
        self.n_free = 3 * (n - 1)
        a = np.concatenate([graph.i, graph.position_i])
        b = np.concatenate([graph.j, graph.position_j])
        self.a, self.b = a, b

        pose_order = (
            _pose_ordering(n, a, b, "MMD_AT_PLUS_A")
            if ordering == "pose_mmd"
            else np.arange(n - 1)
        )
        # Scalar unknown of pose k >= 1, dof p: 3 * position_of(k) + p; pose 0 (gauge) maps to -1.
        pose_slot = np.concatenate([[-1], pose_order])
        self.permc_spec = ordering if ordering in ("MMD_AT_PLUS_A", "COLAMD") else "NATURAL"

        dof = np.arange(3)
        m = n - 1
        slot_r = pose_slot[np.stack([a, a, b, b], axis=1)]
        slot_c = pose_slot[np.stack([a, b, a, b], axis=1)]
        keep_block = (slot_r >= 0) & (slot_c >= 0)
        # The pattern is found on 3x3 blocks (a ninth of the scalar entries), then expanded: scalar
        # column 3c+q holds rows 3R+p of every block row R of block column c, in sorted order.
        ub, block_of = np.unique(slot_c[keep_block] * m + slot_r[keep_block], return_inverse=True)
        ub_c, ub_r = ub // m, ub % m
        bptr = np.searchsorted(ub_c, np.arange(m + 1))
        rank = np.arange(len(ub)) - bptr[ub_c]
        self.indptr = np.concatenate([[0], np.cumsum(np.repeat(3 * np.diff(bptr), 3))]).astype(
            np.int32
        )
        # position[u, p, q]: where entry (p, q) of unique block u lands in the CSC data array.
        position = (
            self.indptr[3 * ub_c[:, None, None] + dof[None, None, :]]
            + 3 * rank[:, None, None]
            + dof[None, :, None]
        )
        self.nnz = int(self.indptr[-1])
        self.indices = np.empty(self.nnz, dtype=np.int32)
        self.indices[position] = np.broadcast_to(3 * ub_r[:, None, None] + dof[None, :, None], position.shape)
        self.keep = np.broadcast_to(keep_block[:, :, None, None], (len(a), 4, 3, 3)).ravel()
        self.inverse = position[block_of].ravel()
        on_diag = ub_r == ub_c
        if on_diag.sum() != m:
            raise ValueError("normal equations are singular: some pose has no edge")
        self.diag = position[on_diag][:, dof, dof].ravel()

        ends = pose_slot[np.stack([a, b], axis=1)]
        g_idx = 3 * ends[:, :, None] + dof[None, None, :]
        self.g_keep = np.broadcast_to((ends >= 0)[:, :, None], g_idx.shape).ravel()
        self.g_index = g_idx.ravel()[self.g_keep]
        # Scalar unknown -> (pose index, dof), to scatter the solution back onto the poses.
        self.slot_to_pose = np.empty(n - 1, dtype=np.int64)
        self.slot_to_pose[pose_order] = np.arange(1, n)
        # Upper triangle (row <= column) of the CSC pattern, for the LDL^T path.
        col = np.repeat(np.arange(self.n_free, dtype=np.int32), np.diff(self.indptr))
        upper_mask = self.indices <= col
        self.upper = np.flatnonzero(upper_mask)
        self.upper_indices = self.indices[self.upper]
        self.upper_indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(col[self.upper], minlength=self.n_free))]
        ).astype(np.int32)
        # Lower triangle (row >= column) of the CSC pattern is the upper triangle of the (symmetric)
        # matrix in CSR form, PARDISO's input.
        self.lower = np.flatnonzero(self.indices >= col)
        self.lower_indices = self.indices[self.lower]
        self.lower_indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(col[self.lower], minlength=self.n_free))]
        ).astype(np.int32)

    def assemble(self, poses: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
        """Normal matrix ``sum J^T Omega J`` and gradient ``sum J^T Omega r`` at ``poses``."""
        g = self.graph
        r, ji, jj = se2_residuals_and_jacobians(poses, g.i, g.j, g.measurements)
        info = g.information
        if g.n_position_edges:
            # Position edges are padded to 3 rows with a zero information row/column, so both edge
            # kinds go through one vectorised product.
            pr = position_residuals(poses, g.position_i, g.position_j, g.position_measurements)
            pji, pjj = position_jacobians(poses, g.position_i, g.position_j)
            r = np.concatenate([r, _pad_rows(pr[:, :, None])[:, :, 0]])
            ji = np.concatenate([ji, _pad_rows(pji)])
            jj = np.concatenate([jj, _pad_rows(pjj)])
            pinfo = np.zeros((g.n_position_edges, 3, 3))
            pinfo[:, :2, :2] = g.position_information
            info = np.concatenate([info, pinfo])
        wi = np.matmul(info, ji)
        wj = np.matmul(info, jj)
        jit = np.swapaxes(ji, 1, 2)
        hij = np.matmul(jit, wj)
        blocks = np.stack(
            [np.matmul(jit, wi), hij, np.swapaxes(hij, 1, 2), np.matmul(np.swapaxes(jj, 1, 2), wj)],
            axis=1,
        )
        data = np.bincount(self.inverse, weights=blocks.ravel()[self.keep], minlength=self.nnz)
        gi = np.einsum("eab,ea->eb", wi, r)
        gj = np.einsum("eab,ea->eb", wj, r)
        grad = np.bincount(
            self.g_index,
            weights=np.stack([gi, gj], axis=1).ravel()[self.g_keep],
            minlength=self.n_free,
        )
        h = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n_free, self.n_free))
        return h, grad

    def apply(self, poses: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Retract every free pose by its slice of ``step`` (``X Exp(dx)``); pose 0 is untouched."""
        out = poses.copy()
        delta = step.reshape(-1, 3)
        out[self.slot_to_pose] = se2.retract(poses[self.slot_to_pose], delta)
        return out


def _pad_rows(m: np.ndarray) -> np.ndarray:
    """(K, 2, c) -> (K, 3, c) with a zero last row."""
    return np.concatenate([m, np.zeros((len(m), 1, m.shape[2]))], axis=1)


def optimize_batch(
    graph: PoseGraph,
    *,
    max_iterations: int = 100,
    rel_tol: float = 1e-10,
    abs_tol: float = 1e-12,
    ordering: str = "pose_mmd",
    damping: bool = True,
    lambda_init: float = 1e-5,
    lambda_max: float = 1e10,
    linear_solver: str = "auto",
    line_search: int = 4,
) -> OptimizationResult:
    """Gauss-Newton (eq. 6) with a Levenberg-Marquardt fallback; see the module docstring.

    Args:
        max_iterations: cap on linearisations.
        rel_tol: stop when an accepted step lowers the cost by less than this fraction.
        abs_tol: stop when the cost falls below this.
        ordering: fill-reducing ordering: "pose_mmd" (minimum degree on the pose graph, computed
            once), or SuperLU's "MMD_AT_PLUS_A" / "COLAMD" recomputed every factorisation, or
            "NATURAL".
        damping: allow the LM fallback; with False every Gauss-Newton step is taken as it is.
        lambda_init, lambda_max: first and largest damping factor of ``H + lambda diag(H)``.
        line_search: halvings of a rejected step tried before the damping grows. Far from the
            optimum (odometry initial estimates at high encoder noise) the Gauss-Newton direction
            is usually right but too long, and damping alone then crawls.
        linear_solver: "pardiso" (MKL PARDISO supernodal Cholesky; the ``mkl`` extra), "qdldl"
            (sparse LDL^T with AMD), both computing their ordering and symbolic factorisation once
            and refactorising numerically each iteration (``ordering`` is then unused); "superlu"
            (scipy's SuperLU with ``ordering``);
            or "auto": pardiso for normal matrices of at least ``PARDISO_MIN_NNZ`` entries when
            installed, qdldl otherwise (``slam_gym.posegraph.linear_solvers``).

    ``converged`` is True when the relative or absolute tolerance was met, or when no damped step
    can lower the cost any more (a minimum to working precision).
    """
    check.integer("max_iterations", max_iterations, 1)
    check.number("rel_tol", rel_tol, 0.0)
    check.number("abs_tol", abs_tol, 0.0)
    check.choice("ordering", ordering, ORDERINGS)
    check.flag("damping", damping)
    check.number("lambda_init", lambda_init, 0.0, low_open=True)
    check.number("lambda_max", lambda_max, lambda_init)
    check.integer("line_search", line_search, 0, 64)
    check_linear_solver(linear_solver)
    if graph.n_poses == 1:
        c = graph.cost()
        return OptimizationResult(graph.poses.copy(), c, 0, True, "batch", c, np.array([c]))
    graph.check_connected()
    if linear_solver == "superlu":
        system = _NormalEquations(graph, ordering)
        solver = SuperLUSolver(system)
    else:
        # The fast paths compute their own fill-reducing ordering (once, with the symbolic
        # factorisation), so the unknowns are left in their natural order.
        system = _NormalEquations(graph, "NATURAL")
        solver = make_solver(resolve_linear_solver(linear_solver, system.nnz), system)
    poses = graph.poses.copy()
    cost = initial = graph.cost(poses)
    history = [cost]
    lam = 0.0
    converged = cost <= abs_tol
    iterations = 0
    try:
        while not converged and iterations < max_iterations:
            iterations += 1
            h, grad = system.assemble(poses)
            diag = h.diagonal()
            while True:
                if lam > 0.0:
                    hd = h.copy()
                    hd.data[system.diag] += lam * diag
                else:
                    hd = h
                step = solver.solve(hd, -grad)
                trial = system.apply(poses, step)
                trial_cost = graph.cost(trial)
                if trial_cost <= cost:
                    break
                if not damping:
                    break
                # Backtrack along the (damped) Gauss-Newton direction before damping more: far
                # from the optimum the direction is often right and only too long.
                for _ in range(line_search):
                    step = 0.5 * step
                    trial = system.apply(poses, step)
                    trial_cost = graph.cost(trial)
                    if trial_cost <= cost:
                        break
                if trial_cost <= cost:
                    break
                lam = lambda_init if lam == 0.0 else 10.0 * lam
                if lam > lambda_max:
                    trial, trial_cost = poses, cost
                    converged = True
                    break
            decrease = cost - trial_cost
            poses, cost = trial, trial_cost
            history.append(cost)
            if lam > 0.0 and not converged:
                lam = 0.0 if lam <= 10.0 * lambda_init else lam / 10.0
            if abs(decrease) <= rel_tol * max(cost, abs_tol) or cost <= abs_tol:
                converged = True
    finally:
        solver.close()
    return OptimizationResult.of(graph, poses, "batch", iterations, converged, initial, history)
