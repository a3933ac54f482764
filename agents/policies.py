"""Scripted policies: observation and info in, action out.

Every policy has ``reset(seed)`` and ``act(observation, info) -> action``. They use only what
the robot knows (observation, and info's ``collision`` flag, the bump sensor a Scout has).
"""

from __future__ import annotations

import numpy as np

from agents.evidence_grid import FREE, EvidenceGrid, breadth_first, path_to
from slam_gym.angles import wrap_angle


class RandomWalk:
    """Drive straight; after a bump, back off and turn in place by a random angle, then go on.

    A seeded random walk: the baseline every exploring policy should beat.
    """

    def __init__(self, forward: float = 0.9, turn_steps: tuple[int, int] = (4, 16), seed: int | None = None):
        self.forward = forward
        self.turn_steps = turn_steps
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)
        self._plan: list[np.ndarray] = []

    def act(self, observation, info: dict) -> np.ndarray:
        if info.get("collision") and not self._plan:
            back = [np.array([-0.6, -0.6], np.float32)] * 3
            direction = self._rng.choice([-1.0, 1.0])
            turn = [np.array([-direction, direction], np.float32)] * int(self._rng.integers(*self.turn_steps))
            self._plan = back + turn
        if self._plan:
            return self._plan.pop(0)
        wobble = self._rng.normal(0.0, 0.05)
        return np.clip(np.array([self.forward - wobble, self.forward + wobble], np.float32), -1, 1)


class WallPusher:
    """Forward at ``forward`` with random in-place turning bouts, and never backing off a wall: the
    kind of policy an early RL agent is. It spends long stretches pressed against walls, which is
    what the SLAM's wheel-slip handling must survive.

    Each step a bout starts with probability ``turn_probability``: ``turn_steps`` (a random number
    in the range) steps turning on the spot, in a random direction. Seeded by ``reset(seed)``.
    """

    def __init__(self, forward: float = 0.8, turn_probability: float = 0.05, turn_steps: tuple[int, int] = (4, 16),
                 seed: int | None = None):
        self.forward, self.turn_probability, self.turn_steps = forward, turn_probability, turn_steps
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)
        self._plan: list[np.ndarray] = []

    def act(self, observation, info: dict) -> np.ndarray:
        if not self._plan and self._rng.random() < self.turn_probability:
            direction = self._rng.choice([-1.0, 1.0])
            self._plan = [np.array([-direction, direction], np.float32) * 0.6] * int(self._rng.integers(*self.turn_steps))
        if self._plan:
            return self._plan.pop()
        return np.array([self.forward, self.forward], np.float32)


class PlanFollower:
    """Follow a loop of waypoints (the papers' movement plan: directions as a function of place).

    Steers towards the next waypoint with a proportional heading controller and slows down to
    turn. ``pose_source`` says where the pose comes from: ``"estimate"`` (the observation's
    ``pose_estimate``, the SLAM's belief: what a real robot has) or ``"truth"``
    (``info["true_pose"]``: for experiments that need the same path at every noise level).
    """

    def __init__(self, waypoints, pose_source: str = "estimate", tolerance: float = 0.3, loop: bool = True):
        points = np.asarray(waypoints, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 1 or not np.all(np.isfinite(points)):
            raise ValueError(f"waypoints must be an (N, 2) array of finite points, got shape {points.shape}")
        if pose_source not in ("estimate", "truth"):
            raise ValueError(f"pose_source={pose_source!r}; choose 'estimate' or 'truth'")
        self.waypoints = points
        self.pose_source = pose_source
        self.tolerance = float(tolerance)
        self.loop = loop
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.index = 0

    @property
    def done(self) -> bool:
        return not self.loop and self.index >= len(self.waypoints)

    def act(self, observation, info: dict) -> np.ndarray:
        if self.pose_source == "truth":
            x, y, theta = info["true_pose"]
        else:
            x, y, theta = np.asarray(observation["pose_estimate"], dtype=float)
        if self.done:
            return np.zeros(2, np.float32)
        goal = self.waypoints[self.index % len(self.waypoints)]
        if np.hypot(goal[0] - x, goal[1] - y) < self.tolerance:
            self.index += 1
            if self.done:
                return np.zeros(2, np.float32)
            goal = self.waypoints[self.index % len(self.waypoints)]
        return steer(x, y, theta, goal)


def steer(x: float, y: float, theta: float, goal) -> np.ndarray:
    """Proportional heading control towards ``goal``: turn on the spot when facing away."""
    error = wrap_angle(float(np.arctan2(goal[1] - y, goal[0] - x) - theta))
    turn = float(np.clip(2.0 * error, -1.0, 1.0))
    forward = max(0.0, 1.0 - abs(error))
    return np.clip(np.array([forward - turn / 2, forward + turn / 2]), -1, 1).astype(np.float32)


class WallFollower:
    """Keep a wall on the right at ``distance`` metres, using the ``ranges`` observation.

    ``ranges[k]`` is the distance along heading + 2 pi k / K (right side: k = 3K/4, ahead: k = 0).
    The rays at -90 and -45 degrees give the wall's angle ``alpha`` and distance; a proportional
    law on the distance 0.3 m ahead keeps the robot parallel. It turns left on the spot when a wall
    is ahead, curves right when it has lost the wall, and backs off after a bump.
    """

    def __init__(self, distance: float = 0.45, gain: float = 1.5):
        self.distance, self.gain = distance, gain
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._recover = 0

    def act(self, observation, info: dict) -> np.ndarray:
        ranges = np.asarray(observation["ranges"], dtype=float)
        k = len(ranges)
        if info.get("collision") and self._recover == 0:
            self._recover = 8  # back off, then turn away from the wall
        if self._recover > 0:
            self._recover -= 1
            return np.array([-0.5, -0.5] if self._recover >= 4 else [-0.5, 0.5], np.float32)
        ahead = ranges[np.r_[-(k // 16) : k // 16 + 1]].min()
        if ahead < 0.4:
            return np.array([-0.4, 0.4], np.float32)  # wall ahead: turn left on the spot
        # Wall angle and distance from the rays at -90 and -45 degrees (right side).
        b, a = ranges[(3 * k) // 4], ranges[(7 * k) // 8]
        if b > 1.5 and a > 2.0:
            return np.array([0.6, 0.45], np.float32)  # lost the wall: curve right to find it
        spread = np.pi / 4
        alpha = np.arctan2(a * np.cos(spread) - b, a * np.sin(spread))
        lookahead = b * np.cos(alpha) + 0.3 * np.sin(alpha)
        turn = float(np.clip(self.gain * (self.distance - lookahead), -0.4, 0.4))
        forward = 0.8 if ahead > 1.0 else 0.5
        return np.clip(np.array([forward - turn / 2, forward + turn / 2]), -1, 1).astype(np.float32)


class FrontierExplorer:
    """Frontier-based exploration (Yamauchi 1997) planned on the SLAM's pose estimate.

    An occupancy grid in the estimate's frame is filled from the ``ranges`` ring (free along each
    ray, occupied at its end within ``sensor_range``); frontiers are free cells next to unknown
    ones. Every ``replan_every`` steps, or when the current path is used up, a breadth-first
    search over free cells kept ``clearance`` away from obstacles finds the nearest frontier; the
    robot follows that path with ``steer`` on ``pose_estimate``. It needs the observation keys
    ``pose_estimate`` and ``ranges``.
    """

    def __init__(self, resolution: float = 0.2, sensor_range: float = 3.0, clearance: float = 0.25,
                 replan_every: int = 25, extent: float = 80.0, seed: int | None = None):
        self.resolution, self.sensor_range, self.clearance = resolution, sensor_range, clearance
        self.replan_every, self.extent = replan_every, extent
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self.map = EvidenceGrid(self.resolution, self.sensor_range, self.clearance, self.extent)
        self.path: list[np.ndarray] = []
        self.steps = 0
        self.backing = 0
        self.fallback = RandomWalk(seed=seed)

    def _plan(self, pose: np.ndarray) -> list[np.ndarray]:
        blocked = self.map.blocked()
        free = (self.map.grid == FREE) & ~blocked
        frontier = self.map.frontier(blocked)
        start = self.map.cell(pose)
        min_cells = int(0.6 / self.resolution)
        parent, goal = breadth_first(start, free, lambda cell: frontier[cell] and abs(cell[0] - start[0])
                                     + abs(cell[1] - start[1]) >= min_cells)
        if goal is None:
            return []
        return self.map.centres(path_to(parent, goal)[2::3])

    def act(self, observation, info: dict) -> np.ndarray:
        pose = np.asarray(observation["pose_estimate"], dtype=float)
        self.map.integrate(pose, np.asarray(observation["ranges"], dtype=float))
        self.steps += 1
        if info.get("collision") and self.backing == 0:
            self.backing, self.path = 4, []
        if self.backing > 0:
            self.backing -= 1
            return np.array([-0.5, -0.5], np.float32)
        while self.path and np.hypot(*(self.path[0] - pose[:2])) < 0.25:
            self.path.pop(0)
        if not self.path or self.steps % self.replan_every == 0:
            self.path = self._plan(pose)
        if not self.path:
            return self.fallback.act(observation, info)
        return steer(pose[0], pose[1], pose[2], self.path[0])
