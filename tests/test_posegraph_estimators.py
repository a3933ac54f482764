"""The three estimators on synthetic graphs with known truth, and batch against a dense solve.

The reference residual here is written independently of the package: homogeneous matrices and
scipy's matrix logarithm, in additive global coordinates.
"""

import numpy as np
import pytest
from scipy.linalg import logm
from scipy.optimize import least_squares
from scipy.stats import chi2

from slam_gym.angles import wrap_angle
from slam_gym import se2
from slam_gym.posegraph import PoseGraph, chained_poses, manhattan_world, optimize


def hom(p):
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])


def homs(p):
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    m = np.zeros((len(p), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c
    m[:, :2, 2] = p[:, :2]
    m[:, 2, 2] = 1.0
    return m


def log_closed_form(m):
    """SE(2) log of homogeneous matrices: theta from atan2, rho = V(theta)^-1 t by a solve."""
    th = np.arctan2(m[:, 1, 0], m[:, 0, 0])
    a = np.where(np.abs(th) < 1e-9, 1.0, np.sin(th) / np.where(th == 0, 1, th))
    b = np.where(np.abs(th) < 1e-9, th / 2, (1 - np.cos(th)) / np.where(th == 0, 1, th))
    v = np.stack([np.stack([a, -b], -1), np.stack([b, a], -1)], -2)
    rho = np.linalg.solve(v, m[:, :2, 2:])[:, :, 0]
    return np.column_stack([rho, th])


def log_matrix(m):
    out = []
    for mk in m:
        lg = np.real(logm(mk))
        out.append([lg[0, 2], lg[1, 2], lg[1, 0]])
    return np.array(out)


def ref_residuals(graph, poses, log=log_closed_form):
    """Whitened residual vector of the whole graph: L^T Log(Z^-1 X_i^-1 X_j), L L^T = Omega."""
    out = []
    if graph.n_edges:
        m = np.linalg.inv(homs(graph.measurements)) @ np.linalg.inv(homs(poses[graph.i])) @ homs(
            poses[graph.j]
        )
        r = log(m)
        chol = np.linalg.cholesky(graph.information)
        out.append(np.einsum("eba,eb->ea", chol, r).ravel())
    for e in range(graph.n_position_edges):
        r = poses[graph.position_j[e], :2] - poses[graph.position_i[e], :2] - graph.position_measurements[e]
        out.append(np.linalg.cholesky(graph.position_information[e]).T @ r)
    return np.concatenate(out)


def test_reference_logs_agree():
    graph, _ = random_graph(12, seed=2, n_loops=5)
    x = graph.poses + np.random.default_rng(0).normal(size=graph.poses.shape) * 0.3
    assert np.allclose(ref_residuals(graph, x), ref_residuals(graph, x, log=log_matrix), atol=1e-9)


def random_graph(n, seed, n_loops, place=False):
    """Big turns and correlated (anisotropic) information, so the residual convention matters."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((n, 3))
    for k in range(1, n):
        step = np.array([1.0 + rng.random(), rng.normal() * 0.3, rng.uniform(-1.5, 1.5)])
        c, s = np.cos(truth[k - 1, 2]), np.sin(truth[k - 1, 2])
        truth[k] = truth[k - 1] + [c * step[0] - s * step[1], s * step[0] + c * step[1], step[2]]
    pairs = [(k - 1, k) for k in range(1, n)]
    loops = set()
    while len(loops) < n_loops:
        a, b = sorted(rng.choice(n, 2, replace=False))
        if b - a > 2:
            loops.add((int(a), int(b)))
    se2_pairs = pairs + ([] if place else sorted(loops))
    covs = []
    for _ in se2_pairs:
        a = rng.normal(size=(3, 3))
        cov = a @ a.T * 1e-4 + np.diag([2e-4, 2e-4, 1e-4])
        covs.append(cov)
    i = np.array([p[0] for p in se2_pairs])
    j = np.array([p[1] for p in se2_pairs])
    noise = np.array([np.linalg.cholesky(c) @ rng.normal(size=3) for c in covs])
    z = se2.compose(se2.between(truth[i], truth[j]), se2.exp(noise))
    extra = {}
    if place:
        pi = np.array([p[0] for p in sorted(loops)])
        pj = np.array([p[1] for p in sorted(loops)])
        pcov = np.array([[4e-3, 1e-3], [1e-3, 2e-3]])
        pz = truth[pj, :2] - truth[pi, :2] + rng.multivariate_normal([0, 0], pcov, size=len(pi))
        extra = dict(position_i=pi, position_j=pj, position_measurements=pz,
                     position_information=np.repeat(np.linalg.inv(pcov)[None], len(pi), axis=0))
    info = np.array([np.linalg.inv(c) for c in covs])
    graph = PoseGraph(chained_poses(n, i, j, z, truth[0]), i, j, z, info, **extra)
    return graph, truth


def dense_solve(graph):
    x0 = graph.poses[1:].ravel()

    def fun(x):
        return ref_residuals(graph, np.vstack([graph.poses[:1], x.reshape(-1, 3)]))

    sol = least_squares(fun, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    poses = np.vstack([graph.poses[:1], sol.x.reshape(-1, 3)])
    return poses, 0.5 * float(fun(sol.x) @ fun(sol.x))


def global_fisher(graph, poses):
    """J^T J of the whitened reference residual in global coordinates of poses 1..N-1."""
    x = poses[1:].ravel()
    h = 1e-6
    cols = []
    for k in range(len(x)):
        d = np.zeros_like(x)
        d[k] = h
        plus = np.vstack([poses[:1], (x + d).reshape(-1, 3)])
        minus = np.vstack([poses[:1], (x - d).reshape(-1, 3)])
        cols.append((ref_residuals(graph, plus) - ref_residuals(graph, minus)) / (2 * h))
    jac = np.array(cols).T
    return jac.T @ jac


def nees(estimate, truth, fisher):
    e = estimate[1:] - truth[1:]
    e[:, 2] = wrap_angle(e[:, 2])
    e = e.ravel()
    return float(e @ fisher @ e)


@pytest.mark.parametrize("place", [False, True])
def test_batch_matches_dense_least_squares(place):
    graph, _ = random_graph(12, seed=5 if place else 2, n_loops=5, place=place)
    ours = optimize(graph, method="batch")
    ref_poses, ref_cost = dense_solve(graph)
    assert ours.converged
    assert ours.cost == pytest.approx(ref_cost, rel=1e-9)
    diff = ours.poses - ref_poses
    diff[:, 2] = wrap_angle(diff[:, 2])
    assert np.abs(diff).max() < 1e-6
    # The independent residual and the package agree on the cost definition too.
    r = ref_residuals(graph, ours.poses)
    assert 0.5 * r @ r == pytest.approx(ours.cost, rel=1e-9)


@pytest.mark.parametrize("method", ["batch", "iekf", "spring"])
@pytest.mark.parametrize("place", [False, True])
def test_estimators_recover_truth_within_chi_square_bound(method, place):
    """e^T I e ~ chi2(3(N-1)) for an efficient estimator (I: Fisher information at the truth)."""
    graph, truth = random_graph(30, seed=11, n_loops=12, place=place)
    fisher = global_fisher(graph, truth)
    bound = chi2.ppf(0.9999, 3 * (graph.n_poses - 1))
    # The bound is discriminating: the odometry-only estimate is far outside it.
    assert nees(graph.poses, truth, fisher) > 2 * bound
    result = optimize(graph, method=method)
    assert result.converged
    assert nees(result.poses, truth, fisher) < bound
    assert result.cost < graph.cost()


@pytest.mark.parametrize("method", ["batch", "iekf", "spring"])
def test_gauge_first_pose_unchanged(method):
    graph, _ = manhattan_world(80, seed=3)
    # Move the whole estimate rigidly, so the first pose is off the origin with an angle > pi.
    graph = graph.with_poses(se2.compose(np.array([1.5, -2.0, 3.5]), graph.poses))
    result = optimize(graph, method=method)
    assert result.converged
    assert np.array_equal(result.poses[0], graph.poses[0])
    assert result.cost < graph.cost()


def test_batch_recovers_from_poor_initial_estimate():
    graph, _ = manhattan_world(200, seed=7)
    good = optimize(graph)
    rng = np.random.default_rng(0)
    poor = graph.poses.copy()
    poor[1:] += rng.normal(size=(199, 3)) * [2.0, 2.0, 0.5]
    damped = optimize(graph.with_poses(poor))
    assert damped.converged
    assert damped.cost == pytest.approx(good.cost, rel=1e-8)
    assert np.all(np.diff(damped.history) <= 0)


def test_damping_keeps_the_cost_monotone_where_gauss_newton_is_not():
    graph, _ = manhattan_world(60, seed=7)
    rng = np.random.default_rng(0)
    poor = graph.poses.copy()
    poor[1:, 2] += rng.uniform(-np.pi, np.pi, size=59)  # headings scrambled: far from any basin
    poor_graph = graph.with_poses(poor)
    plain = optimize(poor_graph, damping=False, max_iterations=30)
    damped = optimize(poor_graph, max_iterations=30)
    assert np.any(np.diff(plain.history) > 0)
    assert np.all(np.diff(damped.history) <= 0)
    assert damped.converged
    assert damped.cost <= plain.cost * (1 + 1e-9)


def test_batch_orderings_agree():
    graph, _ = manhattan_world(150, seed=2, place_edges=True)
    costs = [optimize(graph, ordering=o).cost for o in ("pose_mmd", "MMD_AT_PLUS_A", "COLAMD", "NATURAL")]
    assert np.allclose(costs, costs[0], rtol=1e-10)
    with pytest.raises(ValueError, match="ordering"):
        optimize(graph, ordering="metis")


@pytest.mark.parametrize("method", ["batch", "spring", "iekf"])
@pytest.mark.parametrize("start", [np.zeros((3, 3)), np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])])
def test_position_only_pose_without_heading_is_a_value_error(method, start):
    """Every method refuses a pose that only position edges reach, whatever the initial estimate
    (Levenberg-Marquardt damping would otherwise return its heading unchanged, as if solved)."""
    graph = PoseGraph(start, [0], [1], [[1.0, 0, 0]], [np.eye(3)],
                      position_i=[1], position_j=[2], position_measurements=[[1.0, 0.0]],
                      position_information=[np.eye(2)])
    with pytest.raises(ValueError, match="pose 2 .*no SE\\(2\\) edge"):
        optimize(graph, method=method)


@pytest.mark.parametrize("method", ["batch", "spring", "iekf"])
def test_a_graph_of_position_edges_only_is_refused_alike(method):
    graph = PoseGraph(np.array([[0.0, 0, 0], [1, 0, 0]]), [], [], np.zeros((0, 3)), np.zeros((0, 3, 3)),
                      position_i=[0], position_j=[1], position_measurements=[[1.0, 0.0]],
                      position_information=[np.eye(2)])
    with pytest.raises(ValueError, match="no SE\\(2\\) edge"):
        optimize(graph, method=method)


@pytest.mark.parametrize("method", ["batch", "spring", "iekf"])
def test_coordinates_beyond_arithmetic_are_refused(method):
    graph = PoseGraph(np.array([[0.0, 0, 0], [1e308, 0, 0]]), [0], [1], [[1.0, 0, 0]], [np.eye(3)])
    with pytest.raises(ValueError, match="beyond"):
        optimize(graph, method=method)


@pytest.mark.parametrize("method, options, name", [
    ("batch", {"max_iterations": -1}, "max_iterations"), ("batch", {"rel_tol": float("nan")}, "rel_tol"),
    ("batch", {"lambda_init": -1.0}, "lambda_init"), ("batch", {"damping": "no"}, "damping"),
    ("batch", {"ordering": "best"}, "ordering"), ("spring", {"tol": float("nan")}, "tol"),
    ("spring", {"tol": 1e-300}, "tol"), ("spring", {"max_iterations": 0}, "max_iterations"),
    ("iekf", {"tol": float("nan")}, "tol"), ("iekf", {"iterations": 1.5}, "iterations"),
])
def test_bad_option_values_are_named(method, options, name):
    graph = PoseGraph(np.array([[0.0, 0, 0], [1, 0, 0]]), [0], [1], [[1.0, 0, 0]], [np.eye(3)])
    with pytest.raises(ValueError, match=name):
        optimize(graph, method=method, **options)
