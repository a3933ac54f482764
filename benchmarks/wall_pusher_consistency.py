"""Issue 12, item 1 as a Monte Carlo: the feature CML with known ids under a driver that never
backs off a wall, over many seeds, against the item's per-seed target.

Each episode: ``agents.policies.WallPusher`` for ``--steps`` steps in ``ScoutSLAM-v0`` with
``association="known"``, ``feature_distinctiveness="normal"``, the given ``--fov`` and encoder
``--noise``. An episode meets the target when its median pose NEES lies inside the 3-dof 95% band
[0.22, 9.35], at most 10% of its steps are above 9.35 and its pose error stays under 0.5 m. Per
layout it prints how many episodes miss and why, the mean NEES over the episodes at a few steps
(the 95% band of a mean over N episodes is chi-square(3 N) / N, printed below), and the median
final map error. ``--slam-config`` lays ``FeatureSLAMConfig`` settings over the defaults, e.g.
``--slam-config '{"invariant_ekf": false}'``, to compare a variant on the same episodes.

    python benchmarks/wall_pusher_consistency.py [--fov 68] [--noise 120] [--layouts office,random]
        [--seeds 0-29] [--steps 2000] [--workers 2] [--slam-config JSON]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from multiprocessing import get_context

import numpy as np

BAND = (0.22, 9.35)  # the two-sided 95% interval of chi-square(3)
CHECKPOINTS = (100, 400, 1000, 2000)


def episode(job: tuple) -> dict:
    """One wall-pusher episode: its per-step NEES, worst pose error and final map error."""
    fov, noise, layout, seed, steps, slam_config = job
    import gymnasium as gym

    import slam_gym  # noqa: F401  (registers ScoutSLAM-v0)
    from agents.policies import WallPusher

    env = gym.make("ScoutSLAM-v0", fov_deg=fov, encoder_noise_deg_s=noise, layout=layout, association="known",
                   feature_distinctiveness="normal", observation_keys=("pose_estimate",), max_episode_steps=steps,
                   slam_config=slam_config)
    policy = WallPusher(seed=seed)
    obs, info = env.reset(seed=seed)
    nees, worst = [], 0.0
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        nees.append(float(info["nees"]))
        worst = max(worst, float(info["pose_error"]))
        if terminated or truncated:
            break
    env.close()
    return {"layout": layout, "seed": seed, "nees": nees, "worst": worst, "map_error": float(info["map_error"])}


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fov", type=float, default=68.0)
    parser.add_argument("--noise", type=float, default=120.0)
    parser.add_argument("--layouts", default="office,random")
    parser.add_argument("--seeds", default="0-29", help="a range, e.g. 0-29")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--slam-config", default="{}", help="FeatureSLAMConfig settings (JSON) over the defaults")
    args = parser.parse_args(argv)
    slam_config = json.loads(args.slam_config)
    jobs = [(args.fov, args.noise, layout, seed, args.steps, slam_config)
            for layout in args.layouts.split(",") for seed in _seeds(args.seeds)]
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    start = time.perf_counter()
    with get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(episode, jobs)
    print(f"wall_pusher_consistency: fov {args.fov:g}, noise {args.noise:g} deg/s, slam_config {json.dumps(slam_config)}, "
          f"{len(jobs)} episodes of {args.steps} steps, {time.perf_counter() - start:.0f} s")
    print()
    checkpoints = [t for t in CHECKPOINTS if t <= args.steps]
    print("| layout | episodes | miss the target | median NEES out of band | >10% of steps above 9.35 "
          "| pose error >= 0.5 m | median map error (m) | mean NEES at steps " + ", ".join(map(str, checkpoints)) + " |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for layout in args.layouts.split(","):
        rows = [r for r in results if r["layout"] == layout]
        medians = np.array([np.median(r["nees"]) for r in rows])
        above = np.array([np.mean(np.array(r["nees"]) > BAND[1]) for r in rows])
        worst = np.array([r["worst"] for r in rows])
        out_band = (medians < BAND[0]) | (medians > BAND[1])
        miss = out_band | (above > 0.10) | (worst >= 0.5)
        # An episode that ended early (it cannot, short of --steps) counts only where it ran.
        means = [np.mean([r["nees"][t - 1] for r in rows if len(r["nees"]) >= t] or [np.nan]) for t in checkpoints]
        missed = ", ".join(str(r["seed"]) for r, m in zip(rows, miss) if m) or "none"
        print(f"| {layout} | {len(rows)} | {int(miss.sum())} (seeds {missed}) | {int(out_band.sum())} | {int((above > 0.10).sum())} "
              f"| {int((worst >= 0.5).sum())} | {np.median([r['map_error'] for r in rows]):.3f} | "
              + ", ".join(f"{m:.1f}" for m in means) + " |")
    from scipy.stats import chi2

    n = len(jobs) // len(args.layouts.split(","))
    print()
    print(f"95% band of a mean NEES over {n} episodes: [{chi2.ppf(0.025, 3 * n) / n:.2f}, {chi2.ppf(0.975, 3 * n) / n:.2f}]")
    print()


if __name__ == "__main__":
    main()
