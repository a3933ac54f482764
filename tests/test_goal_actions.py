"""Goal actions (``agents.goal_actions``): the follower drives to goals on the robot's own map,
and the wrapper's decisions are the inner environment's steps, unchanged."""

import gymnasium as gym
import numpy as np
import pytest

import slam_gym  # noqa: F401
from agents.evidence_grid import FREE, OCCUPIED, UNKNOWN
from agents.goal_actions import FOLLOWER_KEYS, MIN_FRONTIER_DISTANCE, GoalActions, GoalFollower

KEYS = ("local_map", "odometry", "pose_uncertainty") + FOLLOWER_KEYS
FAST = {"camera_shape": (36, 64)}


def _action_towards(pose, point, reach):
    """The goal action of map point ``point`` from ``pose`` (the follower's inverse)."""
    dx, dy = point[0] - pose[0], point[1] - pose[1]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.clip(np.array([c * dx + s * dy, -s * dx + c * dy]) / reach, -1, 1)


@pytest.mark.parametrize("layout,seed", [("office", 0), ("office", 3), ("random", 1), ("random", 2)])
def test_the_follower_drives_to_a_reachable_goal_without_bumping(layout, seed):
    """Under the oracle pose, a goal 3 to 5 m off (a reachable cell by the ground truth, often
    behind a wall) is reached within 40 decisions (1000 steps), the robot's true position ending within 0.6 m."""
    env = GoalActions(gym.make("ScoutSLAM-v0", layout=layout, slam=None, observation_keys=KEYS, **FAST))
    obs, info = env.reset(seed=seed)
    grid = env.unwrapped.world.occupancy
    start = info["true_pose"]
    rows, cols = np.nonzero(grid.reachable)
    centres = grid.cell_centres(rows, cols)
    distance = np.hypot(*(centres - start[:2]).T)
    candidates = centres[(distance > 3.0) & (distance < 5.0)]
    goal = candidates[np.random.default_rng(seed).integers(len(candidates))]
    collisions = 0
    for _ in range(40):
        pose = info["true_pose"]
        if np.hypot(*(goal - pose[:2])) < 0.6:
            break
        obs, reward, terminated, truncated, info = env.step(_action_towards(pose, goal, env.follower.reach))
        collisions += info["collision"]
    assert np.hypot(*(goal - info["true_pose"][:2])) < 0.6, (goal, info["true_pose"])
    assert collisions <= 1


def test_a_decision_is_the_inner_steps_and_their_summed_reward():
    """Each wrapper step runs 1 to ``decision_steps`` inner steps and returns their summed reward
    and the last info; replaying the same wheel commands on a fresh environment gives the same
    episode, so the wrapper changes nothing of the environment."""

    class Recorder(gym.Wrapper):
        def step(self, action):
            out = self.env.step(action)
            self.log.append((np.array(action), out[1]))
            return out

    kwargs = dict(layout="random", observation_keys=KEYS, max_episode_steps=300, **FAST)
    recorder = Recorder(gym.make("ScoutSLAM-v0", **kwargs))
    recorder.log = []
    env = GoalActions(recorder, decision_steps=25)
    assert set(env.observation_space.spaces) == {"local_map", "odometry", "pose_uncertainty"}
    assert env.action_space.shape == (2,)
    obs, info = env.reset(seed=4)
    assert set(obs) == set(env.observation_space.spaces)
    rng = np.random.default_rng(0)
    steps = 0
    while True:
        before = len(recorder.log)
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2))
        taken = recorder.log[before:]
        assert 1 <= info["decision_steps"] == len(taken) <= 25
        assert reward == pytest.approx(sum(r for _, r in taken))
        steps += len(taken)
        if terminated or truncated:
            break
    assert steps == 300 and truncated
    replay = gym.make("ScoutSLAM-v0", **kwargs)
    replay.reset(seed=4)
    for action, reward in recorder.log:
        _, r, _, _, replayed = replay.step(action)
        assert r == reward
    assert replayed["coverage"] == info["coverage"] and np.array_equal(replayed["true_pose"], info["true_pose"])


def test_bad_goal_settings_and_actions_are_value_errors():
    env = GoalActions(gym.make("ScoutSLAM-v0", observation_keys=KEYS, **FAST))
    env.reset(seed=0)
    for action in ([np.nan, 0.0], [0.1, 0.2, 0.3], "ahead"):
        with pytest.raises(ValueError, match="goal action"):
            env.step(action)
    with pytest.raises(ValueError, match="GoalActions needs"):
        GoalActions(gym.make("ScoutSLAM-v0", observation_keys=("odometry", "ranges")))
    with pytest.raises(ValueError, match="GoalActions needs"):
        GoalActions(gym.make("ScoutSLAM-v0", observation_keys=KEYS, flatten_observation=True, **FAST))
    with pytest.raises(ValueError, match="policy_keys"):
        GoalActions(gym.make("ScoutSLAM-v0", observation_keys=KEYS, **FAST), policy_keys=("camera",))
    for kwargs, name in (({"reach": -1.0}, "reach"), ({"reach": float("nan")}, "reach"),
                         ({"decision_steps": 0}, "decision_steps"), ({"decision_steps": 2.5}, "decision_steps"),
                         ({"target": "nearest"}, "target")):
        with pytest.raises(ValueError, match=name):
            GoalFollower(**kwargs)
    with pytest.raises(ValueError, match="observe"):
        GoalFollower().set_goal([0.0, 0.0])


def _room_follower(target):
    """A follower at (0, 0) heading +x whose grid holds a seen room 4 m square (walls all round
    but a doorway in the north wall) and nothing seen beyond it."""
    follower = GoalFollower(target=target)
    follower.observe({"pose_estimate": np.zeros(3), "ranges": np.full(32, 0.1)})  # sets the grid's origin
    grid = follower.map
    grid.grid[:] = UNKNOWN
    r0, c0 = grid.cell((-2.0, -2.0))
    r1, c1 = grid.cell((2.0, 2.0))
    grid.grid[r0:r1 + 1, c0:c1 + 1] = OCCUPIED
    grid.grid[r0 + 1:r1, c0 + 1:c1] = FREE
    door = grid.cell((0.0, 2.0))
    grid.grid[door[0], door[1] - 3:door[1] + 4] = FREE
    return follower, door


def test_a_frontier_target_ends_the_path_where_something_is_unseen():
    """With ``target="frontier"`` a goal inside the seen room (1.5 m ahead) is replaced by the
    frontier nearest it, the doorway's cells next to the unseen corridor, at least
    ``MIN_FRONTIER_DISTANCE`` away; with ``target="point"`` the path ends at the goal itself."""
    goal = [1.5 / 8.0, 0.0]
    point, _ = _room_follower("point")
    point.set_goal(goal)
    assert np.hypot(*(point.path[-1] - [1.5, 0.0])) < 0.2
    frontier, door = _room_follower("frontier")
    frontier.set_goal(goal)
    end = frontier.map.cell(frontier.path[-1])
    assert frontier.map.frontier()[end], end
    assert abs(end[0] - door[0]) <= 2 and abs(end[1] - door[1]) <= 3  # at the doorway
    assert np.hypot(*frontier.path[-1]) >= MIN_FRONTIER_DISTANCE


def test_a_frontier_target_with_no_frontier_in_reach_drives_to_the_point():
    """A grid seen all round (no unknown cell in the window) leaves no frontier: the goal point itself."""
    follower, _ = _room_follower("frontier")
    follower.map.grid[follower.map.grid == UNKNOWN] = FREE
    follower.set_goal([1.5 / 8.0, 0.0])
    assert not follower.map.frontier().any()
    assert np.hypot(*(follower.path[-1] - [1.5, 0.0])) < 0.2
