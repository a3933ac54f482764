"""Evaluation throughput (episodes per minute with 1 and 2 workers) and PPO training steps/s.

The peer of each figure is the same work measured in the same run: 2 workers against 1, and PPO
(the ``slam-gym train`` recipe: CNN on ``local_map``, random buildings, feature SLAM; with goal
actions, the default, and with wheel actions) on 2 and 4 vectorised environments against 1. Each
training run lasts ``--rollouts`` PPO rollouts and updates per environment (a rollout is
``n_steps`` PPO steps per environment, up to 25 environment steps each with goal actions), and the rate
is environment steps per second over the whole run. Usage:

    python benchmarks/eval_throughput.py [--episodes 8] [--max-steps 300] [--rollouts 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from agents.evaluation import episode_tasks
from agents.runner import run_tasks


def episodes_per_minute(workers: int, episodes: int, max_steps: int) -> float:
    tasks = list(episode_tasks(["frontier"], ["office"], list(range(episodes)), [{}], max_steps))
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        run_tasks(tasks, f"{out}/episodes.jsonl", ("policy", "layout", "seed", "config", "max_steps"), workers)
        return episodes / (time.perf_counter() - start) * 60.0


def ppo_steps_per_second(n_envs: int, actions: str, rollouts: int) -> float:
    from agents.rl import GOAL_PPO_SETTINGS, GOAL_SETTINGS, PPO_SETTINGS, train

    if actions == "goal":
        steps = rollouts * GOAL_PPO_SETTINGS["n_steps"] * GOAL_SETTINGS["decision_steps"] * n_envs
    else:
        steps = rollouts * PPO_SETTINGS["n_steps"] * n_envs
    with tempfile.TemporaryDirectory() as out:
        return train(steps, 0, out, n_envs=n_envs, eval_every=0, checkpoint_every=0, actions=actions)["steps_per_second"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--rollouts", type=int, default=2)
    args = parser.parse_args()
    one = episodes_per_minute(1, args.episodes, args.max_steps)
    two = episodes_per_minute(2, args.episodes, args.max_steps)
    print(f"eval, frontier explorer, default config, {args.max_steps}-step episodes:")
    print(f"  1 worker  {one:7.1f} episodes/min")
    print(f"  2 workers {two:7.1f} episodes/min   ratio {two / one:.2f}x")
    for actions in ("goal", "wheels"):
        print(f"PPO training (slam-gym train --actions {actions}: CNN on local_map, random buildings, feature SLAM; "
              f"environment steps/s over {args.rollouts} rollouts and updates):")
        one = ppo_steps_per_second(1, actions, args.rollouts)
        print(f"  1 env  {one:7.1f} steps/s")
        for n in (2, 4):
            rate = ppo_steps_per_second(n, actions, args.rollouts)
            print(f"  {n} envs {rate:7.1f} steps/s   ratio {rate / one:.2f}x")


if __name__ == "__main__":
    main()
