"""Goal actions: a policy chooses where to go, a planner on the robot's own map drives there.

Active Neural SLAM (Chaplot et al., ICLR 2020, Sec. 3) splits exploration the same way: a global
policy picks a long-term goal on the map every 25 steps, and a planner with a local controller
takes the steps. Learning *where* to go is then a decision every ``decision_steps`` steps instead
of a wheel command every step, and walls and doorways are the planner's job.

- ``GoalFollower``: the planner and controller. It keeps an ``EvidenceGrid`` filled from the
  ``ranges`` ring laid out from ``pose_estimate`` (the robot's knowledge, never the ground truth).
  A goal action ``a`` in [-1, 1]^2 is the point ``reach * a`` metres ahead (``a[0]``) and to the
  left (``a[1]``) of the estimated pose; the follower plans a breadth-first path over cells kept
  clear of obstacles (unknown cells count as passable), within a square window of 1.5 ``reach``
  about the robot, to the reached cell nearest that point (a goal reachable only by a detour
  beyond the window gets the nearest cell inside it), and steers along it for at most
  ``decision_steps`` steps. It backs off after a bump and plans
  again; where no step leads nearer the goal, it turns on the spot for one step.
- Frontier choices (``candidates=K``): the action is instead an index into the ``K`` nearest
  frontier clusters (connected frontier cells, seen floor next to unseen), ranked by the length of
  the shortest path over seen floor to their nearest cell, the choice a learnt frontier selector
  makes (Niroui et al., RA-L 2019). The follower drives that path; its observation
  ``frontier_candidates`` (``CANDIDATE_FEATURES`` per slot) describes each cluster to the policy.
  Always choosing 0 is the nearest-frontier explorer (Yamauchi 1997); an index past the clusters
  found takes the nearest, and with none found the goal is ``reach`` straight ahead. What the
  ring misses the bumper tells: a bump marks the grid, a goal not reached after one (or without
  progress) is given up for the episode, and a decision that left the robot where it was makes
  the next one start by turning on the spot.
- ``GoalActions``: a Gymnasium wrapper whose action is the goal. One wrapper step runs the
  follower until the decision ends (its steps are used up, the path is done, or the episode
  ends); the reward is the sum of the steps' rewards, ``info`` is the last step's, with
  ``decision_steps`` (the environment steps taken). The observation is the inner one without the
  keys only the follower reads (``FOLLOWER_KEYS``, unless the policy asks for them too).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.evidence_grid import OCCUPIED, EvidenceGrid, breadth_first, path_to
from agents.policies import steer
from slam_gym import validation as check

FOLLOWER_KEYS = ("pose_estimate", "ranges")
# What a goal drives to: "point", the reached cell nearest the goal point; "frontier", the reached
# frontier cell (seen floor next to unseen) nearest it, so that every decision ends where
# something is left to see (the policy learns which frontier to take, as in Niroui et al., RA-L
# 2019); "frontier" falls back to "point" when no frontier lies in the window.
TARGETS = ("point", "frontier")
# Frontier clusters a goal policy may choose among (each a slot of the action and the observation).
MAX_CANDIDATES = 64
MIN_FRONTIER_DISTANCE = 0.6  # metres: a frontier under the robot is seen by looking round, not by driving
# Frontier choices give a goal up when a decision ends farther than ARRIVED from it after a bump or
# having come less than MIN_PROGRESS nearer; frontier cells within UNREACHABLE_RADIUS of a goal
# given up are not offered again that episode (metres).
ARRIVED, MIN_PROGRESS, UNREACHABLE_RADIUS = 0.4, 0.1, 0.5
# A frontier choice that moved the robot less than STUCK_DISTANCE (metres) leaves it wedged; the
# next decision first turns on the spot for ESCAPE_STEPS steps.
STUCK_DISTANCE, ESCAPE_STEPS = 0.05, 6
BUMP_REACH = 0.15  # metres ahead of the pose where a bump marks the grid occupied (frontier choices)
# Per frontier-cluster slot of ``frontier_candidates``: 1 for a cluster (0: an empty slot, all
# zeros); the path length to it; its nearest cell ahead of and to the left of the estimated pose;
# the cluster's length (cells), log-scaled. Distances are in units of CANDIDATE_SCALE metres so
# that the features are of order one.
CANDIDATE_FEATURES = ("present", "path_length", "ahead", "left", "log_cells")
CANDIDATE_SCALE = 10.0
CANDIDATES_KEY = "frontier_candidates"  # the observation key of the table


def candidates_space(k: int) -> spaces.Box:
    """The observation space of the ``CANDIDATES_KEY`` table of ``k`` frontier choices."""
    return spaces.Box(-np.inf, np.inf, (k, len(CANDIDATE_FEATURES)), np.float32)


class GoalFollower:
    """Drive to goal actions (the module docstring) on an occupancy grid of the robot's readings.

    Parameters
    ----------
    reach : metres to the goal of an action at the edge of [-1, 1]^2, along each axis.
    decision_steps : the most steps one goal is followed.
    target : ``TARGETS``: drive to the reached cell ("point") or frontier cell ("frontier")
        nearest the goal point.
    resolution, clearance : the occupancy grid's cell size and the distance kept from obstacles.
    candidates : 0 for point goals; ``K`` > 0 for frontier choices among the ``K`` nearest
        frontier clusters (the module docstring; ``frontier_candidates``, ``set_goal``).
    """

    def __init__(self, reach: float = 8.0, decision_steps: int = 25, resolution: float = 0.2,
                 clearance: float = 0.25, target: str = "point", candidates: int = 0):
        self.reach = check.number("reach", reach, 0.0, low_open=True)
        self.decision_steps = check.integer("decision_steps", decision_steps, 1)
        self.target = check.choice("target", target, TARGETS)
        self.candidates = check.integer("candidates", candidates, 0, MAX_CANDIDATES)
        if self.candidates and self.target != "point":
            raise ValueError(f"target={self.target!r} applies to point goals: with candidates={self.candidates} "
                             "the goal is a frontier already (set candidates=0 for point goals)")
        self.map = EvidenceGrid(resolution=resolution, clearance=clearance)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.map.reset()
        self.path: list[np.ndarray] = []
        self.goal = None
        self.steps_left = 0
        self.backing = 0
        self._pose = None
        self._options = None
        self.unreachable: list[np.ndarray] = []  # frontier goals given up (frontier choices)
        self._decision = None  # (start position, path length in cells, bumped) of a frontier choice
        self._escape = 0  # steps left of turning on the spot to get free (frontier choices)
        self._last_command = None
        self._stuck = 0  # decisions that did not move the robot

    @property
    def needs_goal(self) -> bool:
        """True when the current decision is over (or none was made)."""
        return self.steps_left <= 0

    def observe(self, observation, info: dict | None = None) -> None:
        """Lay one observation's ``ranges`` into the grid from its ``pose_estimate`` (once per
        step); ``info``: the same step's, whose ``collision`` frontier choices lay into the grid
        (``_mark_bump``) and count against the decision under way."""
        self._pose = np.asarray(observation["pose_estimate"], dtype=float)
        self.map.integrate(self._pose, np.asarray(observation["ranges"], dtype=float))
        self._options = None  # frontier clusters of the last map, found when asked for
        if self.candidates and info is not None and info.get("collision"):
            self._mark_bump()
            if self._decision is not None:
                self._decision = (*self._decision[:2], True)
        if self._decision is not None and self.needs_goal:
            self._judge_decision()

    def _mark_bump(self) -> None:
        """Lay a bump into the grid (frontier choices): the cell ``BUMP_REACH`` ahead of the pose
        (behind it when the last command reversed) becomes occupied, as a bumper marks a costmap.
        The ring can miss what stops the body (a door jamb between two rays, a corner the path
        cuts), and a plan through it would bump there again and again."""
        sign = -1.0 if self._last_command is not None and self._last_command.sum() < 0 else 1.0
        x, y, theta = self._pose
        start = self.map.cell(self._pose)
        for reach in (BUMP_REACH, BUMP_REACH + self.map.resolution):
            cell = self.map.cell((x + sign * reach * np.cos(theta), y + sign * reach * np.sin(theta)))
            if cell != start:
                self.map.grid[cell] = OCCUPIED
                return

    def _judge_decision(self) -> None:
        """At the end of a frontier choice: a goal not reached after a bump, or without its path
        (over ``passable_from``) growing ``MIN_PROGRESS`` shorter, is given up (``unreachable``):
        a frontier seen past a corner may lie in the grid's free cells and yet not be reachable,
        and choosing it again and again would hold the robot there (frontier explorers blacklist
        such goals). A decision that left the robot where it was, short of its goal, makes the
        next one start by turning on the spot."""
        start, length, bumped = self._decision
        self._decision = None
        position = self._pose[:2]
        if np.hypot(*(self.goal - position)) <= ARRIVED:
            return
        path = self._path_to_cell(self.map.cell(self.goal))
        progress = (length - (len(path) - 1)) * self.map.resolution if path is not None else -np.inf
        if (bumped or progress < MIN_PROGRESS) and not any(
                np.hypot(*(self.goal - p)) < UNREACHABLE_RADIUS for p in self.unreachable):
            self.unreachable.append(self.goal.copy())
        if np.hypot(*(position - start)) < STUCK_DISTANCE:
            # Wedged (backing off did not free the body): turn on the spot, each time the other
            # way, as the frontier explorer's random-walk fallback does.
            self._stuck += 1
            self._escape = ESCAPE_STEPS

    def _path_to_cell(self, target: tuple[int, int]) -> list | None:
        """The cells of a shortest path from the last pose to ``target`` over ``passable_from``
        (None when there is none)."""
        start = self.map.cell(self._pose)
        parent, reached = breadth_first(start, self.map.passable_from(start), lambda cell: cell == target)
        return None if reached is None else path_to(parent, reached)

    def frontier_options(self) -> list[tuple[tuple[int, int], list, int]]:
        """The ``candidates`` nearest frontier clusters of the grid from the last observed pose:
        (its nearest cell, the path of cells to it, the cluster's cells) each, nearest first.

        A breadth-first search over seen floor kept clear of obstacles, as the frontier explorer
        plans (with a way out of the margin, ``EvidenceGrid.passable_from``), reaches every
        cluster's nearest cell first; clusters are 8-connected frontier cells (Yamauchi 1997), and
        a cell within ``MIN_FRONTIER_DISTANCE`` of the robot, or within ``UNREACHABLE_RADIUS`` of
        a goal given up this episode (``unreachable``), does not count."""
        if self._options is not None:
            return self._options
        from scipy import ndimage

        blocked = self.map.blocked()
        frontier = self.map.frontier(blocked)
        labels, _ = ndimage.label(frontier, structure=np.ones((3, 3), bool))
        start = self.map.cell(self._pose)
        parent, _ = breadth_first(start, self.map.passable_from(start, blocked))
        cells = np.array(list(parent))  # in breadth-first order: nearest first
        label = labels[cells[:, 0], cells[:, 1]]
        counted = np.flatnonzero(self._far(cells, start) & (label > 0))
        if self.unreachable:
            centres = np.array(self.map.centres(cells[counted])).reshape(-1, 2)
            given_up = np.array(self.unreachable)
            near = ((centres[:, None, :] - given_up[None]) ** 2).sum(-1).min(axis=1) < UNREACHABLE_RADIUS**2
            counted = counted[~near]
        _, first = np.unique(label[counted], return_index=True)  # each cluster's first reached cell
        sizes = np.bincount(labels.ravel())
        self._options = []
        for index in np.sort(counted[first])[: self.candidates]:
            cell = tuple(int(v) for v in cells[index])
            self._options.append((cell, path_to(parent, cell), int(sizes[labels[cell]])))
        return self._options

    def frontier_candidates(self) -> np.ndarray:
        """``frontier_candidates``: a (``candidates``, ``len(CANDIDATE_FEATURES)``) float32 array,
        one row per slot of ``frontier_options`` (the module constants say what each column holds)."""
        rows = np.zeros((self.candidates, len(CANDIDATE_FEATURES)), np.float32)
        x, y, theta = self._pose
        c, s = np.cos(theta), np.sin(theta)
        for k, (cell, path, size) in enumerate(self.frontier_options()):
            dx, dy = self.map.centres([cell])[0] - (x, y)
            rows[k] = (1.0, (len(path) - 1) * self.map.resolution / CANDIDATE_SCALE,
                       (c * dx + s * dy) / CANDIDATE_SCALE, (c * dy - s * dx) / CANDIDATE_SCALE, np.log1p(size) / 4.0)
        return rows

    def goal_point(self, action) -> np.ndarray:
        """The map-frame point of goal ``action`` (clipped to [-1, 1]^2) from the observed pose."""
        try:
            a = np.asarray(action, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"a goal action is 2 finite numbers in [-1, 1] (ahead, left), got {action!r}")
        ahead, left = self.reach * np.clip(a, -1.0, 1.0)
        x, y, theta = self._pose
        c, s = np.cos(theta), np.sin(theta)
        return np.array([x + c * ahead - s * left, y + s * ahead + c * left])

    def set_goal(self, action) -> None:
        """Start a decision: plan to goal ``action`` from the last observed pose (with frontier
        choices, ``action`` is the index of one of ``frontier_options``)."""
        if self._pose is None:
            raise ValueError("observe() an observation before setting a goal")
        index = _choice(action, self.candidates) if self.candidates else None
        goal = None if self.candidates else self.goal_point(action)
        self.steps_left = self.decision_steps
        self.backing = 0
        self._decision = None
        if self.candidates:
            options = self.frontier_options()
            if options:
                cell, path, _ = options[index if index < len(options) else 0]
                self.goal = self.map.centres([cell])[0]
                self.path = self._waypoints(path)
                self._decision = (self._pose[:2].copy(), len(path) - 1, False)
                return
            goal = self.goal_point((1.0, 0.0))  # no frontier in sight: straight ahead
        self.goal = goal
        self.path = self._plan()
        if self.candidates and not self.path:
            self.backing = 4  # hemmed in with nothing to choose: back off, then plan again

    def _plan(self) -> list[np.ndarray]:
        """Waypoints (every third cell, and the last) of a shortest path to the reached cell
        (with ``target="frontier"``, frontier cell) nearest the goal."""
        start = self.map.cell(self._pose)
        target = self.map.cell(self.goal)
        window = int(np.ceil(1.5 * self.reach / self.map.resolution)) + 2
        blocked = self.map.blocked()
        stop = (lambda cell: cell == target) if self.target == "point" else None
        parent, reached = breadth_first(start, ~blocked, stop, window)
        if reached is None:
            cells = np.array(list(parent))
            if self.target == "frontier":
                frontier = self.map.frontier(blocked)[cells[:, 0], cells[:, 1]]
                far = self._far(cells, start)
                if np.any(frontier & far):
                    cells = cells[frontier & far]
            d2 = ((cells - np.array(target)) ** 2).sum(axis=1)
            reached = tuple(int(v) for v in cells[int(np.argmin(d2))])  # first reached among the nearest
        return self._waypoints(path_to(parent, reached))

    def _far(self, cells: np.ndarray, start) -> np.ndarray:
        """(k,) bool: the (k, 2) ``cells`` at least ``MIN_FRONTIER_DISTANCE`` (city-block) from ``start``."""
        return np.abs(cells - np.array(start)).sum(axis=1) * self.map.resolution >= MIN_FRONTIER_DISTANCE

    def _waypoints(self, path: list) -> list[np.ndarray]:
        """The map points of every third cell of a path of cells (start first) and of its last."""
        return self.map.centres(path[2::3] + [path[-1]] if len(path) > 1 else [])

    def act(self, info: dict) -> np.ndarray:
        """The wheel command of one step of the current decision (``info``: the last step's)."""
        self._last_command = self._command(info)
        return self._last_command

    def _command(self, info: dict) -> np.ndarray:
        pose = self._pose
        if self._escape > 0:  # turning free comes before the decision's own steps
            self._escape -= 1
            turn = 0.6 if self._stuck % 2 else -0.6
            return np.array([-turn, turn], np.float32)
        self.steps_left -= 1
        if info.get("collision") and self.backing == 0:
            self.backing = 4
        if self.backing > 0:
            self.backing -= 1
            if self.backing == 0:
                path = self._path_to_cell(self.map.cell(self.goal)) if self._decision is not None else None
                self.path = self._waypoints(path) if path is not None else self._plan()
            return np.array([-0.5, -0.5], np.float32)
        while self.path and np.hypot(*(self.path[0] - pose[:2])) < 0.25:
            self.path.pop(0)
        if not self.path:
            self.steps_left = 0  # arrived, or no step leads nearer: look round and decide again
            return np.array([-0.6, 0.6], np.float32)
        if len(self.path) == 1 and np.hypot(*(self.path[0] - pose[:2])) < ARRIVED:
            self.steps_left = 0  # the goal is as good as reached
        return steer(pose[0], pose[1], pose[2], self.path[0])


def _choice(action, n: int) -> int:
    """The integer index in [0, n) that ``action`` (a number or a one-element array) holds."""
    try:
        a = np.asarray(action).reshape(-1)
        ok = a.shape == (1,) and a.dtype.kind in "iu" and 0 <= int(a[0]) < n  # not bool, not float
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"a frontier choice is an integer in [0, {n}), got {action!r}")
    return int(a[0])


class GoalActions(gym.Wrapper):
    """``ScoutSLAM-v0`` with goal actions (the module docstring).

    - Action: ``Box(-1, 1, (2,), float32)``, the goal ``reach * a`` metres ahead and to the left of
      the estimated pose; non-finite or wrongly shaped actions raise ``ValueError``. With
      ``candidates=K``: ``Discrete(K)``, the frontier cluster to drive to (``GoalFollower``).
    - Observation: the inner ``Dict`` restricted to ``policy_keys``; with ``candidates=K``, also
      ``frontier_candidates`` (``CANDIDATES_KEY``), ``candidates_space(K)``: ``Box(-inf, inf,
      (K, len(CANDIDATE_FEATURES)), float32)``.
    - Reward: the sum of the inner rewards over the decision's steps; ``terminated`` and
      ``truncated`` are the last step's, and ``info`` is its info with ``decision_steps``.
    - Reset: the inner reset, and an empty occupancy grid.

    Parameters
    ----------
    env : a ScoutSLAM-v0 environment (unflattened) whose observation holds ``FOLLOWER_KEYS``.
    policy_keys : the observation keys the policy sees (default: all but ``FOLLOWER_KEYS``).
    reach, decision_steps, target, candidates : ``GoalFollower``'s.
    """

    def __init__(self, env, policy_keys=None, reach: float = 8.0, decision_steps: int = 25, target: str = "point",
                 candidates: int = 0):
        super().__init__(env)
        inner = env.observation_space
        if not isinstance(inner, spaces.Dict) or any(k not in inner.spaces for k in FOLLOWER_KEYS):
            raise ValueError(f"GoalActions needs an unflattened observation with the keys {FOLLOWER_KEYS}")
        keys = tuple(policy_keys) if policy_keys is not None else tuple(k for k in inner.spaces if k not in FOLLOWER_KEYS)
        unknown = [k for k in keys if k not in inner.spaces]
        if unknown or not keys:
            raise ValueError(f"policy_keys={keys!r}: choose from the environment's keys {tuple(inner.spaces)}")
        self.policy_keys = keys
        self.follower = GoalFollower(reach=reach, decision_steps=decision_steps, target=target, candidates=candidates)
        self.observation_space = spaces.Dict({k: inner.spaces[k] for k in keys})
        if self.follower.candidates:
            self.observation_space = spaces.Dict({**self.observation_space.spaces,
                                                  CANDIDATES_KEY: candidates_space(self.follower.candidates)})
            self.action_space = spaces.Discrete(self.follower.candidates)
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._info: dict = {}

    def _policy_observation(self, observation) -> dict:
        return policy_observation(observation, self.policy_keys, self.follower)

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.follower.reset()
        self.follower.observe(observation)
        self._info = info
        return self._policy_observation(observation), info

    def step(self, action):
        self.follower.set_goal(action)
        total, steps = 0.0, 0
        while True:
            observation, reward, terminated, truncated, info = self.env.step(self.follower.act(self._info))
            self.follower.observe(observation, info)
            self._info = info
            total += float(reward)
            steps += 1
            if terminated or truncated or self.follower.needs_goal:
                break
        return self._policy_observation(observation), total, terminated, truncated, {**info, "decision_steps": steps}


def policy_observation(observation, policy_keys, follower: GoalFollower) -> dict:
    """What a goal policy sees of ``observation`` (once ``follower`` has observed it): its
    ``policy_keys``, and with frontier choices the follower's ``frontier_candidates``."""
    seen = {k: observation[k] for k in policy_keys}
    if follower.candidates:
        seen[CANDIDATES_KEY] = follower.frontier_candidates()
    return seen
