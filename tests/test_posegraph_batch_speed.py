"""The batch optimiser's linear solvers: qdldl's LDL^T, PARDISO (the mkl extra) and SuperLU."""

import numpy as np
import pytest

from slam_gym.posegraph import PoseGraph, manhattan_world, optimize
from slam_gym.posegraph import batch, linear_solvers

needs_pardiso = pytest.mark.skipif(linear_solvers._pypardiso is None, reason="pypardiso not installed")
FAST = ["qdldl", pytest.param("pardiso", marks=needs_pardiso)]


def _noisy(n, seed, place_edges=True):
    graph, _ = manhattan_world(n, seed=seed, place_edges=place_edges)
    rng = np.random.default_rng(seed)
    return graph.with_poses(graph.poses + np.vstack([np.zeros(3), rng.normal(size=(n - 1, 3)) * 0.1]))


def _position_only_pose():
    return PoseGraph(np.zeros((3, 3)), [0], [1], [[1.0, 0, 0]], [np.eye(3)],
                     position_i=[1], position_j=[2], position_measurements=[[1.0, 0.0]],
                     position_information=[np.eye(2)])


@pytest.mark.parametrize("solver", FAST)
@pytest.mark.parametrize("place_edges", [False, True])
def test_fast_solvers_and_superlu_reach_the_same_optimum(solver, place_edges):
    graph = _noisy(300, 3, place_edges)
    fast = optimize(graph, linear_solver=solver)
    slow = optimize(graph, linear_solver="superlu")
    assert fast.converged and slow.converged
    assert fast.iterations == slow.iterations
    assert fast.cost == pytest.approx(slow.cost, rel=1e-10)
    assert np.abs(fast.poses - slow.poses).max() < 1e-8
    assert np.allclose(fast.history, slow.history, rtol=1e-8)


@pytest.mark.parametrize("solver", FAST)
def test_fast_solvers_handle_the_damped_path_like_superlu(solver):
    graph, _ = manhattan_world(60, seed=7)
    rng = np.random.default_rng(0)
    poor = graph.poses.copy()
    poor[1:, 2] += rng.uniform(-np.pi, np.pi, size=59)
    poor_graph = graph.with_poses(poor)
    fast = optimize(poor_graph, linear_solver=solver, max_iterations=30)
    slow = optimize(poor_graph, linear_solver="superlu", max_iterations=30)
    assert np.all(np.diff(fast.history) <= 0)
    assert fast.converged == slow.converged
    assert fast.cost == pytest.approx(slow.cost, rel=1e-8)


def test_auto_picks_pardiso_for_large_systems_when_installed(monkeypatch):
    big, small = linear_solvers.PARDISO_MIN_NNZ, linear_solvers.PARDISO_MIN_NNZ - 1
    assert linear_solvers.resolve_linear_solver("superlu", big) == "superlu"
    monkeypatch.setattr(linear_solvers, "_pypardiso", object())
    assert linear_solvers.resolve_linear_solver("auto", big) == "pardiso"
    assert linear_solvers.resolve_linear_solver("auto", small) == "qdldl"
    monkeypatch.setattr(linear_solvers, "_pypardiso", None)
    assert linear_solvers.resolve_linear_solver("auto", big) == "qdldl"


def test_without_pypardiso_auto_is_qdldl_and_pardiso_is_refused(monkeypatch):
    graph = _noisy(80, 1)
    monkeypatch.setattr(linear_solvers, "_pypardiso", None)
    auto, qdldl = optimize(graph), optimize(graph, linear_solver="qdldl")
    assert auto.cost == qdldl.cost and auto.iterations == qdldl.iterations
    with pytest.raises(ValueError, match="needs the pypardiso"):
        optimize(graph, linear_solver="pardiso")


def test_unknown_linear_solver_rejected():
    graph, _ = manhattan_world(10, seed=1)
    with pytest.raises(ValueError, match="linear_solver"):
        optimize(graph, linear_solver="cholmod")


@pytest.mark.parametrize("solver", ["auto", "superlu", *FAST])
def test_singular_normal_equations_are_a_value_error_with_every_solver(solver):
    # optimize() refuses this graph up front (a pose no SE(2) edge orients); the solvers' own
    # singularity checks are what a graph singular in other ways meets.
    with pytest.raises(ValueError, match="singular|under-constrained"):
        batch.optimize_batch(_position_only_pose(), linear_solver=solver)
    with pytest.raises(ValueError, match="no SE\\(2\\) edge"):
        optimize(_position_only_pose(), linear_solver=solver)


@pytest.mark.parametrize("solver_name", FAST)
def test_zero_pivot_in_a_refactorisation_falls_back_to_superlu(solver_name):
    # qdldl's numeric refactorisation does not report a zero pivot; the backward-error check must.
    graph = _noisy(30, 2, place_edges=False)
    system = batch._NormalEquations(graph, "NATURAL")
    solver = linear_solvers.make_solver(solver_name, system)
    h, grad = system.assemble(graph.poses)
    assert np.allclose(h @ solver.solve(h, -grad), -grad)
    bad = h.copy()
    k = 4
    for col in range(bad.shape[1]):  # zero row and column k, keeping the pattern
        rows = bad.indices[bad.indptr[col]:bad.indptr[col + 1]]
        if col == k:
            bad.data[bad.indptr[col]:bad.indptr[col + 1]] = 0.0
        else:
            bad.data[bad.indptr[col] + np.flatnonzero(rows == k)] = 0.0
    rhs = -grad.copy()
    rhs[k] = 1.0  # inconsistent: no solution exists
    with pytest.raises(ValueError, match="singular"):
        solver.solve(bad, rhs)
    # The solver recovers for later, regular matrices.
    assert np.allclose(h @ solver.solve(h, -grad), -grad)
    solver.close()


@needs_pardiso
def test_pardiso_instances_are_reused_and_released():
    graph = _noisy(50, 4)
    first = optimize(graph, linear_solver="pardiso")
    pooled = list(linear_solvers._PARDISO_POOL)
    assert len(pooled) >= 1
    second = optimize(graph, linear_solver="pardiso")
    assert second.cost == first.cost
    assert linear_solvers._PARDISO_POOL == pooled
