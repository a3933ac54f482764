"""The ``slam-gym`` command line (also ``python -m slam_gym``).

``slam-gym demo``: one scripted exploration episode on the default configuration; prints a
summary and writes the map picture (``map.png``), a ring-camera strip (``ring.png``) and the
summary (``summary.json``) into ``--out``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from slam_gym.results_io import Progress, write_json, write_png


def demo(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import slam_gym  # noqa: F401
    from agents.policies import RandomWalk
    from slam_gym.envs.estimators import AVAILABLE_MODES

    kwargs = {"render_mode": "rgb_array"}
    if args.slam is not None:
        kwargs["slam"] = None if args.slam == "none" else args.slam
    elif "ekf" not in AVAILABLE_MODES:
        kwargs["slam"] = "odometry"  # the default SLAM lands with the feature-CML issue
    env = gym.make("ScoutSLAM-v0", max_episode_steps=args.steps, **kwargs)
    policy = RandomWalk(seed=args.seed)
    obs, info = env.reset(seed=args.seed)
    os.makedirs(args.out, exist_ok=True)
    strip, start = [], time.perf_counter()
    progress = Progress(args.steps, "demo")
    for step in range(1, args.steps + 1):
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        if step % max(args.steps // 6, 1) == 0:
            strip.append(obs["image"])
        progress.update()
        if terminated or truncated:
            break
    elapsed = time.perf_counter() - start
    summary = {
        "slam": env.unwrapped.configs.slam.slam,
        "layout": env.unwrapped.configs.world.layout,
        "seed": args.seed,
        "steps": step,
        "steps_per_second": step / elapsed,
        "coverage": info["coverage"],
        "pose_error_m": info["pose_error"],
        "heading_error_rad": info["heading_error"],
        "map_error_m": info["map_error"],
        "n_features": info["n_features"],
    }
    write_png(os.path.join(args.out, "map.png"), env.render())
    write_png(os.path.join(args.out, "ring.png"), np.vstack(strip) if strip else obs["image"])
    write_json(os.path.join(args.out, "summary.json"), summary)
    env.close()
    for key, value in summary.items():
        print(f"{key:>20}: {value:.4g}" if isinstance(value, float) else f"{key:>20}: {value}")
    print(f"wrote {args.out}/map.png, ring.png, summary.json")
    return 0


def noise_sweep(args: argparse.Namespace) -> int:
    """The second paper's Fig. 6 and Table I (see ``agents.noise_sweep``)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from agents import noise_sweep as sweep
    from slam_gym.results_io import append_jsonl, read_jsonl, write_atomic, write_csv

    levels = _level_range(args.levels)
    os.makedirs(args.out, exist_ok=True)
    stream = os.path.join(args.out, "noise_sweep.jsonl")
    rows = [r for r in read_jsonl(stream) if r.get("seed") == args.seed]
    done = {r["path"] for r in rows}
    todo = [k for k in range(args.paths) if k not in done]
    if done:
        print(f"resuming: {len(done)} paths already in {stream}, {len(todo)} to go")
    progress = Progress(len(todo), "noise-sweep paths")
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [pool.submit(sweep.run_path, k, args.seed, levels) for k in todo]
        for future in as_completed(futures):
            for row in future.result():
                row["seed"] = args.seed
                append_jsonl(stream, row)
                rows.append(row)
            progress.update()
    rows = [r for r in rows if r["path"] < args.paths and r["noise_deg_s"] in levels]
    summary = sweep.summarize(rows)
    write_csv(os.path.join(args.out, "noise_sweep.csv"), rows)
    table = {
        method: {"complexity": c, "data": d, "mean_seconds_per_solve": float(
            sum(v["seconds"] for v in summary[method].values()) / max(len(summary[method]), 1))}
        for method, (c, d) in sweep.COMPLEXITY.items() if method in summary
    }
    write_json(os.path.join(args.out, "summary.json"), {
        "paths": args.paths, "levels": levels, "seed": args.seed, "landmark_error": summary,
        "table_I": table, "seconds": time.perf_counter() - start})
    sweep.plot(summary, os.path.join(args.out, "fig6_noise_sweep.png"))
    lines = ["| noise (deg/s) | " + " | ".join(m for m in ("odometry", "batch", "spring", "iekf") if m in summary) + " |"]
    lines.append("|" + " --- |" * (len(lines[0].split("|")) - 2))
    for level in levels:
        cells = [f"{summary[m][str(float(level))]['mean']:.3f} +- {summary[m][str(float(level))]['sd']:.3f}"
                 for m in ("odometry", "batch", "spring", "iekf") if m in summary and str(float(level)) in summary[m]]
        lines.append(f"| {level} | " + " | ".join(cells) + " |")
    write_atomic(os.path.join(args.out, "fig6_table.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    for method, row in table.items():
        print(f"{method:>7}: {row['complexity']}; {row['mean_seconds_per_solve'] * 1e3:.1f} ms per solve")
    print(f"wrote {args.out}/noise_sweep.csv, summary.json, fig6_noise_sweep.png, fig6_table.md")
    return 0


def _level_range(text: str) -> list[int]:
    """'10-120' (steps of 10), '10-120:20', or '10,30,60'."""
    try:
        if "-" in text:
            span, _, step = text.partition(":")
            lo, hi = (int(v) for v in span.split("-"))
            levels = list(range(lo, hi + 1, int(step) if step else 10))
        else:
            levels = [int(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"--levels {text!r}: use LO-HI[:STEP] or a comma list of deg/s") from None
    if not levels or min(levels) <= 0:
        raise SystemExit(f"--levels {text!r}: noise levels must be positive deg/s")
    return levels


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slam-gym", description="slam_gym: SLAM in the loop of a Gymnasium env")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="one scripted exploration episode; prints a summary, writes a map PNG")
    p.add_argument("--steps", type=_positive_int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--slam", choices=["ekf", "appearance", "odometry", "none"], default=None)
    p.add_argument("--out", default="out/demo")
    p.set_defaults(func=demo)
    p = sub.add_parser("noise-sweep", help="landmark error of batch ML, spring ML and IEKF vs encoder noise (Fig. 6)")
    p.add_argument("--paths", type=_positive_int, default=100, help="paths per noise level (paper: 100)")
    p.add_argument("--levels", default="10-120", help="noise levels in deg/s: LO-HI[:STEP] or a list")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1)
    p.add_argument("--out", default="out/noise_sweep")
    p.set_defaults(func=noise_sweep)
    return parser


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
