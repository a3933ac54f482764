"""Run the experiments and benchmarks behind ``docs/results.md`` and write it from their outputs.

    python docs/make_results.py run [--only NAME ...]   # run the commands (each section records its time)
    python docs/make_results.py render                  # rewrite results.md from docs/results/

``run`` executes each section's commands (the repository's own ``slam-gym`` subcommands and
``benchmarks/`` scripts) in a scratch directory, keeps their small summary files and their printed
output in ``docs/results/<section>/`` with the command lines, the date, the wall time and the
machine, copies their figures into ``docs/``, then renders. ``render`` builds every table of
``results.md`` from those files alone, so ``tests/test_docs.py`` can check that the committed page
is exactly what its recorded outputs say.
"""

from __future__ import annotations

import argparse
import csv
import re
import datetime
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
RESULTS = DOCS / "results"
PAGE = DOCS / "results.md"

# name -> (title, commands, files kept from the scratch output, figures copied into docs/).
# Commands are argv lists run from a scratch directory; "{root}" is the repository.
SECTIONS = {
    "demo": ("The main job: one frontier-explorer episode",
             [["slam-gym", "demo", "--out", "out"]],
             ["out/summary.json"], {"out/map.png": "demo_map.png"}),
    "relocation": ("Table 1 (first paper): relocation after kidnapping",
                   [["slam-gym", "relocation", "--episodes", "20", "--kidnaps", "5", "--out", "out"]],
                   ["out/table1.json", "out/table1.md"], {"out/table1_errors.png": "table1_errors.png"}),
    "memory": ("Figs. 2-4 (first paper): memory limits",
               [["slam-gym", "memory", "--episodes", "10", "--out", "out"]],
               ["out/memory_summary.json"],
               {"out/fig2_time_vs_memory.png": "fig2_time_vs_memory.png", "out/fig3_maps.png": "fig3_maps.png"}),
    "noise_sweep": ("Fig. 6 and Table I (second paper): estimators vs encoder noise",
                    [["slam-gym", "noise-sweep", "--out", "out"]],
                    ["out/summary.json", "out/fig6_table.md"], {"out/fig6_noise_sweep.png": "fig6_noise_sweep.png"}),
    "policies": ("Policies and the PPO baseline",
                 [["slam-gym", "eval", "--policy", "ppo:{root}/agents/models/ppo_exploration.pt,frontier,wall,plan,random",
                   "--layout", "office,random", "--seeds", "100-109", "--max-steps", "1000", "--out", "out"]],
                 ["out/summary.md", "out/summary.csv", "{root}/agents/models/ppo_exploration.json"],
                 {"{root}/agents/models/ppo_exploration_curve.png": "ppo_learning_curve.png"}),
    "env_throughput": ("Environment throughput against CarRacing-v3",
                       [[sys.executable, "{root}/benchmarks/env_throughput.py", "--seconds", "20", "--rounds", "20"]],
                       [], {}),
    "ekf_step_cost": ("EKF, JCBB and relocation cost against map size",
                      [[sys.executable, "{root}/benchmarks/ekf_step_cost.py"]], [], {}),
    "cml_stress": ("The feature CML under other sensors, drivers and association (issue 12)",
                   [[sys.executable, "{root}/benchmarks/cml_stress.py", "--seeds", "3", "--steps", "2000",
                     "--variant", 'delayed={"candidates":{"new_sightings":2}}',
                     "--variant", 'thin_evidence={"kidnap":{"evidence_threshold":9}}',
                     "--variant", 'no_watch={"kidnap":{"watch_scans":null}}',
                     "--variant", 'no_split={"gates":{"split_heading_sd":null}}',
                     "--variant", 'no_misses={"kidnap":{"watch_misses":null}}',
                     "--variant", 'no_submap={"relocation":{"submap":false}}']], [], {}),
    "wall_pusher_consistency": ("Wall contact with ids known, over 30 seeds (issue 12, item 1)",
                                [[sys.executable, "{root}/benchmarks/wall_pusher_consistency.py", "--seeds", "0-29"],
                                 [sys.executable, "{root}/benchmarks/wall_pusher_consistency.py", "--seeds", "0-29",
                                  "--slam-config", '{"invariant_ekf":false}']], [], {}),
    "frequent_kidnaps": ("Frequent kidnaps to random places, with and without a memory cap",
                         [[sys.executable, "{root}/benchmarks/frequent_kidnaps.py", "--steps", "20000", "--rate", "0.002",
                           "--limits", "none,40"]], [], {}),
    "odometry_consistency": ("Consistency of dead reckoning",
                             [[sys.executable, "{root}/benchmarks/odometry_consistency.py"]], [], {}),
    "posegraph_vs_gtsam": ("Batch pose-graph optimisation against GTSAM",
                           [[sys.executable, "{root}/benchmarks/posegraph_vs_gtsam.py", "--repeats", "3"]], [], {}),
    "place_recognition_query": ("Place-recognition query time",
                                [[sys.executable, "{root}/benchmarks/place_recognition_query.py"]], [], {}),
    "appearance_long_episode": ("Appearance SLAM: per-step cost and memory against episode length",
                                [[sys.executable, "{root}/benchmarks/appearance_long_episode.py", "--steps", "100000",
                                  "--peer-steps", "20000"]], [], {}),
    "eval_throughput": ("Evaluation episodes per minute and PPO steps per second",
                        [[sys.executable, "{root}/benchmarks/eval_throughput.py", "--episodes", "6",
                          "--max-steps", "300", "--rollouts", "2"]], [], {}),
}

def machine() -> str:
    import numpy

    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"numpy {numpy.__version__}")


def run(names) -> None:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    for name in names:
        title, commands, keep, figures = SECTIONS[name]
        target = RESULTS / name
        with tempfile.TemporaryDirectory() as scratch:
            printed, start = [], time.perf_counter()
            argvs = [[part.replace("{root}", str(ROOT)) for part in argv] for argv in commands]
            for argv in argvs:
                print(f"[{name}] {' '.join(argv)}", flush=True)
                done = subprocess.run(argv, cwd=scratch, env=env, capture_output=True, text=True)
                if done.returncode:
                    raise SystemExit(f"{name}: {argv[0]} failed ({done.returncode}):\n{done.stderr[-2000:]}")
                printed.append(done.stdout)
            seconds = time.perf_counter() - start
            if target.exists():
                shutil.rmtree(target)
            target.mkdir(parents=True)
            for rel in keep:  # relative to the scratch folder, or {root}/... in the repository
                shutil.copy(Path(scratch) / rel.replace("{root}", str(ROOT)), target / Path(rel).name)
            for rel, dest in figures.items():
                shutil.copy(Path(scratch) / rel.replace("{root}", str(ROOT)), DOCS / dest)
            (target / "stdout.txt").write_text("".join(printed))
            shown = [" ".join(_shown(part) for part in argv) for argv in commands]
            meta = {"commands": shown, "date": datetime.date.today().isoformat(), "seconds": round(seconds),
                    "machine": machine()}
            (target / "run.json").write_text(json.dumps(meta, indent=2) + "\n")
    PAGE.write_text(render())


def _shown(part: str) -> str:
    """A command word as the page shows it (a repository path, not this machine's)."""
    if part == sys.executable:
        return "python"
    return shlex.quote(part.replace("{root}/", ""))


# ---------------------------------------------------------------------------------------- render
def render() -> str:
    out = ["# Results", "",
           "Every table and figure below was written by `python docs/make_results.py run`, which runs",
           "the command shown with each section and records its output in `docs/results/`; the page is",
           "rebuilt from those files alone (`python docs/make_results.py render`). Wall-clock figures",
           "come from a shared machine, where single timings move by tens of percent between runs.", ""]
    for name, (title, *_rest) in SECTIONS.items():
        folder = RESULTS / name
        if not (folder / "run.json").exists():
            continue
        meta = json.loads((folder / "run.json").read_text())
        out += [f"## {title}", ""]
        out += ["```"] + meta["commands"] + ["```", ""]
        out += [f"*{meta['date']}, {meta['machine']}; {_duration(meta['seconds'])}.*", ""]
        out += RENDERERS[name](folder) + [""]
    return "\n".join(out).rstrip("\n") + "\n"


def _duration(seconds: int) -> str:
    return f"{seconds} s" if seconds < 120 else f"{seconds // 60} min {seconds % 60} s"


def _stdout(folder: Path) -> list[str]:
    return ["```"] + (folder / "stdout.txt").read_text().rstrip("\n").splitlines() + ["```"]


def _markdown(folder: Path) -> list[str]:
    """A command that prints markdown itself (tables, lists)."""
    return (folder / "stdout.txt").read_text().rstrip("\n").splitlines()


def _demo(folder):
    s = json.loads((folder / "summary.json").read_text())
    return [f"After {s['steps']} steps: coverage {s['coverage']:.3f}, pose error {s['pose_error_m']:.3f} m, "
            f"map error {s['map_error_m']:.3f} m over {s['n_features']} features.", "",
            "![demo map](demo_map.png)"]


def _mean_sd(row, key, sign="+") -> str:
    """"mean +- SD" of ``key_mean`` / ``key_sd`` in a summary row; "n/a" when nothing relocated."""
    if row.get(f"{key}_mean") is None:
        return "n/a"
    return f"{row[f'{key}_mean']:{sign}.3f} +- {row[f'{key}_sd']:.3f}"


def _relocation(folder):
    table = json.loads((folder / "table1.json").read_text())
    lines = ["| features | x error (m) | y error (m) | x, y error in the map's frame (SD, m) | relocated | "
             "steps to relocate | kidnaps | paper x (m) | paper y (m) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, r in table["ours"].items():
        (px, psx), (py, psy) = table["paper"][key.split(",")[0]]
        in_map = "n/a" if r["map_error_x_sd"] is None else f"{r['map_error_x_sd']:.3f}, {r['map_error_y_sd']:.3f}"
        steps = "n/a" if r["mean_steps_to_relocate"] is None else f"{r['mean_steps_to_relocate']:.1f}"
        lines.append(f"| {key} | {_mean_sd(r, 'error_x')} | {_mean_sd(r, 'error_y')} | {in_map} | "
                     f"{r['success_rate']:.0%} ({r['wrong']} wrong, {r['missed']} missed) | {steps} | {r['kidnaps']} | "
                     f"{px:+.2f} +- {psx:.2f} | {py:+.2f} +- {psy:.2f} |")
    return lines + ["", "Errors are against the truth, as in the paper; a kidnap counts as relocated when the "
                    "estimate is within 0.5 m of the truth carried into the map's frame "
                    "(`agents/relocation_trials.py`).", "", "![relocation errors](table1_errors.png)"]


def _memory(folder):
    summary = json.loads((folder / "memory_summary.json").read_text())
    lines = ["| memory limit | SLAM ms/step | final map error (m) | features | forgotten |",
             "| --- | --- | --- | --- | --- |"]
    for key, r in summary["fig2_fig3"].items():
        lines.append(f"| {key} | {r['slam_ms_mean']['mean']:.2f} | {r['final_map_error']['mean']:.3f} +- "
                     f"{r['final_map_error']['sd']:.3f} | {r['n_features']['mean']:.0f} | {r['n_forgotten']['mean']:.0f} |")
    lines += ["", "Fig. 4, relocation after the whole tour (5 kidnaps per episode to random corridor points):", "",
              "| configuration | relocated | wrong | missed | kidnaps | x error (m) | y error (m) |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for key, r in summary["fig4"].items():
        lines.append(f"| {key} | {r['success_rate']:.0%} | {r['wrong']} | {r['missed']} | {r['kidnaps']} | "
                     f"{_mean_sd(r, 'error_x')} | {_mean_sd(r, 'error_y')} |")
    return lines + ["", "![time and map error vs memory limit](fig2_time_vs_memory.png)", "",
                    "Fig. 3, the maps at limits 80, 100 and 140 (top to bottom): [fig3_maps.png](fig3_maps.png)."]


def _noise_sweep(folder):
    summary = json.loads((folder / "summary.json").read_text())
    lines = (folder / "fig6_table.md").read_text().rstrip("\n").splitlines()
    lines += ["", "Landmark placement error (m, RMS over the revisited places), mean +- SD over the paths.", "",
              "| estimator | complexity | data | mean time per solve |", "| --- | --- | --- | --- |"]
    for method, r in summary["table_I"].items():
        lines.append(f"| {method} | {r['complexity']} | {r['data']} | {1e3 * r['mean_seconds_per_solve']:.1f} ms |")
    return lines + ["", "![landmark error vs noise](fig6_noise_sweep.png)"]


def _policies(folder):
    train = json.loads((folder / "ppo_exploration.json").read_text())
    with open(folder / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    coverage = {(r["policy"].split(":")[0], r["layout"]): float(r["coverage"]) for r in rows}
    ratios = [f"{layout}: {coverage[('ppo', layout)] / coverage[('random', layout)]:.2f}x the random walk, "
              f"{coverage[('ppo', layout)] / coverage[('frontier', layout)]:.2f}x the frontier explorer"
              for layout in ("office", "random") if ("ppo", layout) in coverage]
    config = ",".join(f"{k}={v}" for k, v in train["env_kwargs"].items()
                      if k not in ("observation_keys", "flatten_observation"))
    table = re.sub(r"ppo:\S*?/agents/models/", "ppo:agents/models/", (folder / "summary.md").read_text())
    minutes = f" --minutes {train['minutes']:g}" if "minutes" in train else ""
    every = f" --eval-every {train['eval_every']}" if "eval_every" in train else ""
    target = train.get("goal", {}).get("target", "point")
    every += f" --goal-target {target}" if target != "point" else ""
    every += f" --goal-candidates {train['goal']['candidates']}" if train.get("goal", {}).get("candidates") else ""
    stopped = f" ({train['stopped']})" if "stopped" in train else ""
    selected = (f", saved {train['selected_after_seconds'] / 60:.0f} min into the run"
                if "selected_after_seconds" in train else "")
    seeds = train.get("validation_seeds")
    seeds = ("; " + ", ".join(f"{layout} {min(s)}-{max(s)}" for layout, s in seeds.items())
             if isinstance(seeds, dict) else "")
    return [f"The shipped PPO baseline (`agents/models/ppo_exploration.pt`) was trained by `slam-gym train "
            f"--timesteps {train['timesteps']}{minutes} --envs {train['n_envs']} --seed {train['seed']}{every} --config {config} "
            f"--keys {','.join(train.get('policy_keys', train['env_kwargs']['observation_keys']))} "
            f"--actions {train.get('actions', 'wheels')}` for {train['train_seconds'] / 60:.0f} min{stopped}, "
            f"{train['env_steps']} environment steps ({train['steps_per_second']:.0f} steps/s) on random buildings, and is the policy at environment step "
            f"{train['selected_at']}{selected}, the best on the validation seeds (`best_model.pt`{seeds}). It is evaluated beside the "
            "scripted policies on seeds no training episode used, and in the office, a building it never saw:", ""] + \
        table.rstrip("\n").splitlines() + \
        ["", "PPO coverage: " + "; ".join(ratios) + ".", "",
         "![PPO learning curve](ppo_learning_curve.png)"]


RENDERERS = {"demo": _demo, "relocation": _relocation, "memory": _memory, "noise_sweep": _noise_sweep,
             "policies": _policies, "env_throughput": _stdout, "ekf_step_cost": _stdout, "cml_stress": _markdown,
             "odometry_consistency": _stdout, "posegraph_vs_gtsam": _stdout, "place_recognition_query": _stdout,
             "appearance_long_episode": _stdout, "eval_throughput": _stdout, "frequent_kidnaps": _stdout,
             "wall_pusher_consistency": _markdown}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["run", "render"])
    ap.add_argument("--only", nargs="+", choices=list(SECTIONS), default=list(SECTIONS))
    args = ap.parse_args()
    if args.action == "run":
        run(args.only)
    else:
        PAGE.write_text(render())


if __name__ == "__main__":
    main()
