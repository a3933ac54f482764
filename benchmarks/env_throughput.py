"""Steps per second of ScoutSLAM-v0 against Gymnasium's CarRacing-v3, measured in one run.

CarRacing-v3 (Box2D physics with a 96x96 image observation) is the peer: our goal is at least
5x its rate with the camera and the SLAM on. Both run the same number of seconds with seeded
random actions; the script prints each rate and the ratio. Usage:

    python benchmarks/env_throughput.py [--seconds 5] [--config slam=odometry ...]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import slam_gym  # noqa: F401


def steps_per_second(env: gym.Env, seconds: float, seed: int = 0) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(256)]
    for a in actions[:20]:  # warm-up: caches, first-call allocations
        env.step(a)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, term, trunc, _ = env.step(actions[n % len(actions)])
        n += 1
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - start)


def parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"None": None, "True": True, "False": False}.get(text, text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--config", nargs="*", default=[], help="extra ScoutSLAM-v0 keywords, key=value")
    args = parser.parse_args()
    extra = dict(item.split("=", 1) for item in args.config)
    extra = {k: parse_value(v) for k, v in extra.items()}
    configs = {
        "default (slam=ekf)": {},
        "slam=appearance": {"slam": "appearance"},
        "slam=odometry": {"slam": "odometry"},
        "slam=None": {"slam": None},
    }
    if extra:
        configs = {" ".join(f"{k}={v}" for k, v in extra.items()): extra}
    car = steps_per_second(gym.make("CarRacing-v3"), args.seconds)
    print(f"{'CarRacing-v3':40s} {car:9.1f} steps/s")
    for name, kwargs in configs.items():
        rate = steps_per_second(gym.make("ScoutSLAM-v0", **kwargs), args.seconds)
        print(f"{'ScoutSLAM-v0 ' + name:40s} {rate:9.1f} steps/s   ratio {rate / car:5.2f}x (goal >= 5x)")


if __name__ == "__main__":
    main()
