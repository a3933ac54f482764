"""The ground-truth accounting of the feature SLAM's pairings (``slam_gym.ground_truth``): true
features closer than ``COINCIDENT_DISTANCE`` are one landmark, others are told apart by id."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np

import slam_gym  # noqa: F401
from slam_gym.ground_truth import COINCIDENT_DISTANCE, FeatureTruth, coincident_landmarks

POSITIONS = np.array([[0.0, 0.0], [0.03, 0.0], [0.07, 0.0], [1.0, 0.0], [1.0, 0.049], [2.0, 0.0]])


def _report(associations, new_feature, handles):
    return SimpleNamespace(associations=np.array(associations), new_feature=np.array(new_feature, bool),
                           observation_handles=np.array(handles, dtype=np.int64))


def test_features_within_the_distance_are_one_landmark_chained():
    assert COINCIDENT_DISTANCE == 0.05
    assert coincident_landmarks(POSITIONS).tolist() == [0, 0, 0, 3, 3, 5]
    assert coincident_landmarks(POSITIONS, distance=0.035).tolist() == [0, 0, 2, 3, 4, 5]
    assert coincident_landmarks(np.zeros((0, 2))).tolist() == []


def test_a_pairing_with_a_coincident_feature_is_right_and_with_a_distinct_one_false():
    for positions, expected in ((POSITIONS, [0, 0, 1, 1, 1]), (None, [0, 1, 1, 1, 1])):
        truth = FeatureTruth(positions)
        # step 1: observations of true features 0 and 3 create features (handles 0 and 1)
        assert truth.observe(_report([0, 1], [True, True], [0, 1]), np.array([0, 3])) == 0
        false = [
            truth.observe(_report([0], [False], [0]), np.array([0])),  # itself
            truth.observe(_report([0], [False], [0]), np.array([2])),  # 7 cm, chained through feature 1
            truth.observe(_report([0], [False], [0]), np.array([5])),  # 2 m away
            truth.observe(_report([1], [False], [1]), np.array([-1])),  # clutter
            truth.observe(_report([1], [False], [1]), np.array([0])),  # 1 m away
        ]
        assert false == expected


def test_the_office_holds_coincident_features_and_the_environment_counts_them_one():
    env = gym.make("ScoutSLAM-v0", layout="office")
    env.reset(seed=0)
    features = env.unwrapped.world.features.positions
    landmark = coincident_landmarks(features)
    pairs = np.flatnonzero(landmark != np.arange(len(features)))
    assert 1 <= len(pairs) <= 5
    for i in pairs:
        assert np.hypot(*(features[i] - features[landmark[i]])) < COINCIDENT_DISTANCE
    env.close()
