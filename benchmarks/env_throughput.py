"""Steps per second of ScoutSLAM-v0 against Gymnasium's CarRacing-v3, measured in one run.

CarRacing-v3 (Box2D physics with a 96x96 image observation) is the peer: our goal is at least
5x its rate with the camera and the SLAM on, and 4x with the ``local_map`` observation added
(issue 13's goal for exploration agents): one view, the training recipe's two
(``agents.rl.TRAIN_CONFIG``), and two with frontier channels. Both step with seeded random actions. The machine is
shared, and its speed drifts by tens of percent within a minute, so the two are measured in
alternating rounds (``--rounds`` of ``--seconds / --rounds`` each) and on this process's CPU time
(time the scheduler hands to other tenants does not count against either): the script prints each
one's median rate, the median of the per-round ratios and their range. Usage:

    python benchmarks/env_throughput.py [--seconds 10] [--rounds 5] [--config slam=odometry ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import slam_gym  # noqa: F401
from slam_gym.config import OBSERVATION_KEYS


class Stepper:
    """An environment stepped with seeded random actions, resumable across rounds."""

    def __init__(self, env: gym.Env, seed: int = 0):
        self.env = env
        env.reset(seed=seed)
        env.action_space.seed(seed)
        self.actions = [env.action_space.sample() for _ in range(256)]
        self.n = 0
        self.run(20, None)  # warm-up: caches, first-call allocations

    def run(self, steps: int | None, seconds: float | None) -> float:
        """Steps per CPU second over ``steps`` steps or ``seconds`` CPU seconds."""
        done, start = 0, time.process_time()
        while (steps is not None and done < steps) or (seconds is not None and time.process_time() - start < seconds):
            _, _, term, trunc, _ = self.env.step(self.actions[self.n % len(self.actions)])
            self.n += 1
            done += 1
            if term or trunc:
                self.env.reset()
        return done / (time.process_time() - start)


def compare(peer: Stepper, ours: Stepper, seconds: float, rounds: int):
    """Alternating rounds; returns (peer rates, our rates, per-round ratios)."""
    per = seconds / rounds
    peer_rates, our_rates = [], []
    for _ in range(rounds):
        peer_rates.append(peer.run(None, per / 2))
        our_rates.append(ours.run(None, per / 2))
    return peer_rates, our_rates, [o / p for o, p in zip(our_rates, peer_rates)]


def parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"None": None, "True": True, "False": False}.get(text, text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per configuration, both envs together")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--config", nargs="*", default=[], help="extra ScoutSLAM-v0 keywords, key=value")
    args = parser.parse_args()
    if args.seconds <= 0 or args.rounds < 1:
        parser.error("--seconds must be > 0 and --rounds >= 1")
    extra = dict(item.split("=", 1) for item in args.config)
    extra = {k: parse_value(v) for k, v in extra.items()}
    configs = {  # name: (keywords, goal ratio)
        "default (slam=ekf)": ({}, 5.0),
        "default + local_map": ({"observation_keys": OBSERVATION_KEYS + ("local_map",)}, 4.0),
        "+ local_map, 2 views (recipe)": ({"observation_keys": OBSERVATION_KEYS + ("local_map",),
                                           "local_map_scales": 2}, 4.0),
        "+ local_map, 2 views, frontiers": ({"observation_keys": OBSERVATION_KEYS + ("local_map",),
                                             "local_map_scales": 2, "local_map_frontiers": True}, 4.0),
        "slam=appearance": ({"slam": "appearance"}, 5.0),
        "slam=odometry": ({"slam": "odometry"}, 5.0),
        "slam=None": ({"slam": None}, 5.0),
    }
    if extra:
        configs = {" ".join(f"{k}={v}" for k, v in extra.items()): (extra, 5.0)}
    peer = Stepper(gym.make("CarRacing-v3"))
    print(f"{'ScoutSLAM-v0 config':32s} {'CarRacing':>10s} {'ScoutSLAM':>10s}  ratio (median, range over rounds)")
    for name, (kwargs, goal) in configs.items():
        peer_rates, our_rates, ratios = compare(peer, Stepper(gym.make("ScoutSLAM-v0", **kwargs)),
                                                args.seconds, args.rounds)
        print(f"{name:32s} {statistics.median(peer_rates):10.1f} {statistics.median(our_rates):10.1f}  "
              f"{statistics.median(ratios):5.2f}x ({min(ratios):.2f}-{max(ratios):.2f}; goal >= {goal:g}x)")


if __name__ == "__main__":
    main()
