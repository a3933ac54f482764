"""Scripted policies: observation and info in, action out.

Every policy has ``reset(seed)`` and ``act(observation, info) -> action``. They use only what
the robot knows (observation, and info's ``collision`` flag, the bump sensor a Scout has).
"""

from __future__ import annotations

import numpy as np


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
        error = (np.arctan2(goal[1] - y, goal[0] - x) - theta + np.pi) % (2 * np.pi) - np.pi
        turn = float(np.clip(2.0 * error, -1.0, 1.0))
        forward = max(0.0, 1.0 - abs(error))
        return np.clip(np.array([forward - turn / 2, forward + turn / 2]), -1, 1).astype(np.float32)
