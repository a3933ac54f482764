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
