"""Regenerate the example notebooks (outputs empty): ``python notebooks/make_notebooks.py``.

Each notebook runs one experiment top to bottom with small settings (well under a minute);
``tests/test_notebooks.py`` executes them all.
"""

from __future__ import annotations

import copy
import os

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = os.path.dirname(os.path.abspath(__file__))

SETUP = """\
%matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
"""


def md(text: str):
    return new_markdown_cell(text.strip("\n"))


def code(text: str):
    return new_code_cell(text.strip("\n"))


NOTEBOOKS: dict[str, list] = {}

NOTEBOOKS["quickstart.ipynb"] = [
    md("""
# Quickstart: `ScoutSLAM-v0`

One short episode of the frontier explorer (`agents.policies.FrontierExplorer`) in the default
configuration (feature EKF SLAM in the office layout): the top-down render, the ring-camera image
and the `info` metrics (`pose_error`, `map_error`, `coverage`) over time.

Full-size version (2000 steps, writes `out/demo/map.png`, `ring.png`, `summary.json`):

```
slam-gym demo
```
"""),
    code(SETUP),
    code("""
import gymnasium as gym

import slam_gym  # noqa: F401  (registers ScoutSLAM-v0)
from agents.policies import FrontierExplorer
from slam_gym.config import OBSERVATION_KEYS

STEPS = 300  # small; `slam-gym demo` runs 2000
keys = OBSERVATION_KEYS + ("ranges",)  # the frontier explorer needs the range scan
env = gym.make("ScoutSLAM-v0", render_mode="rgb_array", observation_keys=keys, max_episode_steps=STEPS)
policy = FrontierExplorer(seed=0)
obs, info = env.reset(seed=0)
print("observation keys:", list(obs))
print("action space:", env.action_space)
"""),
    code("""
history = {"pose_error": [], "map_error": [], "coverage": []}
for step in range(STEPS):
    obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
    for key in history:
        history[key].append(info[key])
    if terminated or truncated:
        break
print(f"{step + 1} steps: coverage {info['coverage']:.1%}, pose error {info['pose_error']:.3f} m, "
      f"map error {info['map_error']:.3f} m, {info['n_features']} features")
"""),
    md("The top-down render: walls, features, true (green) and estimated (red) paths, ring strip below."),
    code("""
frame = env.render()
fig, ax = plt.subplots(figsize=(8, 6))
ax.imshow(frame)
ax.set_axis_off()
ax.set_title(f"env.render() after {step + 1} steps")
plt.show()
"""),
    md("The ring camera: column c looks at heading + 2 pi c / W."),
    code("""
fig, ax = plt.subplots(figsize=(10, 2))
ax.imshow(obs["image"], aspect="auto")
ax.set_xlabel("column (bearing)")
ax.set_yticks([])
ax.set_title("obs['image'] (ring camera)")
plt.show()
"""),
    code("""
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
t = np.arange(1, len(history["coverage"]) + 1)
for ax, (key, unit) in zip(axes, (("pose_error", "m"), ("map_error", "m"), ("coverage", "fraction"))):
    ax.plot(t, history[key])
    ax.set_xlabel("step")
    ax.set_ylabel(f"{key} ({unit})")
    ax.set_title(key)
fig.tight_layout()
plt.show()
env.close()
"""),
]

NOTEBOOKS["relocation.ipynb"] = [
    md("""
# Relocation after kidnapping (first paper, Table 1)

The robot maps the office corridor loop, is then teleported ("kidnapped") without the SLAM being
told, and has to relocate itself; the relocation error (x, y) is compared for *distinct* vs
*normal* (ambiguous) features. Here: **one episode per feature mode, 2 kidnaps each** — far too
few for the statistics; the numbers only show the pipeline.

Full-size version (20 episodes x 5 kidnaps per mode; writes `out/relocation/table1.md`, CSV, PNG):

```
slam-gym relocation
```
"""),
    code(SETUP),
    code("""
from agents import relocation_trials as trials

# The paper's Table 1: (mean, SD) of the relocation error in x and y (m).
PAPER_TABLE_1 = {"normal": ((-1.30, 20.73), (-0.58, 26.74)), "distinct": ((-0.12, 0.41), (0.09, 0.39))}

rows = []
for mode in ("distinct", "normal"):
    rows += trials.run_episode(0, feature_distinctiveness=mode, n_kidnaps=2, mapping_steps=1300)
for row in rows:
    print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()})
"""),
    code("""
summary = trials.summarize(rows)


def fmt(mean, sd):
    return "n/a" if mean is None else f"{mean:+.3f} +- {sd:.3f}"


header = ("features", "x error (m)", "y error (m)", "success", "kidnaps", "paper x (m)", "paper y (m)")
lines = [header]
for key, row in summary.items():
    (px, psx), (py, psy) = PAPER_TABLE_1[key.split(",")[0]]
    lines.append((key, fmt(row["error_x_mean"], row["error_x_sd"]), fmt(row["error_y_mean"], row["error_y_sd"]),
                  f"{row['success_rate']:.0%}", str(row["kidnaps"]), f"{px:+.2f} +- {psx:.2f}", f"{py:+.2f} +- {psy:.2f}"))
widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
for i, line in enumerate(lines):
    print("| " + " | ".join(cell.ljust(w) for cell, w in zip(line, widths)) + " |")
    if i == 0:
        print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
"""),
    code("""
from agents.relocation_trials import draw_errors

fig, ax = plt.subplots(figsize=(5, 4.6))
draw_errors(rows, ax)
plt.show()
"""),
]

NOTEBOOKS["memory.ipynb"] = [
    md("""
# Feature memory limit: time and map error (first paper, Figs. 2-4)

The SLAM keeps at most `memory_limit` features (forgetting stale ones with
`freshness_probability`); a smaller memory makes each step cheaper but can cost map accuracy.
Here: **one 0.3-lap office tour** for limits 20, 80 and no limit, the time per step and map error
against the limit (cf. Fig. 2), and the map rendered with a limit of 80 (cf. Fig. 3).

Full-size version (limits 20..140, 3 full tours each, the maps of Fig. 3 and the relocation runs of
Fig. 4; writes `out/memory/`):

```
slam-gym memory
```
"""),
    code(SETUP),
    code("""
from agents import memory_trials as trials

LIMITS = (20, 80, None)
rows = []
for limit in LIMITS:
    row = trials.run_tour(0, limit, laps=0.3, render=(limit == 80))[0]
    rows.append(row)
    print(f"limit {limit}: {row['steps']} steps, {row['slam_ms_mean']:.2f} ms/step, "
          f"final map error {row['final_map_error']:.3f} m, {row['n_features']} features, "
          f"{row['n_forgotten']} forgotten")
"""),
    code("""
summary = trials.summarize(rows)
labels = list(summary)  # '20', '80', 'none'
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
axes[0].bar(labels, [summary[k]["slam_ms_mean"]["mean"] for k in labels], color="C0")
axes[0].set_xlabel("memory limit (# of features)")
axes[0].set_ylabel("mean SLAM time per step (ms)")
axes[0].set_title("time per step (cf. Fig. 2)")
axes[1].bar(labels, [summary[k]["final_map_error"]["mean"] for k in labels], color="C3")
axes[1].set_xlabel("memory limit (# of features)")
axes[1].set_ylabel("final map error (m)")
axes[1].set_title("map error vs memory limit")
fig.tight_layout()
plt.show()
"""),
    md("""
With only 0.3 laps the SLAM maps fewer than 80 features, so a limit of 80 never binds and gives
the same map as no limit; only the limit of 20 forgets features here. The full tour
(`slam-gym memory`, `laps=1.0`) maps enough features for the larger limits to matter. The time per
step is wall-clock and noisy on a loaded machine.
"""),
    md("The map after the tour with `memory_limit=80` (`run_tour(..., render=True)` returns `row['frame']`; cf. Fig. 3):"),
    code("""
frame = next(r["frame"] for r in rows if r["memory_limit"] == 80)
fig, ax = plt.subplots(figsize=(8, 6))
ax.imshow(frame)
ax.set_axis_off()
ax.set_title("memory_limit=80, 0.3 laps")
plt.show()
"""),
]

NOTEBOOKS["estimators_vs_noise.ipynb"] = [
    md("""
# Pose-graph estimators vs odometric noise (second paper, Fig. 6)

A recorded office path is turned into a pose graph with encoder noise of a given SD (deg/s) and
revisit (place-recognition) constraints, then solved by batch ML, spring ML and the IEKF; the
landmark placement error is compared with odometry alone. Here: **2 paths at 20 and 80 deg/s**.

Full-size version (100 paths, 10..120 deg/s; writes `out/noise_sweep/fig6_noise_sweep.png`,
`fig6_table.md`, CSV, JSON):

```
slam-gym noise-sweep
```
"""),
    code(SETUP),
    code("""
from agents import noise_sweep as sweep

LEVELS = (20, 80)
rows = []
for k in range(2):
    rows += sweep.run_path(k, levels=LEVELS)
summary = sweep.summarize(rows)
methods = [m for m in ("odometry", "batch", "spring", "iekf") if m in summary]
print("| noise (deg/s) | " + " | ".join(methods) + " |")
print("|" + " --- |" * (len(methods) + 1))
for level in LEVELS:
    cells = [f"{summary[m][str(float(level))]['mean']:.3f} +- {summary[m][str(float(level))]['sd']:.3f}"
             for m in methods if str(float(level)) in summary[m]]
    print(f"| {level} | " + " | ".join(cells) + " |")
"""),
    code("""
from agents.noise_sweep import draw

fig, ax = plt.subplots(figsize=(6.4, 4.2))
draw(summary, ax)
plt.show()
"""),
    md("`agents.noise_sweep.plot` draws the same figure into a PNG (what `slam-gym noise-sweep` writes):"),
    code("""
from IPython.display import Image, display

sweep.plot(summary, "fig6_noise_sweep.png")
display(Image("fig6_noise_sweep.png"))
"""),
]

NOTEBOOKS["rl_exploration.ipynb"] = [
    md("""
# PPO exploration baseline vs scripted policies

The shipped PPO baseline (`agents/models/ppo_exploration.pt`, trained by `slam-gym train` on
random buildings: a CNN on the egocentric `local_map` built from the SLAM's pose estimate, plus
an MLP on the odometry and the pose uncertainty) against the random walk and the frontier
explorer, on a random building it never trained on. Its actions are frontier choices: every 25
steps it picks one of the 4 nearest frontier clusters on its map (a table of them,
`frontier_candidates`, is part of what it reads), and a planner on the robot's own range
readings drives there (`agents.goal_actions`). It learnt to take the nearest cluster, the
frontier explorer's rule. The learning curve is the one recorded while it trained; retrain it
(at most an hour on two cores) with

```
slam-gym train --timesteps 3000000 --minutes 60 --envs 2 --out out/train
slam-gym eval --policy ppo:out/train/best_model.pt,frontier,random --layout office,random --seeds 100-109
```
"""),
    code(SETUP),
    code("""
import json

from agents import evaluation, rl

settings = json.load(open(rl.BASELINE_MODEL[:-3] + ".json"))
print(f"trained {settings.get('env_steps', settings['timesteps'])} steps in {settings['train_seconds'] / 60:.0f} min "
      f"on {settings['n_envs']} envs, {settings.get('actions', 'wheels')} actions; the network reads "
      f"{settings.get('policy_keys', settings['env_kwargs']['observation_keys'])}")
plt.figure(figsize=(6.4, 4.2))
plt.imshow(plt.imread(rl.BASELINE_MODEL[:-3] + "_curve.png"))
plt.axis("off")
plt.show()
"""),
    code("""
LAYOUT, SEED, STEPS = "random", 100_005, 600  # a building no training episode saw
results = {}
for name in (f"ppo:{rl.BASELINE_MODEL}", "random", "frontier"):
    results[name] = r = evaluation.run_episode(name, LAYOUT, SEED, {}, max_steps=STEPS)[0]
    print(f"{name.split('/')[-1]:>26}: coverage {r['coverage']:.1%} ({r['area_seen_m2']:.1f} m^2), "
          f"path {r['path_length_m']:.1f} m, collisions {r['collisions']}")
"""),
    code("""
import gymnasium as gym

policy = rl.PPOPolicy(rl.BASELINE_MODEL)
env = gym.make("ScoutSLAM-v0", **{**policy.env_kwargs, "layout": LAYOUT}, render_mode="rgb_array")
obs, info = env.reset(seed=SEED)
for _ in range(STEPS):
    obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
fig, ax = plt.subplots(1, 2, figsize=(10, 4.4), gridspec_kw={"width_ratios": [2.2, 1]})
ax[0].imshow(env.render())
ax[0].set_title(f"PPO rollout, held-out building: coverage {info['coverage']:.1%}")
lm = obs["local_map"]
rgb = np.zeros(lm.shape[:2] + (3,), np.uint8)
for channel, colour in enumerate([(200, 200, 200), (220, 40, 40), (40, 200, 40), (40, 80, 255)]):
    rgb[lm[..., channel] > 0] = colour
ax[1].imshow(rgb)
ax[1].set_title("its local_map (heading up)")
for a in ax:
    a.axis("off")
plt.show()
env.close()
"""),
]


def notebook(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` of NOTEBOOKS as written to disk: its cells (copies) with stable ids, so
    regenerating gives no diff, and a Python 3 kernel spec; validated."""
    cells = copy.deepcopy(NOTEBOOKS[name])
    for i, cell in enumerate(cells):
        cell["id"] = f"{name.split('.')[0].replace('_', '-')}-{i}"
    nb = new_notebook(cells=cells, metadata={
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    })
    nbformat.validate(nb)
    return nb


def build(directory: str = HERE) -> list[str]:
    """Write every notebook of NOTEBOOKS into ``directory``; returns the paths written."""
    paths = []
    for name in NOTEBOOKS:
        path = os.path.join(directory, name)
        with open(path, "w", encoding="utf-8") as fh:
            nbformat.write(notebook(name), fh)
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in build():
        print("wrote", p)
