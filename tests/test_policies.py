"""Scripted policies run on office and random layouts; the frontier explorer out-explores a random walk."""

import gymnasium as gym
import numpy as np
import pytest

from agents.policies import FrontierExplorer, PlanFollower, RandomWalk, WallFollower
from agents.routes import CORRIDOR_LOOP

KEYS = ("pose_estimate", "ranges")


def episode(policy, steps, **kwargs):
    env = gym.make("ScoutSLAM-v0", observation_keys=KEYS, max_episode_steps=steps, **kwargs)
    obs, info = env.reset(seed=0)
    policy.reset(0)
    collisions = 0
    for _ in range(steps):
        action = policy.act(obs, info)
        assert env.action_space.contains(action)
        obs, _, _, truncated, info = env.step(action)
        collisions += info["collision"]
    env.close()
    return info, collisions


@pytest.mark.parametrize("layout", ["office", "random"])
@pytest.mark.parametrize("make", [lambda: RandomWalk(seed=0), WallFollower, lambda: FrontierExplorer(seed=0)],
                         ids=["random_walk", "wall_follower", "frontier"])
def test_policies_run_on_office_and_random_layouts(make, layout):
    info, _ = episode(make(), 300, layout=layout, layout_seed=3 if layout == "random" else None, slam="odometry")
    assert info["coverage"] > 0.0


def test_plan_follower_on_the_estimate_goes_round_the_corridor():
    info, collisions = episode(PlanFollower(CORRIDOR_LOOP, pose_source="estimate", loop=False), 1500)
    assert info["coverage"] > 0.25 and collisions < 20
    assert np.hypot(*(info["true_pose"][:2] - CORRIDOR_LOOP[-1])) < 0.6


def test_frontier_explorer_covers_more_than_a_random_walk():
    frontier, _ = episode(FrontierExplorer(seed=0), 1200)
    walk, _ = episode(RandomWalk(seed=0), 1200)
    assert frontier["coverage"] > 1.5 * walk["coverage"]


def test_plan_follower_rejects_bad_waypoints():
    with pytest.raises(ValueError):
        PlanFollower([[0.0, np.nan]])
    with pytest.raises(ValueError):
        PlanFollower(CORRIDOR_LOOP, pose_source="gps")
