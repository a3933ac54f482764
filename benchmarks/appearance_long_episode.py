"""Per-step cost and memory of ``slam="appearance"`` against episode length.

One long episode of the corridor plan follower in the office (it revisits every lap), stepped with
the windowed re-solves (``AppearanceSLAMConfig.incremental_from``, the default) and, as the peer
in the same run, with the whole graph re-solved at every revisit, up to ``--peer-steps``. Printed
at each checkpoint: nodes, revisits, CPU ms per step over the last interval, its ratio to the
first interval's (1k steps, before the first lap closes: no revisit yet) and to the 1k-5k
interval's (revisits at every node from then on, so the place sensor's per-node work is the same
from there: what grows after it is the graph), the whole episode's mean CPU ms per step so far
and its ratio to the first interval's (what a 1k-step episode costs per step), the goal being at
most 2x at 100k steps, and the process's resident memory. Usage:

    python benchmarks/appearance_long_episode.py [--steps 100000] [--peer-steps 20000]
"""

from __future__ import annotations

import argparse
import resource
import time

import gymnasium as gym

import slam_gym  # noqa: F401
from agents.policies import PlanFollower
from agents.routes import CORRIDOR_LOOP

CHECKPOINTS = (1000, 5000, 20000, 50000, 100000, 200000)


def rss_mb() -> float:
    """This process's current resident set (MB), from /proc (Linux), else the peak."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run(label: str, steps: int, slam_config: dict) -> None:
    env = gym.make("ScoutSLAM-v0", slam="appearance", slam_config=slam_config, max_episode_steps=steps + 1)
    obs, info = env.reset(seed=0)
    policy = PlanFollower(CORRIDOR_LOOP, pose_source="truth")
    slam = env.unwrapped.slam
    marks = [c for c in CHECKPOINTS if c <= steps] or [steps]
    rates, done, start = [], 0, time.process_time()
    first = start
    print(f"{label}:")
    print(f"{'steps':>8s} {'nodes':>7s} {'revisits':>8s} {'ms/step':>8s} {'vs 1k':>7s} {'vs 5k':>7s} "
          f"{'episode':>8s} {'vs 1k':>7s} {'RSS MB':>8s}")
    for mark in marks:
        while done < mark:
            obs, _, _, _, info = env.step(policy.act(obs, info))
            done += 1
        now = time.process_time()
        per_step = 1e3 * (now - start) / (mark - (marks[marks.index(mark) - 1] if marks.index(mark) else 0))
        rates.append(per_step)
        vs_5k = f"{per_step / rates[1]:6.2f}x" if len(rates) > 1 else f"{'':>7s}"
        episode = 1e3 * (now - first) / mark  # the mean over every step so far
        print(f"{mark:8d} {slam.n_nodes:7d} {len(slam.revisits):8d} {per_step:8.2f} {per_step / rates[0]:6.2f}x "
              f"{vs_5k} {episode:8.2f} {episode / rates[0]:6.2f}x {rss_mb():8.0f}", flush=True)
        start = now
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--peer-steps", type=int, default=20_000)
    args = parser.parse_args()
    if args.steps < 1 or args.peer_steps < 0:
        parser.error("--steps must be >= 1 and --peer-steps >= 0")
    run("windowed re-solves (default)", args.steps, {})
    if args.peer_steps:
        run("whole graph at every revisit", args.peer_steps, {"incremental_from": None})


if __name__ == "__main__":
    main()
