"""KidnapWrapper: teleport the robot to a random free pose, unannounced to the SLAM.

The kidnapped-robot (relocation) problem of the first paper (sec. III): "the robot is abruptly
moved to a new place in the map" and must relocate itself on its original map. The wrapper calls
``env.unwrapped.teleport`` before the step it kidnaps at; that step's ``info["kidnapped"]`` is True
(ground truth, which the SLAM never reads).
"""

from __future__ import annotations

import math

import gymnasium as gym

from slam_gym import validation as check


class KidnapWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Kidnap at the given step numbers and/or with a per-step probability.

    Args:
        env: a ScoutSLAM-v0 environment (possibly wrapped).
        at_steps: step indices (0 = the first step after reset) at which to kidnap.
        rate: per-step kidnap probability, or None.
        min_distance: the new pose is at least this far (m) from the old one.

    Poses are drawn from the environment's own ``np_random``, so ``reset(seed=...)`` fixes them.
    Steps are counted by the environment itself (``episode_steps``), so a reset through
    ``env.unwrapped`` restarts the schedule too.

    What to expect: the feature SLAM relocates reliably after a kidnap onto its mapped route
    (Table 1 of ``docs/results.md``). Frequent kidnaps to random places (``rate=0.002`` with the
    random walk) are another regime: a kidnap not relocated before the next leaves features
    mapped in a wrong frame, so most of the episode is spent lost, and more so with a small
    ``memory_limit``; ``python benchmarks/frequent_kidnaps.py`` measures it (the "Frequent
    kidnaps" section of ``docs/results.md``).
    """

    def __init__(self, env: gym.Env, at_steps=(), rate: float | None = None, min_distance: float = 1.0):
        if isinstance(at_steps, (str, bytes)) or not hasattr(at_steps, "__iter__"):
            raise ValueError(f"at_steps={at_steps!r} must be a sequence of step numbers")
        steps = tuple(check.integer(f"at_steps[{k}]", s, 0) for k, s in enumerate(at_steps))
        if rate is not None:
            rate = check.number("rate", rate, 0.0, 1.0)
        min_distance = check.number("min_distance", min_distance, 0.0, 1e3, high_open=True)
        gym.utils.RecordConstructorArgs.__init__(self, at_steps=steps, rate=rate, min_distance=min_distance)
        gym.Wrapper.__init__(self, env)
        if not hasattr(env.unwrapped, "teleport"):
            raise ValueError("KidnapWrapper needs an environment with teleport() (ScoutSLAM-v0)")
        self.at_steps = frozenset(steps)
        self.rate = None if rate is None else float(rate)
        self.min_distance = float(min_distance)

    def step(self, action):
        base = self.env.unwrapped
        rng = base.np_random
        due = base.episode_steps in self.at_steps or (self.rate is not None and rng.random() < self.rate)
        if due:
            here = base.true_pose
            for _ in range(1000):
                pose = base.sample_free_pose(rng)
                if math.hypot(pose[0] - here[0], pose[1] - here[1]) >= self.min_distance:
                    break
            else:
                raise ValueError(
                    f"KidnapWrapper: no free pose at least min_distance={self.min_distance} m from "
                    f"{tuple(round(v, 2) for v in here[:2])} in 1000 draws; lower min_distance"
                )
            base.teleport(*pose)
        return self.env.step(action)
