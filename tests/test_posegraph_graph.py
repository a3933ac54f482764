"""PoseGraph validation, building helpers and the cost definition."""

import numpy as np
import pytest

from slam_gym.posegraph import METHODS, PoseGraph, optimize
from slam_gym import se2

I3 = np.eye(3)


def small_graph():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 0.3], [1.8, 1.0, 1.4]])
    return PoseGraph(poses, [0, 1], [1, 2], [[1.0, 0.0, 0.3], [1.0, 0.5, 1.0]], [I3 * 10, I3 * 20])


def test_cost_is_half_weighted_squared_log_residuals():
    g = small_graph().add_position_edge(0, 2, np.diag([4.0, 9.0]), measurement=(1.5, 1.2))
    x = g.poses
    expected = 0.0
    for e in range(2):
        r = se2.log(se2.between(g.measurements[e], se2.between(x[g.i[e]], x[g.j[e]])))
        expected += 0.5 * r @ g.information[e] @ r
    rp = x[2, :2] - x[0, :2] - np.array([1.5, 1.2])
    expected += 0.5 * (4.0 * rp[0] ** 2 + 9.0 * rp[1] ** 2)
    assert g.cost() == pytest.approx(expected, rel=1e-14)
    assert g.cost(x + 0.1) != pytest.approx(expected)


def test_arrays_are_read_only_and_helpers_return_new_graphs():
    g = small_graph()
    with pytest.raises(ValueError):
        g.poses[0, 0] = 1.0
    g2 = g.add_edge(0, 2, [1.8, 1.0, 1.4], I3).add_pose([3.0, 1.0, 0.0])
    assert (g.n_edges, g.n_poses) == (2, 3)
    assert (g2.n_edges, g2.n_poses) == (3, 4)
    assert g2.ids[-1] == 3
    g3 = g2.add_position_edge(3, 1, np.eye(2))
    assert g3.n_position_edges == 1 and np.array_equal(g3.position_measurements[0], [0.0, 0.0])


@pytest.mark.parametrize(
    "change,message",
    [
        (dict(information=[I3, -I3]), "not positive definite"),
        (dict(information=[I3, np.array([[1.0, 2.0, 0], [0, 1, 0], [0, 0, 1]])]), "not symmetric"),
        (dict(j=[1, 1]), "to itself"),
        (dict(j=[1, 3]), "outside 0..2"),
        (dict(measurements=[[1.0, 0.0, np.nan], [1.0, 0.0, 0.0]]), "not finite"),
        (dict(poses=np.zeros((3, 2))), "poses must have shape"),
        (dict(ids=[0, 1, 1]), "unique"),
    ],
)
def test_construction_validates(change, message):
    fields = dict(
        poses=np.zeros((3, 3)),
        i=[0, 1],
        j=[1, 2],
        measurements=np.zeros((2, 3)),
        information=[I3, I3],
    )
    fields.update(change)
    with pytest.raises(ValueError, match=message):
        PoseGraph(**fields)


def test_position_information_validated():
    with pytest.raises(ValueError, match="position_information.*not positive definite"):
        small_graph().add_position_edge(0, 2, np.diag([1.0, 0.0]))


def test_from_edges_chains_odometry():
    g = PoseGraph.from_edges([0, 1], [1, 2], [[1.0, 0.0, np.pi / 2], [1.0, 0.0, 0.0]], [I3, I3])
    assert np.allclose(g.poses, [[0, 0, 0], [1, 0, np.pi / 2], [1, 1, np.pi / 2]])
    assert g.cost() == pytest.approx(0.0, abs=1e-25)


def test_from_edges_refuses_poses_the_edges_overrun_and_graphs_of_no_pose():
    for kwargs, needle in ((dict(n_poses=1), r"n_poses=1 must be in \[2, "), (dict(n_poses=10**10), "n_poses=10000000000"),
                           (dict(n_poses=2.0), "n_poses=2.0 must be an integer")):
        with pytest.raises(ValueError, match=needle):
            PoseGraph.from_edges([0], [1], [[1.0, 0.0, 0.0]], [I3], **kwargs)
    with pytest.raises(ValueError, match="edge indices must be integers"):
        PoseGraph.from_edges([0.7], [1], [[1.0, 0.0, 0.0]], [I3])
    assert len(PoseGraph.from_edges([0.0], [1.0], [[1.0, 0.0, 0.0]], [I3]).poses) == 2  # read by np.loadtxt
    with pytest.raises(ValueError, match="at least one pose"):
        PoseGraph.from_edges([], [], np.zeros((0, 3)), np.zeros((0, 3, 3)))
    assert len(PoseGraph.from_edges([], [], np.zeros((0, 3)), np.zeros((0, 3, 3)), n_poses=1).poses) == 1


def test_unknown_method_and_option_are_value_errors():
    g = small_graph()
    with pytest.raises(ValueError, match="'batch', 'iekf', 'spring'"):
        optimize(g, method="lm")
    with pytest.raises(ValueError, match="unknown method"):
        optimize(g, method=["batch"])
    with pytest.raises(ValueError, match="unknown option.*'max_iter'.*max_iterations"):
        optimize(g, method="batch", max_iter=3)
    assert set(METHODS) == {"batch", "iekf", "spring"}


@pytest.mark.parametrize("method", ["batch", "iekf", "spring"])
def test_disconnected_or_unplaceable_graph_is_a_value_error(method):
    g = PoseGraph(np.zeros((4, 3)), [0, 2], [1, 3], np.ones((2, 3)), [I3, I3])
    with pytest.raises(ValueError):
        optimize(g, method=method)
