import gymnasium as gym
import numpy as np
import pytest

import slam_gym  # noqa: F401  (registers ScoutSLAM-v0)


@pytest.fixture
def make_env():
    """gym.make with the fast foundation defaults (odometry SLAM), closed after the test."""
    made = []

    def factory(**kwargs):
        kwargs.setdefault("slam", "odometry")
        env = gym.make("ScoutSLAM-v0", **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


@pytest.fixture
def feature_slam_settings(monkeypatch):
    """``change(**fields)``: every FeatureSLAM built for the rest of the test (inside gym.make too)
    uses its config with these FeatureSLAMConfig fields replaced; for settings gym.make does not take."""
    import dataclasses

    from slam_gym.slam import feature_slam

    init = feature_slam.FeatureSLAM.__init__

    def change(**fields):
        def patched(self, config=None, rng=None):
            init(self, dataclasses.replace(config or feature_slam.FeatureSLAMConfig(), **fields), rng)

        monkeypatch.setattr(feature_slam.FeatureSLAM, "__init__", patched)

    return change


def drive(env, n, seed=0):
    """n steps of a seeded random-but-smooth policy; returns the list of (obs, reward, info)."""
    rng = np.random.default_rng(seed)
    out = []
    action = np.array([0.8, 0.8], dtype=np.float32)
    for _ in range(n):
        if rng.random() < 0.1:
            action = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, term, trunc, info = env.step(action)
        out.append((obs, reward, info))
    return out
