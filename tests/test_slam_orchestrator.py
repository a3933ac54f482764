"""FeatureSLAM / FeatureSLAMConfig / StepReport: configuration validation, report contents, handles,
association quality against ground truth and reproducibility."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig, StepReport
from test_slam_synth import SynthWorld, run_loop


@pytest.mark.parametrize("field,value,needle", [
    ("association", "ml", "jcbb"),
    ("memory_limit", 0, "memory_limit"),
    ("memory_limit", 2.5, "memory_limit"),
    ("freshness_probability", 1.5, "freshness_probability"),
    ("chi2_confidence", 1.0, "chi2_confidence"),
    ("joint_confidence", 0.0, "joint_confidence"),
    ("relocation_pose_std", (0.1, 0.1), "relocation_pose_std"),
    ("relocation_pose_std", (0.1, 0.0, 0.1), "relocation_pose_std[1]"),
    ("kidnap_consecutive", 0, "kidnap_consecutive"),
    ("relocation", "yes", "relocation"),
    ("max_range", -1.0, "max_range"),
])
def test_config_rejects_bad_values_naming_the_field(field, value, needle):
    with pytest.raises(ValueError) as e:
        FeatureSLAMConfig(**{field: value})
    assert needle in str(e.value) and field.split("[")[0] in str(e.value)


def test_config_is_frozen_and_defaults_are_valid():
    cfg = FeatureSLAMConfig()
    assert cfg.association == "jcbb" and cfg.memory_limit is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.association = "nn"
    assert FeatureSLAMConfig(memory_limit=80, freshness_probability=0.0).memory_limit == 80


def test_known_association_requires_ids():
    slam = FeatureSLAM(FeatureSLAMConfig(association="known"), np.random.default_rng(0))
    with pytest.raises(ValueError, match="known_ids"):
        slam.step(np.zeros(3), np.eye(3) * 1e-4, np.array([[1.0, 0.0]]), np.array([[0.0, 0.1]]), np.eye(2) * 1e-4)


def test_report_shapes_and_stable_handles():
    rng = np.random.default_rng(40)
    w = SynthWorld(rng, clutter_rate=0.5)
    slam = FeatureSLAM(FeatureSLAMConfig(max_range=w.max_range), np.random.default_rng(41))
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
    slam = FeatureSLAM(FeatureSLAMConfig(association=association, max_range=w.max_range), np.random.default_rng(43))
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
        slam = FeatureSLAM(FeatureSLAMConfig(max_range=w.max_range, memory_limit=30), np.random.default_rng(45))
        return run_loop(w, slam, 150)[-1][1]
    a, b = run(), run()
    np.testing.assert_array_equal(a.feature_means, b.feature_means)
    np.testing.assert_array_equal(a.pose, b.pose)
