"""FeatureSLAM / FeatureSLAMConfig / StepReport: configuration validation, report contents, handles,
association quality against ground truth and reproducibility."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig, MemoryConfig, RelocationConfig, SensorModel, StepReport
from test_slam_synth import SynthWorld, run_loop


@pytest.mark.parametrize("settings,needle", [
    ({"association": "ml"}, "jcbb"),
    ({"memory": {"limit": 0}}, "memory.limit"),
    ({"memory": {"limit": 2.5}}, "memory.limit"),
    ({"memory": {"freshness_probability": 1.5}}, "memory.freshness_probability"),
    ({"memory": {"tau": 0.0}}, "memory.tau"),
    ({"gates": {"individual_confidence": 1.0}}, "gates.individual_confidence"),
    ({"gates": {"joint_confidence": 0.0}}, "gates.joint_confidence"),
    ({"relocation": {"pose_std": (0.1, 0.1)}}, "relocation.pose_std"),
    ({"relocation": {"pose_std": (0.1, 0.0, 0.1)}}, "relocation.pose_std[1]"),
    ({"relocation": {"enabled": "yes"}}, "relocation.enabled"),
    ({"kidnap": {"consecutive": 0}}, "kidnap.consecutive"),
    ({"kidnap": {"recovery_sigma": 0.5}}, "kidnap.recovery_sigma"),
    ({"slip": {"gain": -1.0}}, "slip.gain"),
    ({"clutter": {"max_misses": 0}}, "clutter.max_misses"),
    ({"sensor": {"max_range": -1.0}}, "sensor.max_range"),
    ({"sensor": {"fov": 7.0}}, "sensor.fov"),
    ({"sensor": {"clutter_rate": -0.1}}, "sensor.clutter_rate"),
    ({"gates": {"chance_limit": 0.0}}, "gates.chance_limit"),
    ({"gates": {"chance_limit": float("nan")}}, "gates.chance_limit"),
    ({"slip": {"bump_turn_share": -0.5}}, "slip.bump_turn_share"),
    ({"memory": {"size": 3}}, "size"),
    ({"memory": 80}, "MemoryConfig"),
    ({"relocaton": {}}, "relocaton"),
    ({"initial_pose_std": (0.1, -0.1, 0.0)}, "initial_pose_std[1]"),
    ({"initial_pose_std": (1e200, 0.0, 0.0)}, "initial_pose_std[0]"),  # squared, it would overflow
    ({"slip": {"bump_share": 1e5}}, "slip.bump_share"),  # an SD 1e5 times the step
    ({"sensor": {"sigma_bar_length": 1e-170}}, "sensor.sigma_bar_length"),  # squared: 0 / 0
    ({"sensor": {"sigma_bar_angle": 1e160}}, "sensor.sigma_bar_angle"),  # squared: inf
    ({1: 2, "a": 3}, "unknown slam_config setting 'a', 1"),
])
def test_config_rejects_bad_values_naming_the_field(settings, needle):
    with pytest.raises(ValueError) as e:
        FeatureSLAMConfig.from_dict(settings)
    assert needle in str(e.value)


def test_config_is_frozen_grouped_and_accepts_dicts_for_groups():
    cfg = FeatureSLAMConfig()
    assert cfg.association == "jcbb" and cfg.memory.limit is None and cfg.sensor is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.association = "nn"
    nested = FeatureSLAMConfig(memory={"limit": 80, "freshness_probability": 0.0}, relocation={"archive": 0})
    assert nested.memory == MemoryConfig(limit=80, freshness_probability=0.0)
    assert nested.relocation == RelocationConfig(archive=0)
    assert FeatureSLAMConfig.from_dict({"memory": {"limit": 80, "freshness_probability": 0.0},
                                        "relocation": {"archive": 0}}) == nested
    assert cfg.sensor_model == SensorModel()


@pytest.mark.parametrize("name,value,needle", [
    ("u", np.zeros(2), "u must have shape (3,)"),
    ("Q", np.eye(2), "Q must have shape (3, 3)"),
    ("R", np.eye(3), "R must have shape (2, 2)"),
    ("attrs", np.zeros((2, 2)), "attrs must have shape (1, 2)"),
    ("z", np.array([[1.0, np.nan]]), "finite"),
    ("u", np.array([0.0, np.inf, 0.0]), "finite"),
    ("known_ids", np.array([1, 2]), "one id per observation"),
    ("known_ids", np.array([0.5]), "known_ids must be feature ids"),
    ("known_ids", np.array([-2]), "known_ids must be feature ids"),
    ("known_ids", ["a"], "known_ids must be feature ids"),
    ("Q", -np.eye(3) * 1e-4, "Q must be positive semi-definite"),
    ("Q", np.array([[1e-4, 1e-5, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-4]]), "Q must be symmetric"),
    ("u", np.array([1e300, 0.0, 0.0]), "within 1e+06"),
    ("R", np.eye(2) * 1e300, "R must be finite and within 1e+06"),
    ("z", np.array([[-1.0, 0.0]]), "ranges must not lie more than 5 range SDs of R below zero"),
    ("z", None, "z must be an array of numbers"),
    ("u", ["a", "b", "c"], "u must be an array of numbers"),
    ("u", np.array([0.01j, 0.0, 0.0]), "u must be real numbers"),
    ("bumped", "no", "bumped must be a bool"),
    ("bumped", np.array([True, False]), "bumped must be a bool"),
    ("bumped", 0.5, "bumped must be a bool"),
])
def test_bad_step_inputs_are_value_errors_that_leave_the_filter_as_it_was(name, value, needle):
    slam = FeatureSLAM(FeatureSLAMConfig(), np.random.default_rng(0))
    inputs = {"u": np.array([0.01, 0.0, 0.0]), "Q": np.eye(3) * 1e-4, "z": np.array([[1.0, 0.0]]),
              "attrs": np.array([[0.0, 0.1]]), "R": np.eye(2) * 1e-4, "known_ids": None}
    inputs[name] = value
    before = (slam.t, slam.ekf.x.copy(), slam.ekf.P.copy())
    with pytest.raises(TypeError if name == "bumped" else ValueError, match=re.escape(needle)):
        slam.step(**inputs)
    assert slam.t == before[0] and np.array_equal(slam.ekf.x, before[1]) and np.array_equal(slam.ekf.P, before[2])
    slam.step(np.zeros(3), np.eye(3) * 1e-4, np.zeros((0, 2)), np.zeros(0), np.eye(2) * 1e-4)  # an empty scan


def test_a_bumped_step_whose_widened_noise_passes_the_bound_is_refused_before_the_filter_changes():
    """With the bumper pressed the motion noise grows with the step's travel; a step of 1e6 m
    (within the bound of ``u``) widens it past the bound of ``Q``, which is refused naming ``u``
    and ``Q`` before the filter moves (unchecked, such a step can leave the update's innovation covariance
    not positive definite to rounding)."""
    slam = FeatureSLAM(FeatureSLAMConfig(association="known"), np.random.default_rng(0))
    z, ids, R = np.array([[1.0, 0.0], [1.5, 0.4]]), np.array([0, 1]), np.eye(2) * 1e-8
    slam.step(np.zeros(3), np.eye(3) * 1e-4, z, None, R, known_ids=ids)
    before = (slam.t, slam.ekf.x.copy(), slam.ekf.P.copy())
    with pytest.raises(ValueError, match="u, Q: the bumper model .* widens Q beyond 1e\\+06"):
        slam.step(np.array([1e6, 0.0, 0.0]), np.eye(3) * 1e-4, z, None, R, known_ids=ids, bumped=True)
    assert slam.t == before[0] and np.array_equal(slam.ekf.x, before[1]) and np.array_equal(slam.ekf.P, before[2])
    slam.step(np.array([0.01, 0.0, 0.0]), np.eye(3) * 1e-4, z, None, R, known_ids=ids, bumped=True)  # a short one
    assert slam.t == before[0] + 1


def test_inputs_a_log_may_hold_are_taken_as_they_are_meant():
    """A range just below zero (noise on a landmark beside the sensor), a bumper read as 0.0 / 1.0
    or a 0-d array, ids as integral floats, a float32 covariance a little asymmetric, and a
    geo-referenced start pose are accepted."""
    slam = FeatureSLAM(FeatureSLAMConfig(association="known"), np.random.default_rng(0))
    slam.reset([512345.0, 5412345.0, 0.3])
    Q = (np.array([[1.0, 0.3, 0.0], [0.3, 2.0, 0.1], [0.0, 0.1, 0.5]], np.float32) * 1e-4)
    Q[0, 1] *= np.float32(1.0 + 2e-7)  # float32 rounding
    for bumped in (0.0, 1.0, np.array(True), np.int64(0)):
        slam.step(np.array([0.01, 0.0, 0.0]), Q, np.array([[-0.005, 0.1], [1.0, 0.0]]), None,
                  np.diag([0.01**2, 0.01**2]), known_ids=np.array([0.0, 1.0]), bumped=bumped)
    assert slam.t == 4 and np.isfinite(slam.ekf.P).all()


def test_a_hypothesis_whose_innovation_covariance_is_singular_to_working_precision_is_not_paired():
    """A range SD of one micron beside a pose SD of 100 m (both accepted): the joint innovation
    covariance of two pairings is singular in float64. The joint test refuses that hypothesis as
    it refuses any it cannot pass, where solving with it would raise LinAlgError mid-step."""
    rng = np.random.default_rng(42)
    landmarks = rng.uniform(-4, 4, size=(40, 2))
    landmarks = landmarks[np.hypot(landmarks[:, 0], landmarks[:, 1]) < 3]
    z = np.c_[np.hypot(landmarks[:, 0], landmarks[:, 1]), np.arctan2(landmarks[:, 1], landmarks[:, 0])]
    slam = FeatureSLAM(rng=np.random.default_rng(0))
    for _ in range(4):
        slam.step(np.zeros(3), 1e4 * np.eye(3), z, None, np.diag([1e-12, 1e-4]))
    assert slam.t == 4 and slam.n_features == len(landmarks) and np.isfinite(slam.ekf.P).all()


@pytest.mark.parametrize("call,error,needle", [
    (lambda: FeatureSLAM("jcbb"), TypeError, "config must be a FeatureSLAMConfig"),
    (lambda: FeatureSLAM(rng=5), TypeError, "rng must be a numpy.random.Generator"),
    (lambda: FeatureSLAM().reset([np.nan, 0.0, 0.0]), ValueError, "pose0 must be finite"),
    (lambda: FeatureSLAM().reset([0.0, 0.0]), ValueError, "pose0 must be [x, y, theta] of shape (3,)"),
])
def test_a_bad_configuration_generator_or_start_pose_is_refused_naming_it(call, error, needle):
    with pytest.raises(error, match=re.escape(needle)):
        call()


def test_the_per_feature_tables_refuse_rows_that_would_put_them_out_of_step():
    from slam_gym.slam.bars import BarMap

    bars = BarMap()
    bars.add(np.zeros(3), 1e-4, np.zeros(3), 1e-4)
    with pytest.raises(ValueError, match="angle_var: 2 values for 3 rows"):
        bars.add(np.zeros(3), np.zeros(2), np.zeros(3), 1e-4)
    assert len(bars) == 3 and len(bars.length) == 3
    with pytest.raises(ValueError, match="row indices"):
        bars.remove(np.array([True, False, True]))
    bars.remove([0, 2])
    assert len(bars) == len(bars.angle_var) == 1


def test_known_association_requires_ids():
    slam = FeatureSLAM(FeatureSLAMConfig(association="known"), np.random.default_rng(0))
    with pytest.raises(ValueError, match="known_ids"):
        slam.step(np.zeros(3), np.eye(3) * 1e-4, np.array([[1.0, 0.0]]), np.array([[0.0, 0.1]]), np.eye(2) * 1e-4)


def test_report_shapes_and_stable_handles():
    rng = np.random.default_rng(40)
    w = SynthWorld(rng, clutter_rate=0.5)
    slam = FeatureSLAM(FeatureSLAMConfig(sensor=w.sensor_model()), np.random.default_rng(41))
    rep0 = slam.reset(w.start_pose())
    assert isinstance(rep0, StepReport) and rep0.n_features == 0
    seen = {}
    pose = w.start_pose()
    for t in range(200):
        u_true = w.loop_increment()
        u, Q = w.odometry(u_true)
        pose = w.move(pose, u_true)
        z, a, ids = w.scan(pose)
        rep = slam.step(u, Q, z, a, w.R)
        n, m = rep.n_features, len(z)
        assert rep.feature_means.shape == (n, 2) and rep.feature_covs.shape == (n, 2, 2)
        assert rep.feature_bars.shape == (n, 2) and rep.feature_handles.shape == (n,)
        assert rep.associations.shape == (m,) and rep.observation_handles.shape == (m,)
        assert rep.pose.shape == (3,) and rep.pose_cov.shape == (3, 3)
        assert len(np.unique(rep.feature_handles)) == n
        for k, h in enumerate(rep.feature_handles):  # a handle always names the same feature
            if h in seen:
                assert np.hypot(*(rep.feature_means[k] - seen[h])) < 0.2
            seen[h] = rep.feature_means[k]
        paired = rep.associations >= 0
        np.testing.assert_array_equal(rep.observation_handles[paired], rep.feature_handles[rep.associations[paired]])
        assert np.all(rep.observation_handles[rep.new_feature] >= 0)
        assert not np.any(paired & rep.new_feature)


@pytest.mark.parametrize("association,max_false_rate", [("jcbb", 0.002), ("nn", 0.05)])
def test_false_associations_against_ground_truth(association, max_false_rate):
    rng = np.random.default_rng(42)
    w = SynthWorld(rng, clutter_rate=1.0, pd=0.8)
    slam = FeatureSLAM(FeatureSLAMConfig(association=association, sensor=w.sensor_model()), np.random.default_rng(43))
    h2id = {}
    n_pairs = n_false = 0

    def cb(t, pose, rep, ids):
        nonlocal n_pairs, n_false
        for i, h in enumerate(rep.observation_handles):
            if rep.new_feature[i]:
                h2id[h] = ids[i]
            elif h >= 0:
                n_pairs += 1
                n_false += h2id[h] != ids[i]

    out = run_loop(w, slam, 500, callback=cb)
    assert n_pairs > 2000
    assert n_false <= max_false_rate * n_pairs
    rep = out[-1][1]
    true_of = np.array([h2id[h] for h in rep.feature_handles[rep.feature_confirmed]])
    assert np.all(true_of >= 0)  # confirmed features are real, clutter never confirmed
    assert len(np.unique(true_of)) >= 0.95 * len(true_of)  # and hardly any duplicates


def test_same_seeds_same_run():
    def run():
        w = SynthWorld(np.random.default_rng(44), clutter_rate=0.5)
        cfg = FeatureSLAMConfig(sensor=w.sensor_model(), memory={"limit": 30, "freshness_probability": 1.0})
        slam = FeatureSLAM(cfg, np.random.default_rng(45))
        return run_loop(w, slam, 150)[-1][1]
    a, b = run(), run()
    np.testing.assert_array_equal(a.feature_means, b.feature_means)
    np.testing.assert_array_equal(a.pose, b.pose)
