"""The spring/mass relaxation: its energy never increases and it settles near the ML optimum."""

import numpy as np
import pytest

from slam_gym.posegraph import manhattan_world, optimize
from slam_gym.posegraph.spring import _Springs


@pytest.mark.parametrize("momentum", [0.0, 0.9, 0.99])
def test_total_energy_is_non_increasing(momentum):
    graph, _ = manhattan_world(120, seed=5, place_edges=True)
    rng = np.random.default_rng(1)
    graph = graph.with_poses(graph.poses + np.vstack([np.zeros(3), rng.normal(size=(119, 3)) * 0.3]))
    result = optimize(graph, method="spring", momentum=momentum, max_iterations=3000)
    energy = result.history
    assert len(energy) > 10
    assert np.all(np.diff(energy) <= 0)
    assert energy[0] == pytest.approx(_Springs(graph).energy_and_gradient(graph.poses)[0])
    assert energy[-1] < 0.01 * energy[0]


def test_spring_energy_gradient_matches_finite_differences():
    graph, _ = manhattan_world(30, seed=2, place_edges=True)
    springs = _Springs(graph)
    x = graph.poses + np.random.default_rng(0).normal(size=graph.poses.shape) * 0.1
    _, grad = springs.energy_and_gradient(x)
    h = 1e-6
    for k, c in [(3, 0), (7, 1), (12, 2), (29, 2)]:
        d = np.zeros_like(x)
        d[k, c] = h
        num = (springs.energy_and_gradient(x + d)[0] - springs.energy_and_gradient(x - d)[0]) / (2 * h)
        assert grad[k, c] == pytest.approx(num, rel=1e-5, abs=1e-6)


def test_equilibrium_is_near_the_ml_optimum_with_diagonal_information():
    # Without translation-rotation cross terms the spring energy differs from the ML cost only by
    # the residual convention (second order), so the equilibria nearly coincide.
    graph, _ = manhattan_world(150, seed=8)
    spring = optimize(graph, method="spring")
    batch = optimize(graph)
    assert spring.converged
    assert spring.cost >= batch.cost
    assert spring.cost == pytest.approx(batch.cost, rel=1e-5)
    assert np.abs(spring.poses[:, :2] - batch.poses[:, :2]).max() < 1e-2
