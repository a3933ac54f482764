"""What the feature SLAM does under frequent kidnaps to random places, with and without a memory cap.

The random walk drives the office for ``--steps`` steps while ``KidnapWrapper(rate=...)`` puts the
robot down at random free poses (about every 1 / rate steps). Printed per memory limit: kidnaps,
relocations (the SLAM's own), the share of steps it reports itself lost (``info["slam_lost"]``),
the median pose error 100 steps after a kidnap and the share of kidnaps it has recovered from by
then (error under 0.5 m), and the ratio of relocations to the unlimited map's (the peer, run in the
same process). A kidnap the SLAM does not relocate from before the next one leaves features
mapped in a wrong frame, and a small memory forgets the places it could relocate against, so
this is a regime where the estimate is mostly wrong: what a user should expect of CML without
multiple map hypotheses, not a numerical failure. Usage:

    python benchmarks/frequent_kidnaps.py [--steps 20000] [--rate 0.002] [--limits none,40]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import slam_gym  # noqa: F401
from agents.policies import RandomWalk
from slam_gym.wrappers import KidnapWrapper

AFTER = 100  # steps after a kidnap at which the error is read


def run(memory_limit: int | None, steps: int, rate: float, seed: int) -> dict:
    env = KidnapWrapper(gym.make("ScoutSLAM-v0", memory_limit=memory_limit, max_episode_steps=steps + 1), rate=rate)
    obs, info = env.reset(seed=seed)
    policy = RandomWalk(seed=seed)
    errors, kidnaps, lost, relocations = [], [], 0, 0
    for k in range(steps):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        errors.append(info["pose_error"])
        lost += info["slam_lost"]
        relocations += info["relocalized"]
        if info["kidnapped"]:
            kidnaps.append(k)
    env.close()
    after = np.array([errors[k + AFTER] for k in kidnaps if k + AFTER < steps])
    return {"kidnaps": len(kidnaps), "relocations": relocations, "lost": lost / steps,
            "median_error_after": float(np.median(after)) if len(after) else float("nan"),
            "recovered": float(np.mean(after < 0.5)) if len(after) else float("nan")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--rate", type=float, default=0.002)
    parser.add_argument("--limits", default="none,40", help="memory limits, 'none' for unlimited (the peer, first)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.steps < AFTER + 1 or not 0.0 < args.rate <= 1.0:
        parser.error(f"--steps must exceed {AFTER} and --rate lie in (0, 1]")
    limits = [None if v.strip() == "none" else int(v) for v in args.limits.split(",")]
    print(f"random walk, office, {args.steps} steps, kidnap rate {args.rate}, seed {args.seed}")
    print(f"{'memory limit':>12s} {'kidnaps':>8s} {'relocations':>12s} {'lost':>6s} "
          f"{'error +100 (m)':>15s} {'recovered':>10s} {'relocations vs first':>21s}")
    first = None
    for limit in limits:
        r = run(limit, args.steps, args.rate, args.seed)
        first = r["relocations"] if first is None else first
        print(f"{str(limit):>12s} {r['kidnaps']:8d} {r['relocations']:12d} {r['lost']:6.0%} "
              f"{r['median_error_after']:15.2f} {r['recovered']:10.0%} {r['relocations'] / max(first, 1):20.2f}x", flush=True)


if __name__ == "__main__":
    main()
