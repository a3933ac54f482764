"""The ``slam-gym`` command line (also ``python -m agents``).

``slam-gym demo``: one frontier-explorer episode on the default configuration (feature EKF SLAM
in the office); prints a summary and writes the map picture (``map.png``), a ring-camera strip
(``ring.png``) and the summary (``summary.json``) into ``--out``. ``relocation``, ``memory`` and
``noise-sweep`` reproduce the papers' experiments (each writes CSV/JSON and PNG figures).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from agents.results_io import Progress, ResultsError, write_json, write_png
from agents.runner import TasksFailed


def demo(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import slam_gym  # noqa: F401
    from agents.policies import FrontierExplorer
    from slam_gym.config import OBSERVATION_KEYS

    kwargs = {"render_mode": "rgb_array", "observation_keys": OBSERVATION_KEYS + ("ranges",)}
    if args.slam is not None:
        kwargs["slam"] = None if args.slam == "none" else args.slam
    env = gym.make("ScoutSLAM-v0", max_episode_steps=args.steps, **kwargs)
    policy = FrontierExplorer(seed=args.seed)
    obs, info = env.reset(seed=args.seed)
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        raise ResultsError(f"{args.out}: cannot write results there ({exc.strerror or exc})") from None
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
    from agents import noise_sweep as sweep
    from agents.results_io import write_atomic, write_csv
    from agents.runner import run_tasks

    levels = _level_range(args.levels)
    start = time.perf_counter()
    tasks = [({"path": k, "seed": args.seed, "levels": levels}, sweep.run_path,
              {"index": k, "seed": args.seed, "levels": levels}) for k in range(args.paths)]
    rows = run_tasks(tasks, os.path.join(args.out, "noise_sweep.jsonl"), ("path", "seed", "levels"),
                     args.workers, "noise-sweep paths", backend=args.backend, address=args.address)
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


def evaluate(args: argparse.Namespace) -> int:
    """Policies x layouts x seeds x configurations (see ``agents.evaluation``)."""
    from agents import evaluation
    from agents.results_io import write_atomic, write_csv
    from agents.runner import run_tasks
    from slam_gym.config import make_configs

    try:
        # Each policy, layout, seed and configuration once: a repeat would run an episode twice.
        policies = list(dict.fromkeys(p.strip() for p in args.policy.split(",") if p.strip()))
        layouts = list(dict.fromkeys(evaluation.check_layout(v.strip()) for v in args.layout.split(",") if v.strip()))
        seeds = list(dict.fromkeys(evaluation.parse_seeds(args.seeds)))
        for flag, values in (("--policy", policies), ("--layout", layouts)):
            if not values:
                raise ValueError(f"{flag} names nothing; give at least one")
        configs = []
        for text in args.config or [""]:
            config = evaluation.parse_config(text)
            evaluation.check_config(config)
            make_configs(**config)
            if config not in configs:
                configs.append(config)
        for name in policies:
            if name not in evaluation.SCRIPTED and not name.startswith("ppo:"):
                raise ValueError(f"unknown policy {name!r}; choose from {', '.join(evaluation.SCRIPTED)} or ppo:PATH")
            if name.startswith("ppo:"):  # fails now, not in a worker
                agent = evaluation.make_policy(name, 0, args.trust_pickle)
                for config in configs:
                    evaluation.check_policy_config(name, agent, config)
    except ValueError as exc:
        raise SystemExit(f"slam-gym eval: {exc}") from None
    tasks = list(evaluation.episode_tasks(policies, layouts, seeds, configs, args.max_steps, args.trust_pickle))
    try:
        rows = run_tasks(tasks, os.path.join(args.out, "episodes.jsonl"),
                         ("policy", "layout", "seed", "config", "max_steps"), args.workers, "episodes",
                         backend=args.backend, address=args.address, required=evaluation.ROW_FIELDS, rows_per_task=1)
    except ResultsError as exc:
        raise SystemExit(f"slam-gym eval: {exc}") from None
    summary = evaluation.summarize(rows)
    write_csv(os.path.join(args.out, "summary.csv"), summary)
    table = evaluation.markdown_table(summary)
    write_atomic(os.path.join(args.out, "summary.md"), table)
    print(table, end="")
    print(f"wrote {args.out}/episodes.jsonl, summary.csv, summary.md")
    return 0


def train(args: argparse.Namespace) -> int:
    """The PPO exploration baseline (see ``agents.rl``)."""
    from agents import evaluation, rl

    try:
        config = evaluation.parse_config(args.config)
    except ValueError as exc:
        raise SystemExit(f"slam-gym train: {exc}") from None
    keys = tuple(k.strip() for k in args.keys.split(",") if k.strip())
    try:
        summary = rl.train(args.timesteps, args.seed, args.out, n_envs=args.envs, policy_type=args.policy_type,
                           keys=keys, config=config, max_episode_steps=args.max_steps, eval_every=args.eval_every,
                           checkpoint_every=args.checkpoint_every, resume=args.resume, actions=args.actions,
                           minutes=args.minutes, rollout_steps=args.rollout_steps,
                           goal={k: v for k, v in (("target", args.goal_target), ("candidates", args.goal_candidates))
                                 if v is not None} or None)
    except ValueError as exc:
        raise SystemExit(f"slam-gym train: {exc}") from None
    print(f"trained PPO for {summary['env_steps']} environment steps ({summary['steps_per_second']:.0f} steps/s this run); "
          f"saved {summary['model']}")
    print(f"evaluate it with: slam-gym eval --policy ppo:{summary['model']},frontier,random --seeds 0-4")
    return 0


PAPER_TABLE_1 = {"normal": ((-1.30, 20.73), (-0.58, 26.74)), "distinct": ((-0.12, 0.41), (0.09, 0.39))}


def relocation(args: argparse.Namespace) -> int:
    """The first paper's Table 1 (see ``agents.relocation_trials``)."""
    from agents import relocation_trials as trials
    from agents.results_io import write_atomic, write_csv
    from agents.runner import run_tasks

    modes = _choices(args.features, ("distinct", "normal"), "--features")
    tasks = [({"seed": s, "feature_distinctiveness": m, "memory_limit": args.memory_limit,
               "kidnaps_per_episode": args.kidnaps}, trials.run_episode,
              {"seed": s, "feature_distinctiveness": m, "memory_limit": args.memory_limit, "n_kidnaps": args.kidnaps})
             for m in modes for s in range(args.episodes)]
    rows = run_tasks(tasks, os.path.join(args.out, "relocation.jsonl"),
                     ("seed", "feature_distinctiveness", "memory_limit", "kidnaps_per_episode"), args.workers,
                     "relocation episodes", backend=args.backend, address=args.address)
    summary = trials.summarize(rows)
    write_csv(os.path.join(args.out, "relocation.csv"), rows)
    write_json(os.path.join(args.out, "table1.json"), {"ours": summary, "paper": PAPER_TABLE_1})
    lines = ["| features | x error (m) | y error (m) | success | kidnaps | paper x | paper y |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for key, row in summary.items():
        mode = key.split(",")[0]
        (px, psx), (py, psy) = PAPER_TABLE_1[mode]
        fmt = lambda m, sd: "n/a" if m is None else f"{m:+.3f} +- {sd:.3f}"  # noqa: E731
        lines.append(f"| {key} | {fmt(row['error_x_mean'], row['error_x_sd'])} | {fmt(row['error_y_mean'], row['error_y_sd'])}"
                     f" | {row['success_rate']:.0%} | {row['kidnaps']} | {px:+.2f} +- {psx:.2f} | {py:+.2f} +- {psy:.2f} |")
    write_atomic(os.path.join(args.out, "table1.md"), "\n".join(lines) + "\n")
    trials.plot_errors(rows, os.path.join(args.out, "table1_errors.png"))
    print("\n".join(lines))
    print(f"wrote {args.out}/relocation.csv, table1.json, table1.md, table1_errors.png")
    return 0


def memory(args: argparse.Namespace) -> int:
    """The first paper's Figs. 2-4 (see ``agents.memory_trials``)."""
    from agents import memory_trials as trials
    from agents import relocation_trials
    from agents.runner import run_tasks

    try:
        limits = [int(v) for v in args.limits.split(",")] if args.limits else list(trials.MEMORY_LIMITS)
    except ValueError:
        raise SystemExit(f"slam-gym memory: --limits {args.limits!r}: a comma list of positive integers") from None
    if any(k < 1 for k in limits):
        raise SystemExit(f"slam-gym memory: --limits {args.limits!r}: every limit must be at least 1 feature")
    if not 0.0 <= args.freshness_probability <= 1.0:
        raise SystemExit(f"slam-gym memory: --freshness-probability {args.freshness_probability}: must lie in [0, 1]")
    if not (0.0 < args.laps <= 100.0):
        raise SystemExit(f"slam-gym memory: --laps {args.laps}: must lie in (0, 100]")
    configs = list(dict.fromkeys(limits)) + [None]
    tasks = [({"seed": s, "memory_limit": k, "freshness_probability": args.freshness_probability, "laps": args.laps},
              trials.run_tour,
              {"seed": s, "memory_limit": k, "freshness_probability": args.freshness_probability, "laps": args.laps})
             for k in configs for s in range(args.episodes)]
    rows = run_tasks(tasks, os.path.join(args.out, "memory.jsonl"),
                     ("seed", "memory_limit", "freshness_probability", "laps"), args.workers, "memory tours",
                     backend=args.backend, address=args.address)
    summary = trials.summarize(rows)
    trials.plot_time(summary, os.path.join(args.out, "fig2_time_vs_memory.png"))
    # Fig. 3: the maps at three limits, drawn by the environment's renderer.
    frames = []
    for k in trials.MAP_LIMITS:
        row = trials.run_tour(0, k, args.freshness_probability, laps=args.laps, render=True)[0]
        frames.append(row.pop("frame"))
    write_png(os.path.join(args.out, "fig3_maps.png"), np.vstack(frames))
    # Fig. 4: relocation with a limit of 80 vs none.
    reloc = run_tasks(
        [({"seed": s, "feature_distinctiveness": "distinct", "memory_limit": k, "kidnaps_per_episode": args.kidnaps,
           "route": "tour", "tour_fraction": min(args.laps, 1.0)},
          relocation_trials.run_episode,
          {"seed": s, "memory_limit": k, "n_kidnaps": args.kidnaps, "route": "tour", "tour_fraction": min(args.laps, 1.0)})
         for k in (80, None) for s in range(args.episodes)],
        os.path.join(args.out, "fig4_relocation.jsonl"),
        ("seed", "feature_distinctiveness", "memory_limit", "kidnaps_per_episode", "route", "tour_fraction"), args.workers,
        "fig. 4 episodes", backend=args.backend, address=args.address)
    fig4 = relocation_trials.summarize(reloc)
    write_json(os.path.join(args.out, "memory_summary.json"), {"fig2_fig3": summary, "fig4": fig4})
    print("| memory limit | SLAM ms/step | final map error (m) | features | forgotten |")
    print("| --- | --- | --- | --- | --- |")
    for key, row in summary.items():
        print(f"| {key} | {row['slam_ms_mean']['mean']:.2f} | {row['final_map_error']['mean']:.3f} +- "
              f"{row['final_map_error']['sd']:.3f} | {row['n_features']['mean']:.0f} | {row['n_forgotten']['mean']:.0f} |")
    for key, row in fig4.items():
        if row["error_x_mean"] is None:
            print(f"fig. 4 {key}: no relocation fired in {row['kidnaps']} kidnaps")
            continue
        print(f"fig. 4 {key}: success {row['success_rate']:.0%} of {row['kidnaps']} ({row['missed']} missed, "
              f"{row['wrong']} wrong), x {row['error_x_mean']:+.3f} +- {row['error_x_sd']:.3f}, y {row['error_y_mean']:+.3f} +- "
              f"{row['error_y_sd']:.3f} (in the map's frame: SD {row['map_error_x_sd']:.3f}, {row['map_error_y_sd']:.3f})")
    print(f"wrote {args.out}/fig2_time_vs_memory.png, fig3_maps.png, memory_summary.json")
    return 0


def replay(args: argparse.Namespace) -> int:
    """Rerun the feature SLAM offline on a recorded trace (``slam_gym.slam_trace``)."""
    import json

    from slam_gym.slam import FeatureSLAMConfig
    from slam_gym.slam.config import overlay_settings
    from slam_gym.slam_trace import SLAMTrace, replay as run_replay

    if args.out and os.path.exists(args.out) and not os.path.isdir(args.out):
        raise SystemExit(f"slam-gym replay: --out {args.out} is a file, not a directory")
    try:
        trace = SLAMTrace.load(args.trace)
        settings = dict(trace.config or {})
        recorded = dict(settings)
        if args.slam_config:
            text, source = args.slam_config, "--slam-config"
            if os.path.isfile(text):
                source = f"--slam-config {text}"
                try:
                    with open(text, encoding="utf-8") as fh:
                        text = fh.read(1 << 20)
                except (OSError, UnicodeDecodeError) as exc:
                    raise ValueError(f"{source}: cannot be read as UTF-8 text ({exc})") from None
            try:
                given = json.loads(text)
            except (ValueError, RecursionError) as exc:
                raise ValueError(f"{source}: not valid JSON ({type(exc).__name__}: {str(exc)[:200]})") from None
            if not isinstance(given, dict):
                raise ValueError(f"{source} must be a JSON object of FeatureSLAMConfig fields")
            settings = overlay_settings(settings, given)
        if args.association:
            settings["association"] = args.association
        try:
            config = FeatureSLAMConfig.from_dict(settings)
        except ValueError as exc:
            try:
                FeatureSLAMConfig.from_dict(recorded)
            except ValueError:
                # the trace's own settings are bad (an override may also be): say whose
                raise ValueError(f"{args.trace}: its recorded SLAM settings: {exc}") from None
            raise
        try:
            result = run_replay(trace, config, seed=args.seed)
        except ValueError as exc:
            raise ValueError(f"{args.trace}: {exc}") from None
    except (ValueError, TypeError) as exc:
        raise SystemExit(f"slam-gym replay: {exc}") from None
    for key, value in result.summary.items():
        print(f"{key:>24}: {value:.4g}" if isinstance(value, float) else f"{key:>24}: {value}")
    if args.out:
        try:
            write_json(os.path.join(args.out, "replay.json"), {"trace": args.trace, "config": settings,
                                                              "summary": result.summary})
        except (OSError, ValueError) as exc:  # (ValueError: a replay.json that is a directory or a link)
            raise SystemExit(f"slam-gym replay: cannot write {args.out}/replay.json ({exc})") from None
        print(f"wrote {args.out}/replay.json")
    return 0


def _choices(text: str, allowed: tuple[str, ...], flag: str) -> list[str]:
    values = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in values if v not in allowed]
    if bad or not values:
        raise SystemExit(f"{flag} {text!r}: choose from {', '.join(allowed)}")
    return values


MAX_LEVELS = 1000  # noise levels of one sweep


def _level_range(text: str) -> list[int]:
    """'10-120' (steps of 10), '10-120:20', or '10,30,60'."""
    try:
        if "-" in text:
            span, _, step = text.partition(":")
            lo, hi = (int(v) for v in span.split("-"))
            stride = int(step) if step else 10
            if stride <= 0 or (hi - lo) // stride + 1 > MAX_LEVELS:
                raise SystemExit(f"--levels {text!r}: at most {MAX_LEVELS} levels, with a positive step")
            levels = list(range(lo, hi + 1, stride))
        else:
            levels = [int(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"--levels {text!r}: use LO-HI[:STEP] or a comma list of deg/s") from None
    if not levels or min(levels) <= 0 or len(levels) > MAX_LEVELS:
        raise SystemExit(f"--levels {text!r}: 1 to {MAX_LEVELS} noise levels, each a positive deg/s")
    return levels


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slam-gym", description="slam_gym: SLAM in the loop of a Gymnasium env")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="one frontier-explorer episode; prints a summary, writes a map PNG")
    p.add_argument("--steps", type=_positive_int, default=2000)
    p.add_argument("--seed", type=_non_negative_int, default=0)
    p.add_argument("--slam", choices=["ekf", "appearance", "odometry", "none"], default=None)
    p.add_argument("--out", default="out/demo")
    p.set_defaults(func=demo)
    p = sub.add_parser("noise-sweep", help="landmark error of batch ML, spring ML and IEKF vs encoder noise (Fig. 6)")
    p.add_argument("--paths", type=_positive_int, default=100, help="paths per noise level (paper: 100)")
    p.add_argument("--levels", default="10-120", help="noise levels in deg/s: LO-HI[:STEP] or a list")
    p.add_argument("--seed", type=_non_negative_int, default=0)
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1)
    p.add_argument("--out", default="out/noise_sweep")
    _backend_flags(p)
    p.set_defaults(func=noise_sweep)
    p = sub.add_parser("eval", help="evaluate policies x layouts x seeds x configs; resumable")
    p.add_argument("--policy", default="frontier", help="comma list of random, wall, frontier, plan, ppo:PATH")
    p.add_argument("--layout", default="office", help="comma list of office, random, or .layout files")
    p.add_argument("--seeds", default="0-4", help="e.g. 0-9, 3 or 0,2,5")
    p.add_argument("--max-steps", type=_positive_int, default=1000)
    p.add_argument("--config", action="append", default=[],
                   help="env keywords key=value[,key=value]; repeat for several configurations")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (ray backend; none starts a local one)")
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1)
    p.add_argument("--trust-pickle", action="store_true",
                   help="allow ppo:FILE.zip, a pickled SB3 model (loading a pickle can run any code inside it)")
    p.add_argument("--out", default="out/eval")
    p.set_defaults(func=evaluate)
    p = sub.add_parser("train", help="train the PPO exploration baseline (stable-baselines3; agents.rl)")
    p.add_argument("--timesteps", type=_positive_int, default=50_000, help="training steps in all (with --resume too)")
    p.add_argument("--seed", type=_non_negative_int, default=0)
    p.add_argument("--envs", type=_positive_int, default=2, help="vectorised environments (spawned subprocesses)")
    p.add_argument("--policy-type", choices=["multi", "mlp"], default="multi",
                   help="multi: CNN on local_map + MLP on the vectors; mlp: flat observation")
    p.add_argument("--max-steps", type=_positive_int, default=1000, help="episode length while training")
    p.add_argument("--config", default="", help="env keywords key=value[,key=value] over the recipe's "
                   "(agents.rl.TRAIN_CONFIG: layout=random, local_map_scales=2, reward_collision=0.3)")
    p.add_argument("--keys", default=",".join(("local_map", "odometry", "pose_uncertainty")),
                   help="observation keys the agent gets (comma list; flat keys with --policy-type mlp)")
    p.add_argument("--eval-every", type=_non_negative_int, default=50_000,
                   help="held-out evaluation every this many steps (0: never)")
    p.add_argument("--checkpoint-every", type=_non_negative_int, default=50_000,
                   help="checkpoint.pt every this many steps (0: only at the end)")
    p.add_argument("--resume", action="store_true", help="continue from --out/checkpoint.pt")
    p.add_argument("--minutes", type=float, default=None, help="wall-clock budget: stop (and save) after this long")
    p.add_argument("--rollout-steps", type=_positive_int, default=None,
                   help="PPO steps per environment between updates (the recipe's unless given)")
    p.add_argument("--actions", choices=["goal", "wheels"], default=None,
                   help="goal (default with --policy-type multi): pick a frontier cluster (or a point) on the map "
                        "every 25 steps, a planner drives there; wheels (default with mlp): wheel speeds every step")
    p.add_argument("--goal-target", choices=["point", "frontier"], default=None,
                   help="with point goals (--goal-candidates 0), drive to the reached cell (point) or frontier "
                        "cell (frontier) nearest the goal (the recipe's unless given)")
    p.add_argument("--goal-candidates", type=_non_negative_int, default=None,
                   help="with goal actions, K > 0: choose one of the K nearest frontier clusters instead of a point "
                        "(a Discrete(K) action; observation key frontier_candidates); 0: point goals (the recipe's "
                        "unless given)")
    p.add_argument("--out", default="out/train")
    p.set_defaults(func=train)
    p = sub.add_parser("relocation", help="relocation error after kidnapping, normal vs distinct features (Table 1)")
    p.add_argument("--episodes", type=_positive_int, default=20)
    p.add_argument("--kidnaps", type=_positive_int, default=5, help="kidnaps per episode")
    p.add_argument("--features", default="distinct,normal")
    p.add_argument("--memory-limit", type=_positive_int, default=None)
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1)
    p.add_argument("--out", default="out/relocation")
    _backend_flags(p)
    p.set_defaults(func=relocation)
    p = sub.add_parser("memory", help="time and map error vs memory limit, maps, relocation with a limit (Figs. 2-4)")
    p.add_argument("--episodes", type=_positive_int, default=3)
    p.add_argument("--limits", default=None, help="comma list (default 20,40,...,140)")
    p.add_argument("--freshness-probability", type=float, default=0.5)
    p.add_argument("--laps", type=float, default=1.0, help="how much of the office tour each episode drives")
    p.add_argument("--kidnaps", type=_positive_int, default=5)
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1)
    p.add_argument("--out", default="out/memory")
    _backend_flags(p)
    p.set_defaults(func=memory)
    p = sub.add_parser("replay", help="rerun the feature SLAM on a recorded trace (RecordSLAMTrace) and report")
    p.add_argument("trace", help="a .npz trace written by slam_gym.wrappers.RecordSLAMTrace")
    p.add_argument("--association", choices=["jcbb", "nn", "known"], default=None)
    p.add_argument("--slam-config", default="",
                   help='FeatureSLAMConfig fields as JSON (or a JSON file), e.g. \'{"memory": {"limit": 40}}\'')
    p.add_argument("--seed", type=_non_negative_int, default=None, help="the SLAM's random seed (default: the recorded one)")
    p.add_argument("--out", default="", help="write replay.json here")
    p.set_defaults(func=replay)
    return parser


def _backend_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local process pool (default) or Ray tasks")
    p.add_argument("--address", default=None, help="Ray cluster address (ray backend; none starts a local one)")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text}")
    return value


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ResultsError as exc:  # a results file that cannot be read or written: one line, no traceback
        raise SystemExit(f"slam-gym {args.command}: {exc}") from None
    except TasksFailed as exc:  # episodes that raised: counted, the first quoted, the rest saved
        raise SystemExit(f"slam-gym {args.command}: {exc}") from None


if __name__ == "__main__":
    raise SystemExit(main())
