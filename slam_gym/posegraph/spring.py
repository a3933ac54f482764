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

Integration: damped semi-implicit Euler, ``v <- mu v - dt M^-1 dV/dx``, ``x <- x + dt v``, masses
``M`` from the spring stiffnesses attached to each pose (a Jacobi scaling, so one time step is about
one natural period whatever the units of the information). A step that would raise the total energy
``V + 1/2 v^T M v`` is undone, the velocities are zeroed and ``dt`` halved, so the recorded total
energy never increases; ``dt`` grows back while steps succeed. The first pose is held fixed (gauge).
"""

from __future__ import annotations

import numpy as np

from . import se2
from .graph import PoseGraph
from .result import OptimizationResult


class _Springs:
    """Potential energy and forces of the spring network of one graph."""

    def __init__(self, graph: PoseGraph):
        self.g = graph
        info = graph.information
        self.kt = info[:, :2, :2]
        self.ktheta = info[:, 2, 2]
        self.kp = graph.position_information

    def energy_and_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        g = self.g
        i, j = g.i, g.j
        c, s = np.cos(x[i, 2]), np.sin(x[i, 2])
        d = x[j, :2] - x[i, :2]
        q = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        rt = q - g.measurements[:, :2]
        rth = se2.wrap_angle(x[j, 2] - x[i, 2] - g.measurements[:, 2])
        u = np.einsum("eab,eb->ea", self.kt, rt)
        rp = x[g.position_j, :2] - x[g.position_i, :2] - g.position_measurements
        w = np.einsum("eab,eb->ea", self.kp, rp)
        energy = 0.5 * (
            float(np.einsum("ea,ea->", rt, u))
            + float(np.dot(self.ktheta * rth, rth))
            + float(np.einsum("ea,ea->", rp, w))
        )
        n = g.n_poses
        grad = np.zeros((n, 3))
        world_u = np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]], axis=1)
        torque_i = u[:, 0] * q[:, 1] - u[:, 1] * q[:, 0] - self.ktheta * rth
        for col in range(2):
            grad[:, col] += np.bincount(j, world_u[:, col], n) - np.bincount(i, world_u[:, col], n)
            grad[:, col] += np.bincount(g.position_j, w[:, col], n) - np.bincount(
                g.position_i, w[:, col], n
            )
        grad[:, 2] += np.bincount(i, torque_i, n) + np.bincount(j, self.ktheta * rth, n)
        return energy, grad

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


def optimize_spring(
    graph: PoseGraph,
    *,
    max_iterations: int = 50000,
    tol: float = 1e-6,
    dt: float = 1.0,
    momentum: float = 0.99,
) -> OptimizationResult:
    """Relax the spring network to equilibrium; see the module docstring.

    Args:
        max_iterations: cap on integration steps (accepted or not).
        tol: equilibrium when no pose's ``|force / mass|`` (a Jacobi step, in metres and radians)
            exceeds this.
        dt: initial and largest time step, in units of the Jacobi-scaled natural period.
        momentum: velocity retained per step (1 - damping); 0 gives gradient descent.

    ``history`` is the total energy (potential + kinetic) after each accepted step, starting with
    the initial potential energy; it is non-increasing by construction.
    """
    if not 0.0 <= momentum < 1.0:
        raise ValueError(f"momentum must be in [0, 1), got {momentum}")
    if dt <= 0.0:
        raise ValueError(f"dt must be positive, got {dt}")
    graph.check_connected()
    springs = _Springs(graph)
    x = graph.poses.copy()
    mass = springs.masses(x)
    free = np.ones((graph.n_poses, 1))
    free[0] = 0.0
    potential, grad = springs.energy_and_gradient(x)
    v = np.zeros_like(x)
    total = potential
    history = [total]
    step_dt = dt
    converged = False
    iterations = 0
    while iterations < max_iterations:
        accel = -free * grad / mass
        if np.abs(accel).max() <= tol:
            converged = True
            break
        iterations += 1
        v_new = momentum * v + step_dt * accel
        x_new = x + step_dt * v_new
        pot_new, grad_new = springs.energy_and_gradient(x_new)
        total_new = pot_new + 0.5 * float(np.sum(mass * v_new * v_new))
        if total_new <= total:
            x, v, grad, potential, total = x_new, v_new, grad_new, pot_new, total_new
            history.append(total)
            step_dt = min(dt, 1.1 * step_dt)
        else:
            # Momentum overshot: restart from rest (adaptive restart); only a step that fails from
            # rest means dt itself is too long.
            if not np.any(v):
                step_dt *= 0.5
                if step_dt < 1e-12 * dt:
                    break
            v = np.zeros_like(v)
            # Having zeroed the velocities, the reference energy is the potential alone.
            total = potential
    poses = x
    poses[1:, 2] = se2.wrap_angle(poses[1:, 2])
    poses[0] = graph.poses[0]
    return OptimizationResult(
        poses=poses,
        cost=graph.cost(poses),
        iterations=iterations,
        converged=converged,
        method="spring",
        initial_cost=graph.cost(),
        history=np.array(history),
    )
