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


def _path_lengths(passable, start):
    """4-connected path lengths (cells) from ``start`` over ``passable`` by a numpy wavefront, an
    implementation independent of the follower's breadth-first search (-1: not reached)."""
    dist = np.full(passable.shape, -1)
    dist[start] = 0
    front = np.zeros(passable.shape, bool)
    front[start] = True
    d = 0
    while front.any():
        d += 1
        grown = np.zeros_like(front)
        grown[1:] |= front[:-1]
        grown[:-1] |= front[1:]
        grown[:, 1:] |= front[:, :-1]
        grown[:, :-1] |= front[:, 1:]
        front = grown & passable & (dist < 0)
        dist[front] = d
    return dist


@pytest.mark.parametrize("layout,seed", [("office", 0), ("random", 2)])
def test_frontier_choices_are_the_nearest_cell_of_each_nearest_cluster(layout, seed):
    """After a few decisions, the offered clusters are distinct clusters of frontier cells, nearest
    first by path over seen floor clear of obstacles (``passable_from``); option 0 is the nearest frontier cell at least
    ``MIN_FRONTIER_DISTANCE`` off (the frontier explorer's target), each option the nearest cell of
    its cluster; the observation's rows describe them and the empty slots are zeros."""
    from scipy import ndimage

    from agents.goal_actions import CANDIDATE_FEATURES, CANDIDATE_SCALE

    env = GoalActions(gym.make("ScoutSLAM-v0", layout=layout, slam=None, observation_keys=KEYS, **FAST), candidates=6)
    assert env.action_space == gym.spaces.Discrete(6)
    assert env.observation_space["frontier_candidates"].shape == (6, len(CANDIDATE_FEATURES))
    obs, info = env.reset(seed=seed)
    for _ in range(4):
        obs, *_ = env.step(0)
    follower = env.follower
    options = follower.frontier_options()
    assert 2 <= len(options) <= 6
    grid = follower.map
    blocked = grid.blocked()
    frontier = grid.frontier(blocked)
    start = grid.cell(follower._pose)
    dist = _path_lengths(grid.passable_from(start, blocked), start)
    rows, cols = np.nonzero(frontier & (dist >= 0))
    far = (np.abs(rows - start[0]) + np.abs(cols - start[1])) * grid.resolution >= MIN_FRONTIER_DISTANCE
    labels, _ = ndimage.label(frontier, structure=np.ones((3, 3), bool))
    lengths = [len(path) - 1 for _, path, _ in options]
    assert lengths == sorted(lengths) and lengths[0] == dist[rows[far], cols[far]].min()
    assert len({labels[cell] for cell, _, _ in options}) == len(options)
    for cell, path, size in options:
        assert frontier[cell] and path[0] == start and path[-1] == cell and dist[cell] == len(path) - 1
        same = (labels[rows, cols] == labels[cell]) & far
        assert dist[cell] == dist[rows[same], cols[same]].min() and size == (labels == labels[cell]).sum()
    table = obs["frontier_candidates"]
    assert np.array_equal(table[:, 0], np.arange(6) < len(options)) and not table[len(options):].any()
    assert np.allclose(table[: len(options), 1], np.array(lengths) * grid.resolution / CANDIDATE_SCALE)
    x, y, theta = follower._pose
    for row, (cell, _, _) in zip(table, options):
        centre = grid.centres([cell])[0]
        ahead, left = row[2:4] * CANDIDATE_SCALE
        assert np.allclose([x + np.cos(theta) * ahead - np.sin(theta) * left,
                            y + np.sin(theta) * ahead + np.cos(theta) * left], centre, atol=1e-4)


def _two_door_follower():
    """``_room_follower`` with a second doorway, in the east wall, farther from the robot at (0, 0)
    once a wall inside the room makes the way there longer."""
    follower, north = _room_follower("point")
    follower.candidates = 4
    grid = follower.map
    east = grid.cell((2.0, 0.0))
    grid.grid[east[0] - 3:east[0] + 4, east[1]] = FREE
    wall = grid.cell((1.0, 0.0))
    grid.grid[wall[0] - 5:wall[0] + 6, wall[1]] = OCCUPIED  # north-south, between the robot and the east door
    follower._options = None
    return follower, north, east


def test_a_frontier_choice_drives_to_the_chosen_cluster():
    """Choice 0 leads to the nearer doorway, choice 1 to the other; a choice past the clusters found
    takes the nearest; with no frontier the goal is ``reach`` straight ahead; a choice that is not
    an integer in [0, K) is a ValueError."""
    follower, north, east = _two_door_follower()
    options = follower.frontier_options()
    assert len(options) == 2
    ends = []
    for choice in (0, 1, 3, np.int64(1), np.array([0])):
        follower.set_goal(choice)
        ends.append(follower.map.cell(follower.path[-1]))
    near = lambda cell, door: abs(cell[0] - door[0]) <= 3 and abs(cell[1] - door[1]) <= 3  # noqa: E731
    assert near(ends[0], north) and near(ends[1], east) and ends[2] == ends[0] == ends[4] and ends[3] == ends[1]
    for bad in (-1, 4, 1.5, 1.0, True, np.nan, [0, 1], "one", None):
        with pytest.raises(ValueError, match="frontier choice"):
            follower.set_goal(bad)
    follower.map.grid[follower.map.grid == UNKNOWN] = FREE
    follower._options = None
    follower.set_goal(2)
    assert not follower.frontier_options() and follower.path and follower.path[-1][0] > 2.5
    with pytest.raises(ValueError, match="candidates"):
        GoalFollower(candidates=-1)
    with pytest.raises(ValueError, match="applies to point goals"):
        GoalFollower(candidates=4, target="frontier")


def test_a_robot_inside_the_obstacle_margin_can_plan_its_way_out():
    """A robot on a cell marked occupied beside a wall (blocked all round by the margin) still has
    a path onto clear floor through the unoccupied cells next to it, and nowhere through the wall."""
    follower, _ = _room_follower("point")
    grid = follower.map
    start = grid.cell((-1.8, 0.0))  # a cell from the west wall, inside its margin
    grid.grid[start] = OCCUPIED
    blocked = grid.blocked()
    clear = (grid.grid == FREE) & ~blocked
    r, c = start
    assert blocked[start] and not any(clear[n] for n in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)))
    passable = grid.passable_from(start, blocked)
    dist = _path_lengths(passable, start)
    assert (dist[clear] > 0).any() and (dist[clear] >= 0).sum() == clear.sum()  # all of the room's clear floor
    margin = max(1, round(grid.clearance / grid.resolution)) + 1  # the clearance margin's cells, and one
    near = np.abs(np.indices(passable.shape) - np.array(start)[:, None, None]).sum(0) <= margin
    assert np.array_equal(passable, clear | (near & (grid.grid != OCCUPIED)))


def test_a_bump_on_a_frontier_choice_marks_the_grid_and_an_unreached_goal_is_given_up():
    """A bump (the step's ``info["collision"]``) after a forward command marks the cell
    ``BUMP_REACH`` ahead occupied, after a reverse one the cell behind; a decision that ends short
    of its goal after a bump gives the goal up (once), and cells near it are not offered again; a
    decision that left the robot where it was makes the next one turn on the spot first, without
    using the decision's steps."""
    from agents.goal_actions import BUMP_REACH, ESCAPE_STEPS, UNREACHABLE_RADIUS

    follower, north, east = _two_door_follower()
    pose = np.array([0.1, 0.1, np.pi / 2])  # a cell's centre, facing the north doorway
    seen = {"pose_estimate": pose, "ranges": np.full(32, 0.05)}  # rays ending in the robot's own cell
    follower._pose = pose
    follower.set_goal(0)
    goal = follower.goal.copy()
    assert np.hypot(*(goal - follower.map.centres([north])[0])) < 0.7
    ahead, behind = follower.map.cell((0.1, 0.1 + BUMP_REACH)), follower.map.cell((0.1, 0.1 - BUMP_REACH))
    assert follower.map.cell(pose) not in (ahead, behind)
    assert follower.map.grid[ahead] == FREE and follower.map.grid[behind] == FREE
    assert follower.act({}).min() > 0  # driving on
    follower.observe(seen, {"collision": True})
    assert follower.map.grid[ahead] == OCCUPIED and follower.map.grid[behind] == FREE
    assert follower.act({"collision": True}).max() < 0  # backing off
    follower.observe(seen, {"collision": True})  # a bump while reversing marks the cell behind
    assert follower.map.grid[behind] == OCCUPIED
    follower.steps_left = 0  # the decision ends here, short of the doorway
    follower.observe(seen, {})
    assert len(follower.unreachable) == 1 and np.array_equal(follower.unreachable[0], goal)
    for cell, _, _ in follower.frontier_options():
        assert np.hypot(*(follower.map.centres([cell])[0] - goal)) >= UNREACHABLE_RADIUS
    # the robot did not move during that decision: the next one starts by turning on the spot
    follower.set_goal(0)
    turns = np.array([follower.act({}) for _ in range(ESCAPE_STEPS)])
    assert np.all(turns[:, 0] == -turns[:, 1]) and np.all(turns[:, 0] != 0)
    assert follower.steps_left == follower.decision_steps
    assert not np.all(follower.act({}) == turns[0]) and follower.steps_left == follower.decision_steps - 1


@pytest.mark.parametrize("seed", [104, 108])
def test_always_the_nearest_frontier_choice_never_stalls_in_the_office(seed):
    """Choosing the nearest frontier cluster at every decision, with the filter's own estimate:
    on these two starts the robot meets an obstacle its ring reads past, which the bumps mark,
    so it neither keeps driving into it nor stays there: no 200 steps pass without new floor
    seen, and the episode covers more than a quarter of the office (the frontier explorer: 0.37
    to 0.40). A follower that does not mark bumps stays there for the last 500 steps, covering
    0.17 to 0.19."""
    keys = ("local_map", "odometry", "pose_uncertainty") + FOLLOWER_KEYS
    env = GoalActions(gym.make("ScoutSLAM-v0", layout="office", observation_keys=keys, max_episode_steps=1000),
                      candidates=4)
    env.reset(seed=seed)
    steps, last_gain, coverage = 0, 0, 0.0
    while True:
        _, _, terminated, truncated, info = env.step(0)
        steps += info["decision_steps"]
        if info["coverage"] > coverage + 1e-3:
            coverage, last_gain = info["coverage"], steps
        assert steps - last_gain < 200, (steps, coverage)
        if terminated or truncated:
            break
    assert info["coverage"] >= 0.27, info["coverage"]


def test_a_path_out_of_the_margin_at_the_grid_edge():
    """``passable_from`` a cell on the grid's border (or a corner) clips its neighbourhood to the grid."""
    follower, _ = _room_follower("point")
    grid = follower.map
    n_rows, n_cols = grid.grid.shape
    for start in ((n_rows - 1, n_cols // 2), (0, 0), (n_rows - 1, n_cols - 1), (n_rows // 2, 0)):
        passable = grid.passable_from(start)
        assert passable.shape == grid.grid.shape and passable[start]
