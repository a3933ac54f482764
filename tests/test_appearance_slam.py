"""slam="appearance": nodes every 0.3 m, KLT revisits on the ring images, pose-graph estimates."""

import math

import gymnasium as gym
import numpy as np
import pytest

from slam_gym.angles import wrap_angle
from slam_gym.posegraph import chained_poses

LOOP = [(15.3, 4.7), (15.3, 9.3), (4.7, 9.3), (4.7, 4.7)]  # the office corridor ring


def drive_corridor_loop(env, steps):
    """A test-side waypoint follower on the true pose (the SLAM never sees it)."""
    obs, info = env.reset(seed=0)
    k, infos = 0, []
    for _ in range(steps):
        x, y, th = info["true_pose"]
        gx, gy = LOOP[k % 4]
        if math.hypot(gx - x, gy - y) < 0.3:
            k += 1
            gx, gy = LOOP[k % 4]
        err = wrap_angle(math.atan2(gy - y, gx - x) - th)
        turn, fwd = float(np.clip(2 * err, -1, 1)), max(0.0, 1 - abs(err))
        obs, _, _, _, info = env.step(np.clip([fwd - turn / 2, fwd + turn / 2], -1, 1).astype(np.float32))
        infos.append(info)
    return infos


@pytest.fixture(scope="module", params=["batch", "iekf", "spring"])
def loop_run(request):
    env = gym.make("ScoutSLAM-v0", slam="appearance", estimator=request.param, max_episode_steps=5000,
                   encoder_noise_deg_s=40.0)
    infos = drive_corridor_loop(env, 1700)
    yield request.param, env.unwrapped, infos
    env.close()


def test_revisits_are_found_and_none_is_false(loop_run):
    _, env, infos = loop_run
    slam = env.slam
    assert len(slam.revisits) >= 10
    assert sum(i["n_false_associations"] for i in infos) == 0
    assert infos[-1]["n_features"] == len(slam.landmark_nodes) > 0


def test_nodes_are_spaced_by_odometric_travel(loop_run):
    _, env, _ = loop_run
    slam = env.slam
    travel = np.array([np.hypot(*z[:2]) for _, _, z, _ in slam.odometry_edges])
    # 0.3 m of travel plus at most one step (2.5 cm); at corners the chord is shorter than the arc.
    assert np.all(travel < 0.33) and 0.29 < np.median(travel) < 0.33 and np.all(travel > 0.1)


def test_estimate_beats_dead_reckoning_on_the_revisited_places(loop_run):
    method, env, infos = loop_run
    est = env._adapter
    slam = env.slam
    nodes = slam.landmark_nodes
    truth = est._node_truth.view[nodes]
    i, j, z, _ = (np.array(v) for v in zip(*slam.odometry_edges))
    dead_reckoning = chained_poses(slam.n_nodes, i, j, z, slam.node_poses[0])[nodes, :2]
    dr_error = np.sqrt(np.mean(np.sum((dead_reckoning - truth) ** 2, axis=1)))
    map_error = infos[-1]["map_error"]
    assert map_error == pytest.approx(np.sqrt(np.mean(np.sum((np.array(slam.node_poses)[nodes, :2] - truth) ** 2, 1))))
    assert map_error < 0.8 * dr_error, (method, map_error, dr_error)


@pytest.mark.parametrize("estimator", ["batch", "spring"])
def test_windowed_revisits_track_the_full_solve_at_bounded_cost(estimator):
    """Past ``incremental_from`` nodes a revisit moves only the last ``window`` nodes, and the
    whole graph is re-solved each time it has grown by ``full_solve_growth``: the estimate stays
    near the full solve's, the map is as good, and the nodes a step's solve moves stay bounded."""
    from slam_gym.posegraph import optimize

    def run(settings):
        env = gym.make("ScoutSLAM-v0", slam="appearance", camera_shape=(40, 256),
                       slam_config={"estimator": estimator, **settings})
        infos = drive_corridor_loop(env, 3200)
        slam = env.unwrapped.slam
        return slam, infos[-1]

    windowed, info = run({"incremental_from": 100, "window": 40, "full_solve_growth": 0.25})
    whole, info_whole = run({"incremental_from": None})
    assert windowed.n_nodes > 200 and len(windowed.revisits) > 50
    assert windowed.revisits == whole.revisits  # the same places recognised
    full = optimize(windowed.graph(), method=estimator).poses
    deviation = np.hypot(*(full[:, :2] - np.array(windowed.node_poses)[:, :2]).T)
    assert deviation.max() < 0.25, deviation.max()
    assert info["map_error"] < 1.2 * info_whole["map_error"] + 0.02
    # A windowed step moves at most ``window`` nodes; whole solves come about every 25% of growth.
    assert windowed.solved_nodes <= 40 or windowed.solved_nodes == windowed.n_nodes
    windowed.solve_full()
    assert np.allclose(np.array(windowed.node_poses), full, atol=1e-3)  # the full solve, to its tolerance


@pytest.mark.parametrize("u, q, needle", [
    ([np.nan, 0.0, 0.0], np.eye(3) * 1e-4, "u must be finite"),
    ([0.1, 0.0], np.eye(3) * 1e-4, "u must have shape (3,)"),
    ([1e300, 0.0, 0.0], np.eye(3) * 1e-4, "u must lie within"),
    ([0.1, 0.0, 0.0], -np.eye(3) * 1e-4, "q must be positive semi-definite"),
    ([0.1, 0.0, 0.0], np.eye(2), "q must have shape (3, 3)"),
])
def test_bad_appearance_steps_are_refused_before_the_map_changes(u, q, needle):
    import re

    from slam_gym.slam.appearance import AppearanceSLAM

    slam = AppearanceSLAM()
    before = slam._current()[0].copy()
    with pytest.raises(ValueError, match=re.escape(needle)):
        slam.step(u, q, np.zeros((40, 256, 3), np.uint8))
    np.testing.assert_array_equal(slam._current()[0], before)
    with pytest.raises(TypeError, match="AppearanceSLAMConfig"):
        AppearanceSLAM(config={"estimator": "iekf"})
    with pytest.raises(ValueError, match="pose0"):
        slam.reset([np.nan, 0.0, 0.0])
