"""ScoutSLAM-v0 as a Gymnasium environment: checkers, determinism, copies, vector envs."""

import copy
import functools
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

from conftest import drive
from slam_gym.angles import wrap_angle
from slam_gym.envs import ScoutSLAMEnv


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("slam", ["ekf", "appearance", "odometry", None])
def test_gymnasium_check_env_passes_without_warnings(slam):
    env = ScoutSLAMEnv(slam=slam)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env, skip_render_check=True)


def test_gymnasium_render_check_passes(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # the checker also opens the "human" mode
    env = gym.make("ScoutSLAM-v0", slam="odometry", render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


@pytest.mark.parametrize("flatten", [False, True])
def test_stable_baselines3_check_env_passes_without_warnings(flatten):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = ScoutSLAMEnv(slam="odometry", flatten_observation=flatten)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(env, warn=True)


def test_registration_is_idempotent_and_module_qualified_id_works():
    import importlib

    import slam_gym

    importlib.reload(slam_gym)
    env = gym.make("slam_gym:ScoutSLAM-v0", slam="odometry")
    assert env.spec.max_episode_steps == 1000
    env.close()


@pytest.mark.parametrize("slam", ["odometry", "ekf", "appearance"])
def test_same_seed_same_actions_identical_and_different_seed_differs(make_env, slam):
    runs = []
    for seed in (7, 7, 8):
        env = make_env(clutter_rate=0.5, slam=slam)
        obs, info = env.reset(seed=seed)
        runs.append([(obs, 0.0, info)] + drive(env, 300, seed=1))
    for (o1, r1, i1), (o2, r2, i2) in zip(runs[0], runs[1]):
        assert _same(o1, o2) and r1 == r2 and _same(i1, i2)
    differs = any(not _same(a[0], b[0]) for a, b in zip(runs[0], runs[2]))
    assert differs


def test_truncates_at_max_episode_steps(make_env):
    env = make_env(max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]
    direct = ScoutSLAMEnv(slam="odometry", max_episode_steps=3)
    direct.reset(seed=0)
    assert [direct.step(np.zeros(2))[3] for _ in range(3)] == [False, False, True]


@pytest.mark.parametrize("slam", ["odometry", "ekf", "appearance"])
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_copies_mid_episode_continue_identically(how, slam, make_env):
    env = make_env(clutter_rate=0.5, slam=slam)
    env.reset(seed=3)
    drive(env, 40, seed=2)
    clone = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    a = drive(env, 60, seed=5)
    b = drive(clone, 60, seed=5)
    for (o1, r1, i1), (o2, r2, i2) in zip(a, b):
        assert _same(o1, o2) and r1 == r2 and _same(i1, i2)


def test_async_vector_env_with_spawned_workers():
    fn = functools.partial(gym.make, "slam_gym:ScoutSLAM-v0", slam="odometry", camera_shape=(36, 64))
    envs = gym.vector.AsyncVectorEnv([fn, fn], context="spawn")
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs["image"].shape == (2, 36, 64, 3)
        for _ in range(5):
            obs, rewards, terms, truncs, infos = envs.step(np.full((2, 2), 0.5, np.float32))
        assert rewards.shape == (2,) and "map_error" in infos
        assert not np.array_equal(obs["features"][0], obs["features"][1])
    finally:
        envs.close()


def test_info_keys_are_plain_finite_scalars(make_env):
    env = make_env()
    _, info = env.reset(seed=0)
    infos = [info] + [i for _, _, i in drive(env, 30)]
    for info in infos:
        for key in ("map_error", "pose_error", "heading_error", "nees", "coverage", "coverage_m2", "path_length"):
            assert isinstance(info[key], float) and np.isfinite(info[key]), key
        for key in ("n_features", "n_forgotten", "n_false_associations"):
            assert isinstance(info[key], int), key
        assert isinstance(info["kidnapped"], bool) and isinstance(info["relocalized"], bool)


def test_path_length_and_area_seen_are_the_true_travel_and_floor(make_env):
    env = make_env()
    _, info = env.reset(seed=0)
    assert info["path_length"] == 0.0
    start = info["true_pose"]
    for _ in range(40):  # straight along the office's south corridor, nothing in the way
        _, _, _, _, info = env.step(np.array([1.0, 1.0]))
    travelled = np.hypot(*(info["true_pose"][:2] - start[:2]))
    assert not info["collision"] and 0.9 < travelled < 1.1
    assert info["path_length"] == pytest.approx(travelled, rel=1e-3)  # a straight path
    env.unwrapped.teleport(12.0, 7.0, 0.0)
    _, _, _, _, jumped = env.step(np.array([1.0, 1.0]))
    assert jumped["kidnapped"] and jumped["path_length"] - info["path_length"] < 0.03  # the teleport is not travel
    grid = env.unwrapped.world.occupancy
    assert jumped["coverage_m2"] == pytest.approx(jumped["coverage"] * grid.reachable.sum() * grid.cell_area)


def test_odometry_mode_drifts_and_oracle_mode_is_exact(make_env):
    env = make_env(encoder_noise_deg_s=60.0)
    env.reset(seed=0)
    info = drive(env, 200)[-1][2]
    assert info["pose_error"] > 0.0 and info["nees"] > 0.0
    oracle = make_env(slam=None)
    oracle.reset(seed=0)
    info = drive(oracle, 50)[-1][2]
    assert info["pose_error"] == 0.0


def test_flat_observation_matches_dict_values():
    """The flat observation is Gymnasium's flattening of the Dict one (sorted key order), with the
    uint8 image scaled to [0, 1]; the Dict comes in its space's key order."""
    keys = ("odometry", "image", "features_mask")
    dict_env = ScoutSLAMEnv(slam="odometry", observation_keys=keys, camera_shape=(36, 64))
    flat_env = ScoutSLAMEnv(slam="odometry", observation_keys=keys, camera_shape=(36, 64), flatten_observation=True)
    dict_env.reset(seed=4)
    flat_env.reset(seed=4)
    for _ in range(5):  # after reset both keys are all zeros; compare real values
        d, *_ = dict_env.step(np.array([0.9, 0.5]))
        f, *_ = flat_env.step(np.array([0.9, 0.5]))
    assert np.any(d["odometry"] != 0) and d["features_mask"].sum() > 0
    assert list(d) == list(dict_env.observation_space.spaces) == sorted(keys)
    reference = gym.spaces.flatten(dict_env.observation_space, d).astype(np.float32)  # FlattenObservation's
    start = list(d).index("image")
    image = slice(sum(d[k].size for k in list(d)[:start]), sum(d[k].size for k in list(d)[:start + 1]))
    reference[image] /= 255.0
    np.testing.assert_allclose(f, reference, rtol=1e-6)
    assert flat_env.observation_space.contains(f) and f.dtype == np.float32
    default_flat = ScoutSLAMEnv(slam="odometry", flatten_observation=True)
    assert "image" not in default_flat.configs.env.observation_keys  # the flat default leaves the image out
    assert default_flat.observation_space.shape[0] < 1000


def test_exploration_reward_and_coverage_grow_when_driving(make_env):
    env = make_env()
    _, info0 = env.reset(seed=0)
    steps = drive(env, 150)
    assert steps[-1][2]["coverage"] > info0["coverage"]
    assert sum(r for _, r, _ in steps) > 0


def test_collision_is_reported_and_penalised(make_env):
    env = make_env()
    env.reset(seed=0, options={"pose": (6.0, 4.3, -np.pi / 2)})  # facing the wall y = 4
    infos = [env.step(np.ones(2, np.float32)) for _ in range(20)]
    assert any(i[4]["collision"] for i in infos)
    assert min(i[1] for i in infos) < 0
    assert env.unwrapped.true_pose[1] > 4.0  # the wall stopped it


@pytest.mark.parametrize("turn", [(-0.5, 0.5), (0.5, -0.5)])
def test_robot_against_a_wall_nose_first_can_turn_away(make_env, turn):
    """Turning in place against a wall backs the body off (the wall's push) instead of pinning the
    robot jammed, with the encoders counting a turn that does not happen."""
    env = make_env()
    env.reset(seed=0, options={"pose": (6.0, 4.3, -np.pi / 2)})  # facing the wall y = 4
    for _ in range(20):
        *_, info = env.step(np.ones(2, np.float32))
    assert info["collision"]
    heading = env.unwrapped.true_pose[2]
    for _ in range(30):
        env.step(np.array(turn, np.float32))
        assert env.unwrapped.true_pose[1] > 4.0 + 0.02  # never into the wall (half its thickness)
    turned = abs(float(wrap_angle(env.unwrapped.true_pose[2] - heading)))
    assert turned > 1.0


def test_estimated_map_is_the_slam_map_with_its_truth():
    env = ScoutSLAMEnv()
    with pytest.raises(gym.error.ResetNeeded):
        env.estimated_map()
    env.reset(seed=0)
    for _ in range(30):
        *_, info = env.step(np.array([0.6, 0.8], np.float32))
    view = env.estimated_map()
    assert len(view.positions) == info["n_features"] > 3
    mapped = np.isfinite(view.true_positions[:, 0])
    rms = np.sqrt(np.mean(np.sum((view.positions[mapped] - view.true_positions[mapped]) ** 2, axis=1)))
    assert rms == pytest.approx(info["map_error"])
    odometry = ScoutSLAMEnv(slam="odometry")
    odometry.reset(seed=0)
    assert len(odometry.estimated_map().positions) == 0


def test_human_render_opens_a_window_with_dummy_video_driver(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = ScoutSLAMEnv(slam="odometry", render_mode="human")
    env.reset(seed=0)
    env.step(np.zeros(2))
    assert env._window is not None
    env.close()


def test_reset_forgets_the_previous_episode_contacts(make_env):
    """Same seed, same actions: identical, whatever the env did before (here: hit a wall)."""
    fresh = make_env()
    fresh.reset(seed=0)
    a = drive(fresh, 40, seed=3)
    used = make_env()
    used.reset(seed=0, options={"pose": (6.0, 4.3, -np.pi / 2)})
    for _ in range(15):
        *_, info = used.step(np.ones(2, np.float32))
    assert info["collision"]
    used.reset(seed=0)
    b = drive(used, 40, seed=3)
    for (o1, r1, i1), (o2, r2, i2) in zip(a, b):
        assert _same(o1, o2) and r1 == r2 and _same(i1, i2)


def _crosses_a_wall(a, b, walls) -> bool:
    """Whether the segment a-b crosses one of the wall segments (x1, y1, x2, y2)."""
    p, r = np.asarray(a[:2], float), np.asarray(b[:2], float) - np.asarray(a[:2], float)
    q, s = walls[:, :2], walls[:, 2:] - walls[:, :2]
    denom = r[0] * s[:, 1] - r[1] * s[:, 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / denom
        u = (qp[:, 0] * r[1] - qp[:, 1] * r[0]) / denom
    return bool(np.any((np.abs(denom) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)))


@pytest.mark.parametrize("kwargs", [{"max_wheel_speed": 200.0, "dt": 1.0}, {"max_wheel_speed": 50.0, "dt": 0.5},
                                    {"max_wheel_speed": 200.0, "dt": 1.0, "wall_thickness": 0.005}])
def test_no_accepted_speed_and_time_step_tunnels_through_a_wall(make_env, kwargs):
    """At the fastest allowed speed and the longest allowed step the body's centre never crosses
    a wall's centre line between two physics substeps (a step's path may bend through a door)."""
    env = make_env(camera_shape=(36, 64), **kwargs)
    env.reset(seed=0)
    base = env.unwrapped
    walls = np.asarray(base.world.walls, dtype=float)
    space, body = base.world.space, base._robot.body
    path = [np.array(body.position)]
    physics_step = space.step

    def step_and_record(h):
        physics_step(h)
        path.append(np.array(body.position))

    space.step = step_and_record
    rng = np.random.default_rng(0)
    collided = 0
    for step in range(60):
        action = np.array([1.0, 1.0]) if step % 4 else rng.uniform(-1, 1, 2)  # mostly flat out, some turns
        _, _, _, _, info = env.step(action)
        collided += info["collision"]
        assert base.world.inside(*info["true_pose"][:2])
    for k in range(1, len(path)):
        assert not _crosses_a_wall(path[k - 1], path[k], walls), f"substep {k}: {path[k - 1]} -> {path[k]}"
    assert collided > 10 and len(path) > 60 * base._robot.substeps * 0.99  # it drove into walls, finely stepped
