"""The feature sensor (line of sight, noise, no identities) and the ring camera."""

import math

import cv2
import numpy as np
import pytest

from slam_gym.envs import ScoutSLAMEnv
from slam_gym.sensors import FeatureSensor, FeatureSensorConfig, RingCamera, RingCameraConfig
from slam_gym.world import WALL_CATEGORY, World, WorldConfig
from slam_gym.world.geometry import point_segment_distance, segments_cross


@pytest.fixture(scope="module")
def office():
    return World.build(WorldConfig(), 0, 0.06)


def test_scan_reports_exactly_the_features_in_range_and_line_of_sight(office):
    cfg = FeatureSensorConfig(detection_probability=1.0, clutter_rate=0.0, sigma_range=0.0,
                              sigma_bearing_deg=0.0, max_detections=1000)
    sensor = FeatureSensor(cfg, office.features, office.space, WALL_CATEGORY)
    rng = np.random.default_rng(0)
    for pose in ([6.0, 4.7, 0.3], [2.5, 2.0, -1.0], [12.0, 7.0, 2.0]):
        pose = np.array(pose)
        rows, ids = sensor.scan(pose, rng)
        pos = office.features.positions
        d = np.hypot(*(pos - pose[:2]).T)
        # Independent line of sight: the segment to a point 2 cm short of the feature crosses
        # no wall centre line offset by the wall radius (checked against both faces).
        near = np.flatnonzero(d < cfg.max_range)
        ends = pose[:2] + (pos[near] - pose[:2]) * ((d[near] - 0.02) / d[near])[:, None]
        faces = []
        for x1, y1, x2, y2 in office.walls:
            n = np.array([-(y2 - y1), x2 - x1]) / math.hypot(x2 - x1, y2 - y1) * office.wall_radius
            faces += [[x1 + n[0], y1 + n[1], x2 + n[0], y2 + n[1]], [x1 - n[0], y1 - n[1], x2 - n[0], y2 - n[1]]]
        blocked = segments_cross(np.repeat(pose[None, :2], len(near), 0), ends, np.array(faces))
        # pymunk segments have round end caps of the wall radius.
        rays = np.hstack([np.repeat(pose[None, :2], len(near), 0), ends])
        tips = np.vstack([office.walls[:, :2], office.walls[:, 2:]])
        blocked |= point_segment_distance(tips, rays).min(axis=0) < office.wall_radius
        expected = set(near[~blocked].tolist())
        assert set(ids.tolist()) == expected
        assert len(expected) > 3
        # Noise-free rows equal the geometry.
        np.testing.assert_allclose(rows[:, 0], d[ids], atol=1e-9)


def test_scan_noise_clutter_and_detection_statistics(office):
    cfg = FeatureSensorConfig(clutter_rate=2.0, detection_probability=0.7)
    sensor = FeatureSensor(cfg, office.features, office.space, WALL_CATEGORY)
    rng = np.random.default_rng(1)
    pose = np.array([6.0, 4.7, 0.0])
    full = FeatureSensor(FeatureSensorConfig(detection_probability=1.0, clutter_rate=0.0),
                         office.features, office.space, WALL_CATEGORY).scan(pose, rng)[1]
    range_err, clutter, detected = [], 0, 0
    for _ in range(400):
        rows, ids = sensor.scan(pose, rng)
        clutter += int((ids < 0).sum())
        detected += int((ids >= 0).sum())
        real = ids >= 0
        true_d = np.hypot(*(office.features.positions[ids[real]] - pose[:2]).T)
        range_err += list(rows[real, 0] - true_d)
    assert abs(np.std(range_err) - cfg.sigma_range) < 0.1 * cfg.sigma_range
    assert abs(clutter / 400 - 2.0) < 0.25
    assert abs(detected / (400 * len(full)) - 0.7) < 0.05


def test_normal_features_have_much_noisier_bars(office):
    pose = np.array([6.0, 4.7, 0.0])
    spreads = {}
    for mode in ("distinct", "normal"):
        cfg = FeatureSensorConfig(feature_distinctiveness=mode, clutter_rate=0.0, detection_probability=1.0)
        sensor = FeatureSensor(cfg, office.features, office.space, WALL_CATEGORY)
        rng = np.random.default_rng(2)
        errs = []
        for _ in range(100):
            rows, ids = sensor.scan(pose, rng)
            errs += list(rows[:, 3] - office.features.bar_length[ids])
        spreads[mode] = np.std(errs)
    assert spreads["normal"] > 8 * spreads["distinct"]
    assert FeatureSensorConfig(feature_distinctiveness=0.5).bar_sigmas[1] == pytest.approx((0.02 + 0.4) / 2)


def test_scan_order_does_not_leak_identities(office):
    sensor = FeatureSensor(FeatureSensorConfig(detection_probability=1.0, clutter_rate=0.0),
                           office.features, office.space, WALL_CATEGORY)
    rng = np.random.default_rng(3)
    orders = [sensor.scan(np.array([6.0, 4.7, 0.0]), rng)[1] for _ in range(5)]
    assert any(not np.array_equal(orders[0], o) for o in orders[1:])


@pytest.fixture(scope="module")
def camera(office):
    return RingCamera(RingCameraConfig(), office.walls)


def test_camera_image_changes_when_robot_turns(camera):
    a = camera.render(np.array([6.0, 4.7, 0.0]))
    b = camera.render(np.array([6.0, 4.7, 0.2]))
    assert a.shape == (40, 256, 3) and a.dtype == np.uint8
    assert np.mean(a != b) > 0.2


def test_quarter_turn_shifts_image_by_a_quarter_of_its_columns(camera):
    pose = np.array([9.0, 4.7, 0.4])
    a = camera.render(pose)
    b = camera.render(pose + [0, 0, np.pi / 2])
    w = a.shape[1]
    mismatch = [np.mean(np.roll(a, -s, axis=1) != b) for s in range(w)]
    assert int(np.argmin(mismatch)) == w // 4
    assert mismatch[w // 4] < 0.005  # a few pixels may differ in the last float bit


def test_full_turn_returns_the_identical_image(camera):
    pose = np.array([9.0, 4.7, 0.4])
    np.testing.assert_array_equal(camera.render(pose), camera.render(pose + [0, 0, 2 * np.pi]))


def test_camera_texture_has_trackable_corners_and_perspective(camera):
    img = camera.render(np.array([6.0, 4.7, 0.0]))
    corners = cv2.goodFeaturesToTrack(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), 100, 0.01, 3)
    assert corners is not None and len(corners) >= 60
    # Perspective: seen from 0.3 m the wall's panel bands (wall_height / 8 tall) are magnified,
    # so column 0 (looking at the wall y = 4) shows fewer colour runs than from 1.3 m.
    near = camera.render(np.array([6.0, 4.3, -np.pi / 2]))
    far = camera.render(np.array([6.0, 5.3, -np.pi / 2]))
    runs = lambda im: 1 + int(np.sum(np.any(im[1:, 0] != im[:-1, 0], axis=1)))  # noqa: E731
    assert runs(near) + 3 <= runs(far)


def test_env_image_matches_camera_and_teleport_turn(camera):
    env = ScoutSLAMEnv(slam="odometry")
    env.reset(seed=0)
    env.unwrapped.teleport(9.0, 4.7, 0.4)
    obs, *_ = env.step(np.zeros(2))
    np.testing.assert_array_equal(obs["image"], camera.render(np.array([9.0, 4.7, 0.4])))


def test_a_noiseless_sensor_runs_the_feature_slam():
    """sigma 0 is simulated exactly; the filter is told a floor of noise, so it neither divides by
    zero nor meets a singular innovation covariance."""
    import gymnasium as gym

    from agents.policies import RandomWalk

    env = gym.make("ScoutSLAM-v0", sigma_range=0.0, sigma_bearing_deg=0.0, camera_shape=(36, 64))
    obs, info = env.reset(seed=0)
    policy = RandomWalk(seed=0)
    for _ in range(300):
        obs, _, _, _, info = env.step(policy.act(obs, info))
    assert info["n_features"] > 10 and info["map_error"] < 0.05 and np.isfinite(info["nees"])
