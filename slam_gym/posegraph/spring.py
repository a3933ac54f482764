"""Physics-inspired spring/mass relaxation (the paper's heuristic ML estimator, refs. [2], [4], [5]).

Every pose is a mass, every edge a pair of springs whose rest state is the measurement:

* a translational spring pulling ``p_j`` toward where edge (i, j) puts it, ``p_i + R_i z_t``; its
  stiffness is the translation block of the edge information, and its extension is measured in
  the frame of pose i (the paper's eq. 7, ``C^T(phi_i) (X_j - X_i) - z_t``), so it also exerts a
  torque on pose i;
* a torsional spring on ``theta_j - theta_i - z_theta`` (wrapped) with stiffness ``Omega_thth``;
* position-only edges (eq. 13-15) are translational springs in the world frame, ``p_j - p_i - z``.

The translation-rotation cross terms of the information are dropped: as the paper says (Table I),
the spring estimator treats linear and torsional motion separately and ignores cross-correlations.
So its equilibrium is close to, not equal to, the ML optimum; ``result.cost`` is still reported as
the ML cost (GTSAM's) at the final poses.

Integration: damped semi-implicit Euler, ``v <- mu v - dt M^-1 dV/dx``, ``x <- x + dt v``. A step
that would raise the total energy ``V + 1/2 v^T M v`` is undone and the velocities are zeroed
(adaptive restart); only a step that fails from rest halves ``dt``, which grows back while steps
succeed; so the recorded total energy never increases. The first pose is held fixed (gauge).

Masses (``mass=``):

* ``"coupled"`` (default): the mass matrix is the spring network's own stiffness matrix (the
  Gauss-Newton Hessian ``J^T K J`` of the spring energy, translational and torsional springs, sparse
  and coupled between poses), re-assembled at the current poses whenever the motion is restarted from
  rest. Every normal mode then has a natural period of about one time step, so the long, soft bending
  modes of a long odometry chain (stiffness ratio ~1e7 against the local modes on 100-200-pose graphs)
  relax as fast as the stiff local ones. The equilibrium ``dV/dx = 0`` does not depend on the masses.
* ``"jacobi"``: diagonal per-pose masses, the stiffness each degree of freedom feels (a Jacobi scaling).
  This is the original integrator; on long chains it needs 1e3-1e5 steps and, because the soft modes
  barely move, its ``tol`` test can pass metres away from the equilibrium.

Either way convergence is the same test: no pose's Jacobi-scaled ``|force / mass_jacobi|`` exceeds
``tol``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from slam_gym import se2
from slam_gym import validation as check
from slam_gym.angles import wrap_angle

from .graph import PoseGraph
from .result import OptimizationResult


class _Springs:
    """Potential energy, forces and stiffness of the spring network of one graph."""

    def __init__(self, graph: PoseGraph):
        self.g = graph
        info = graph.information
        self.kt = np.ascontiguousarray(info[:, :2, :2])
        self.ktheta = np.ascontiguousarray(info[:, 2, 2])
        self.kp = np.ascontiguousarray(graph.position_information)
        self.zt = np.ascontiguousarray(graph.measurements[:, :2])
        self.zth = np.ascontiguousarray(graph.measurements[:, 2])
        self.zp = np.ascontiguousarray(graph.position_measurements)
        n, i, j = graph.n_poses, graph.i, graph.j
        pi, pj = graph.position_i, graph.position_j
        # One sparse scatter maps the stacked per-edge forces to the (3N,) gradient:
        # [world_u_x, world_u_y, w_x, w_y, torque_i, ktheta * rth].
        m, k = len(i), len(pi)
        rows = np.concatenate([3 * j, 3 * i, 3 * j + 1, 3 * i + 1, 3 * pj, 3 * pi, 3 * pj + 1,
                               3 * pi + 1, 3 * i + 2, 3 * j + 2])
        cols = np.concatenate([np.arange(m), np.arange(m), m + np.arange(m), m + np.arange(m),
                               2 * m + np.arange(k), 2 * m + np.arange(k), 2 * m + k + np.arange(k),
                               2 * m + k + np.arange(k), 2 * m + 2 * k + np.arange(m),
                               3 * m + 2 * k + np.arange(m)])
        vals = np.concatenate([np.ones(m), -np.ones(m), np.ones(m), -np.ones(m), np.ones(k),
                               -np.ones(k), np.ones(k), -np.ones(k), np.ones(m), np.ones(m)])
        self._scatter = sp.csr_matrix((vals, (rows, cols)), shape=(3 * n, 4 * m + 2 * k))
        self._forces = np.empty(4 * m + 2 * k)

    def energy_and_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        g = self.g
        i, j = g.i, g.j
        m, k = len(i), len(g.position_i)
        th = x[i, 2]
        c, s = np.cos(th), np.sin(th)
        d = x[j, :2] - x[i, :2]
        d0, d1 = d[:, 0], d[:, 1]
        q0 = c * d0 + s * d1
        q1 = c * d1 - s * d0
        r0 = q0 - self.zt[:, 0]
        r1 = q1 - self.zt[:, 1]
        kt = self.kt
        u0 = kt[:, 0, 0] * r0 + kt[:, 0, 1] * r1
        u1 = kt[:, 1, 0] * r0 + kt[:, 1, 1] * r1
        rth = wrap_angle(x[j, 2] - x[i, 2] - self.zth)
        krth = self.ktheta * rth
        f = self._forces
        f[:m] = c * u0 - s * u1
        f[m : 2 * m] = s * u0 + c * u1
        f[2 * m + 2 * k : 3 * m + 2 * k] = u0 * q1 - u1 * q0 - krth
        f[3 * m + 2 * k :] = krth
        energy = float(np.dot(r0, u0) + np.dot(r1, u1) + np.dot(krth, rth))
        if k:
            rp = x[g.position_j, :2] - x[g.position_i, :2] - self.zp
            w = np.einsum("eab,eb->ea", self.kp, rp)
            f[2 * m : 2 * m + k] = w[:, 0]
            f[2 * m + k : 2 * m + 2 * k] = w[:, 1]
            energy += float(np.einsum("ea,ea->", rp, w))
        grad = (self._scatter @ f).reshape(-1, 3)
        return 0.5 * energy, grad

    def masses(self, x: np.ndarray) -> np.ndarray:
        """Per-pose (N, 3) masses: the stiffness each degree of freedom feels at ``x``."""
        g = self.g
        n = g.n_poses
        tr = np.trace(self.kt, axis1=1, axis2=2)
        trp = np.trace(self.kp, axis1=1, axis2=2)
        lever = np.sum((x[g.j, :2] - x[g.i, :2]) ** 2, axis=1)
        m = np.zeros((n, 3))
        trans = np.bincount(g.i, tr, n) + np.bincount(g.j, tr, n)
        trans += np.bincount(g.position_i, trp, n) + np.bincount(g.position_j, trp, n)
        m[:, 0] = m[:, 1] = trans
        m[:, 2] = (
            np.bincount(g.i, self.ktheta + tr * lever, n) + np.bincount(g.j, self.ktheta, n)
        )
        # A pose with no spring on some axis feels no force there; any positive mass keeps the
        # division finite without moving it.
        return np.where(m > 0, m, 1.0)

    def stiffness(self, x: np.ndarray) -> sp.csc_matrix:
        """(3N, 3N) Gauss-Newton stiffness ``J^T K J`` of the spring network at ``x`` (PSD)."""
        g = self.g
        n, i, j = g.n_poses, g.i, g.j
        m = len(i)
        c, s = np.cos(x[i, 2]), np.sin(x[i, 2])
        d = x[j, :2] - x[i, :2]
        q0 = c * d[:, 0] + s * d[:, 1]
        q1 = c * d[:, 1] - s * d[:, 0]
        jac = np.zeros((m, 2, 6))  # d rt / d (x_i, x_j)
        jac[:, 0, 0], jac[:, 0, 1], jac[:, 1, 0], jac[:, 1, 1] = -c, -s, s, -c
        jac[:, 0, 2], jac[:, 1, 2] = q1, -q0
        jac[:, 0, 3], jac[:, 0, 4], jac[:, 1, 3], jac[:, 1, 4] = c, s, -s, c
        blocks = np.einsum("eai,eab,ebj->eij", jac, self.kt, jac)
        blocks[:, 2, 2] += self.ktheta
        blocks[:, 5, 5] += self.ktheta
        blocks[:, 2, 5] -= self.ktheta
        blocks[:, 5, 2] -= self.ktheta
        dofs = np.concatenate([3 * i[:, None] + np.arange(3), 3 * j[:, None] + np.arange(3)], axis=1)
        rows = [np.broadcast_to(dofs[:, :, None], blocks.shape).ravel()]
        cols = [np.broadcast_to(dofs[:, None, :], blocks.shape).ravel()]
        vals = [blocks.ravel()]
        if len(g.position_i):
            kp = self.kp
            pb = np.concatenate([np.concatenate([kp, -kp], 2), np.concatenate([-kp, kp], 2)], 1)
            pdofs = np.concatenate(
                [3 * g.position_i[:, None] + np.arange(2), 3 * g.position_j[:, None] + np.arange(2)],
                axis=1,
            )
            rows.append(np.broadcast_to(pdofs[:, :, None], pb.shape).ravel())
            cols.append(np.broadcast_to(pdofs[:, None, :], pb.shape).ravel())
            vals.append(pb.ravel())
        return sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n)
        )


class _CoupledMass:
    """Mass matrix = network stiffness on the free poses (pose 0 is the gauge), factorised once."""

    def __init__(self, springs: _Springs, x: np.ndarray, jacobi: np.ndarray):
        k = springs.stiffness(x)[3:, 3:]
        # A tiny diagonal share keeps it positive definite should some dof carry no stiffness.
        diag = jacobi.ravel()[3:]
        self.matrix = (k + sp.diags(1e-9 * diag)).tocsc()
        self._lu = spla.splu(self.matrix)
        self.n = x.shape[0]

    def accel(self, grad: np.ndarray, out: np.ndarray) -> np.ndarray:
        out[0] = 0.0
        out[1:] = -self._lu.solve(grad.ravel()[3:]).reshape(-1, 3)
        return out

    def kinetic(self, v: np.ndarray) -> float:
        f = v.ravel()[3:]
        return 0.5 * float(f @ (self.matrix @ f))


def optimize_spring(
    graph: PoseGraph,
    *,
    max_iterations: int = 50000,
    tol: float = 1e-6,
    dt: float = 1.0,
    momentum: float = 0.99,
    mass: str = "coupled",
) -> OptimizationResult:
    """Relax the spring network to equilibrium; see the module docstring.

    Args:
        max_iterations: cap on integration steps (accepted or not).
        tol: equilibrium when no pose's ``|force / mass|`` (a Jacobi step, with the diagonal
            masses, in metres and radians) exceeds this.
        dt: initial and largest time step, in units of the natural period.
        momentum: velocity retained per step (1 - damping); 0 gives (preconditioned) gradient
            descent.
        mass: "coupled" (the network stiffness as mass matrix; default) or "jacobi" (diagonal
            per-pose masses, the original integrator).

    ``history`` is the total energy (potential + kinetic) after each accepted step, starting with
    the initial potential energy; it is non-increasing by construction.
    """
    check.integer("max_iterations", max_iterations, 1)
    # Below 1e-12 m (or rad) an equilibrium cannot be told from rounding: such a tol only burns
    # max_iterations.
    check.number("tol", tol, 1e-12, 1.0)
    check.number("dt", dt, 0.0, 1e3, low_open=True)
    check.number("momentum", momentum, 0.0, 1.0, high_open=True)
    check.choice("mass", mass, ("coupled", "jacobi"))
    graph.check_connected()
    springs = _Springs(graph)
    x = graph.poses.copy()
    jacobi = springs.masses(x)
    inv_jacobi = 1.0 / jacobi
    inv_jacobi[0] = 0.0  # the gauge pose feels no force
    coupled = _CoupledMass(springs, x, jacobi) if mass == "coupled" else None
    potential, grad = springs.energy_and_gradient(x)
    v = np.zeros_like(x)
    accel = np.empty_like(x)
    at_rest = True
    total = potential
    history = [total]
    step_dt = dt
    converged = False
    iterations = 0
    while iterations < max_iterations:
        if np.abs(grad * inv_jacobi).max() <= tol:
            converged = True
            break
        iterations += 1
        if coupled is None:
            np.multiply(grad, -inv_jacobi, out=accel)
        else:
            coupled.accel(grad, accel)
        v_new = momentum * v + step_dt * accel
        x_new = x + step_dt * v_new
        pot_new, grad_new = springs.energy_and_gradient(x_new)
        if coupled is None:
            kinetic = 0.5 * float(np.sum(jacobi[1:] * v_new[1:] * v_new[1:]))
        else:
            kinetic = coupled.kinetic(v_new)
        total_new = pot_new + kinetic
        if total_new <= total:
            x, v, grad, potential, total = x_new, v_new, grad_new, pot_new, total_new
            at_rest = False
            history.append(total)
            step_dt = min(dt, 1.1 * step_dt)
        else:
            # Momentum overshot: restart from rest (adaptive restart); only a step that fails from
            # rest means dt itself is too long.
            if at_rest:
                step_dt *= 0.5
                if step_dt < 1e-12 * dt:
                    break
            elif coupled is not None:
                # Restarting from rest at new poses: re-assemble the masses there.
                coupled = _CoupledMass(springs, x, jacobi)
            v = np.zeros_like(v)
            at_rest = True
            # Having zeroed the velocities, the reference energy is the potential alone.
            total = potential
    poses = x
    return OptimizationResult.of(graph, poses, "spring", iterations, converged, graph.cost(), history)
