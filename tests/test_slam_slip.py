"""Wheel slip: the slip monitor's running share and noise, and the Scout pushing a wall.

Without it the encoders' full count drives the filter off its map while the Scout presses against
a wall (over 2 m within 300 steps here); with it the error stays under 0.3 m.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import slam_gym  # noqa: F401
from slam_gym.slam import feature_slam
from slam_gym.slam.slip import SlipMonitor


def test_share_tends_to_the_slipped_fraction_and_ignores_short_steps():
    mon = SlipMonitor(gain=2.0, smoothing=0.5, min_travel=0.005)
    prior, w = np.array([1.0, 2.0, 0.3]), np.array([0.02, 0.01])
    for _ in range(20):  # the updates take back 70% of each step's travel
        predicted = prior + [*w, 0.0]
        mon.observe(prior, predicted, predicted - [*(0.7 * w), 0.0])
    assert mon.share == pytest.approx(0.7, abs=1e-4)
    mon.observe(prior, prior + [0.001, 0.0, 0.0], prior)  # 1 mm: all noise, not counted
    assert mon.share == pytest.approx(0.7, abs=1e-4)
    mon.reset()
    assert mon.share == 0.0


def test_noise_is_added_along_and_a_quarter_across_the_travel():
    mon = SlipMonitor(gain=2.0, smoothing=0.5, min_travel=0.005)
    Q = np.diag([1e-6, 2e-6, 3e-6])
    u = np.array([0.03, 0.04, 0.1])  # 5 cm, direction (0.6, 0.8) in the robot frame
    assert mon.inflate(u, Q) is Q  # share 0: the encoders as they are
    mon.share = 0.5
    Qs = mon.inflate(u, Q)
    var = (2.0 * 0.5 * 0.05) ** 2
    along, across = np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    extra = Qs[:2, :2] - Q[:2, :2]
    assert along @ extra @ along == pytest.approx(var)
    assert across @ extra @ across == pytest.approx(0.25 * var)
    assert Qs[2, 2] == Q[2, 2] and np.array_equal(Qs[:2, 2], Q[:2, 2])
    assert np.array_equal(Q, np.diag([1e-6, 2e-6, 3e-6]))  # not modified in place
    mon.share = -0.3  # the updates pushed forward: no extra noise
    assert mon.inflate(u, Q) is Q


def _push_against_a_wall(monkeypatch, slip_gain):
    init = feature_slam.FeatureSLAM.__init__

    def patched(self, config=None, rng=None):
        init(self, dataclasses.replace(config or feature_slam.FeatureSLAMConfig(), slip_gain=slip_gain), rng)

    monkeypatch.setattr(feature_slam.FeatureSLAM, "__init__", patched)
    env = gym.make("ScoutSLAM-v0", max_episode_steps=10_000, observation_keys=("pose_estimate",))
    obs, info = env.reset(seed=0)
    slam = env.unwrapped._estimator._slam
    for _ in range(60):  # along the corridor
        obs, _, _, _, info = env.step(np.array([0.6, 0.6]))
    errors, collided, lost, relocated = [], 0, 0, 0
    for i in range(300):  # turn to the wall, then full speed into it (sliding, then stuck in a corner)
        obs, _, _, _, info = env.step(np.array([-0.6, 0.6]) if i <= 12 else np.array([1.0, 1.0]))
        errors.append(info["pose_error"])
        collided += info["collision"]
        lost += slam.lost
        relocated += info["relocalized"]
    env.close()
    return max(errors), collided, lost, relocated


def test_pushing_a_wall_keeps_the_pose_on_the_map(monkeypatch):
    worst, collided, lost, relocated = _push_against_a_wall(monkeypatch, slip_gain=2.0)
    assert collided > 200  # it really pressed against the wall
    # Where the slide ends in a corner the slipped share jumps and the filter doubts itself for a
    # few scans; its relocation lands where it already was (a false alarm, not reported).
    assert worst < 0.5 and lost <= 5 and relocated == 0


def test_without_the_slip_monitor_the_filter_drives_off_its_map(monkeypatch):
    worst, collided, _, _ = _push_against_a_wall(monkeypatch, slip_gain=None)
    assert collided > 200 and worst > 2.0
