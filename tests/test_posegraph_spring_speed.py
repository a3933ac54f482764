"""The coupled-mass spring integrator: same equilibrium as the diagonal-mass one, far fewer steps."""

import numpy as np
import pytest

from slam_gym.posegraph import manhattan_world, optimize
from slam_gym.posegraph.spring import _Springs


def _noisy(n, seed):
    graph, _ = manhattan_world(n, seed=seed, place_edges=True)
    rng = np.random.default_rng(seed)
    return graph.with_poses(graph.poses + np.vstack([np.zeros(3), rng.normal(size=(n - 1, 3)) * 0.1]))


def test_coupled_masses_reach_the_jacobi_equilibrium_in_far_fewer_steps():
    graph = _noisy(60, 4)
    coupled = optimize(graph, method="spring", tol=1e-9)
    jacobi = optimize(graph, method="spring", mass="jacobi", tol=1e-9, max_iterations=200000)
    assert coupled.converged and jacobi.converged
    assert coupled.iterations * 20 < jacobi.iterations
    assert np.all(np.diff(coupled.history) <= 0)
    assert np.abs(coupled.poses[:, :2] - jacobi.poses[:, :2]).max() < 1e-4
    springs = _Springs(graph)
    assert springs.energy_and_gradient(coupled.poses)[0] <= springs.energy_and_gradient(jacobi.poses)[0] + 1e-9


def test_coupled_equilibrium_has_vanishing_force():
    graph = _noisy(120, 5)
    result = optimize(graph, method="spring")
    assert result.converged
    springs = _Springs(graph)
    _, grad = springs.energy_and_gradient(result.poses)
    assert np.abs(grad[1:] / springs.masses(graph.poses)[1:]).max() <= 1e-6


def test_unknown_mass_rejected():
    graph, _ = manhattan_world(10, seed=1)
    with pytest.raises(ValueError, match="mass"):
        optimize(graph, method="spring", mass="lumped")
