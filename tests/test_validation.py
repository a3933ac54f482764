"""Bad input is a clear ValueError that names the problem, never a crash deep in numpy."""

import gymnasium as gym
import numpy as np
import pytest

from slam_gym.config import KEYWORDS
from slam_gym.envs import ScoutSLAMEnv


@pytest.mark.parametrize(
    "kwargs,names",
    [
        ({"lay0ut": "office"}, ["lay0ut", "layout"]),
        ({"slam": "fastslam"}, ["slam", "ekf", "appearance", "odometry"]),
        ({"association": "icp"}, ["association", "jcbb", "nn", "known"]),
        ({"estimator": "ceres"}, ["estimator", "batch", "iekf", "spring"]),
        ({"layout": "castle"}, ["layout", "office", "random"]),
        ({"memory_limit": 0}, ["memory_limit"]),
        ({"memory_limit": 2.5}, ["memory_limit"]),
        ({"freshness_probability": 1.5}, ["freshness_probability"]),
        ({"encoder_noise_deg_s": -1.0}, ["encoder_noise_deg_s"]),
        ({"encoder_noise_deg_s": float("nan")}, ["encoder_noise_deg_s"]),
        ({"feature_distinctiveness": "vivid"}, ["feature_distinctiveness", "distinct", "normal"]),
        ({"feature_distinctiveness": 2.0}, ["feature_distinctiveness"]),
        ({"camera_shape": (40,)}, ["camera_shape"]),
        ({"camera_shape": (40, 250)}, ["camera_shape", "multiple of 4"]),
        ({"camera_shape": (10, 256)}, ["camera_shape"]),
        ({"render_mode": "ascii"}, ["render_mode", "rgb_array", "human"]),
        ({"observation_keys": ("image", "lidar")}, ["observation_keys", "lidar"]),
        ({"max_episode_steps": 0}, ["max_episode_steps"]),
        ({"clutter_rate": -0.1}, ["clutter_rate"]),
        ({"sensor_range": 0.05}, ["sensor_range", "0.1"]),
        ({"slam": "odometry", "memory_limit": 3}, ["memory_limit", "'ekf'", "'odometry'"]),
        ({"slam": "appearance", "association": "nn"}, ["association", "'ekf'", "'appearance'"]),
        ({"estimator": "iekf"}, ["estimator", "'appearance'", "'ekf'"]),
        ({"slam": "appearance", "slam_config": {"recognizer": {"profile_bands": 64}}}, ["profile_bands", "camera_shape"]),
        ({"slam": "appearance", "slam_config": {"place_sigma": 1e-160}}, ["place_sigma"]),
        ({"report_timing": "yes"}, ["report_timing"]),
        ({"encoder_noise_deg_s": 10**400}, ["encoder_noise_deg_s", "finite"]),  # an int no float holds
        ({"slam_config": {"sensor": {"max_range": 10**400}}}, ["sensor.max_range", "finite"]),
        ({"slam_config": {"memory": {"limit": 10**400}}}, ["memory.limit", "64-bit"]),  # numpy holds none
        ({"slam_config": {"gates": {"max_nodes": 10**5000}}}, ["gates.max_nodes", "bits"]),  # no repr
    ],
)
def test_bad_keywords_name_the_setting_and_what_is_allowed(kwargs, names):
    with pytest.raises(ValueError) as err:
        ScoutSLAMEnv(**kwargs)
    for name in names:
        assert name in str(err.value)


def test_gym_make_passes_keywords_through_to_validation():
    with pytest.raises(ValueError, match="slam"):
        gym.make("ScoutSLAM-v0", slam="nope")
    assert "encoder_noise_deg_s" in KEYWORDS and "feature_distinctiveness" in KEYWORDS


def test_every_slam_mode_builds_and_steps():
    for mode in ("ekf", "appearance", "odometry", None):
        env = ScoutSLAMEnv(slam=mode, camera_shape=(36, 64))
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.full(2, 0.5))
        assert np.isfinite(info["pose_error"]), mode


@pytest.fixture
def env():
    e = ScoutSLAMEnv(slam="odometry")
    e.reset(seed=0)
    return e


@pytest.mark.parametrize(
    "action,message",
    [
        ([np.nan, 0.0], "finite"),
        ([np.inf, 0.0], "finite"),
        ([0.0, 0.0, 0.0], "shape"),
        ([[0.0, 0.0]], "shape"),
        ("forward", "action"),
        (None, "action"),
        (["0.5", "0.5"], "two real numbers"),
        (np.array([0.5 + 1j, 0.5]), "two real numbers"),
        ([True, False], "two real numbers"),
        ([[0.5], 0.5], "action"),
    ],
)
def test_bad_actions_are_value_errors(env, action, message):
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_out_of_range_actions_are_clipped(env):
    env.reset(seed=1)
    a, *_ = env.step(np.array([5.0, -7.0]))
    twin = ScoutSLAMEnv(slam="odometry")
    twin.reset(seed=1)
    b, *_ = twin.step(np.array([1.0, -1.0]))
    np.testing.assert_array_equal(a["odometry"], b["odometry"])


@pytest.mark.parametrize(
    "pose,message",
    [
        ((6.0, 4.0, 0.0), "inside a wall"),  # on the wall y = 4
        ((6.0, 4.04, 0.0), "inside a wall"),  # footprint overlaps it
        ((25.0, 5.0, 0.0), "outside the building"),
        ((-1.0, 5.0, 0.0), "outside the building"),
        ((float("nan"), 5.0, 0.0), "finite"),
        (("a", 5.0, 0.0), "three numbers"),
    ],
)
def test_teleport_rejects_walls_outside_and_garbage(env, pose, message):
    before = env.true_pose.copy()
    with pytest.raises(ValueError, match=message):
        env.teleport(*pose)
    np.testing.assert_array_equal(env.true_pose, before)  # nothing moved


def test_a_start_heading_of_any_size_is_wrapped_and_the_robot_turns_from_it(env):
    """A heading of 1e300 is a heading all the same: wrapped to (-pi, pi], the physics can add
    each step's turn to it (unwrapped, a small increment is lost in the float)."""
    x, y = 6.0, 4.7
    env.reset(seed=0, options={"pose": (x, y, 1e300)})
    theta0 = env.true_pose[2]
    assert -np.pi < theta0 <= np.pi
    for _ in range(10):
        env.step(np.array([-0.5, 0.5]))
    assert abs(np.angle(np.exp(1j * (env.true_pose[2] - theta0)))) > 0.1
    env.teleport(x, y, 7.0 * np.pi)
    assert env.true_pose[2] == pytest.approx(np.pi)


def test_teleport_moves_robot_and_marks_kidnap_without_telling_the_slam(env):
    env.teleport(12.0, 7.0, 1.0)
    np.testing.assert_allclose(env.true_pose, [12.0, 7.0, 1.0])
    obs, _, _, _, info = env.step(np.zeros(2))
    assert info["kidnapped"] and info["pose_error"] > 5.0
    _, _, _, _, info = env.step(np.zeros(2))
    assert not info["kidnapped"]


def test_step_before_reset_is_a_clear_error():
    with pytest.raises(gym.error.ResetNeeded):
        ScoutSLAMEnv(slam="odometry").step(np.zeros(2))


@pytest.mark.parametrize("use", [lambda e: e.step(np.zeros(2)), lambda e: e.teleport(6.0, 4.7, 0.0),
                                 lambda e: e.estimated_map(), lambda e: e.true_pose, lambda e: e.camera,
                                 lambda e: e.slam])
def test_the_environment_before_reset_asks_for_a_reset(use):
    env = ScoutSLAMEnv(slam="odometry")
    assert env.world is None and env.coverage is None and env.trace.true_path == []
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        use(env)


def test_a_layout_seed_may_be_an_int_of_any_size():
    """Seeds are not stored in numpy arrays: a 70-bit layout seed builds its building (integer
    settings beyond 64 bits are refused)."""
    env = ScoutSLAMEnv(layout="random", layout_seed=2**70)
    env.reset(seed=0)
    other = ScoutSLAMEnv(layout="random", layout_seed=2**70 + 1)
    other.reset(seed=0)
    walls, other_walls = np.asarray(env.world.layout.walls), np.asarray(other.world.layout.walls)
    assert walls.shape != other_walls.shape or not np.array_equal(walls, other_walls)
