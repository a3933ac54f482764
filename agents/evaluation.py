"""Evaluate policies on ScoutSLAM-v0: policies x layouts x seeds x configurations.

Each episode is one task for ``agents.runner.run_tasks`` (local process pool or Ray), and one
JSON line in ``episodes.jsonl`` with the policy, layout, seed, configuration and the metrics:
coverage (fraction of the reachable floor seen) and area seen (m^2), the coverage curve (every
``CURVE_STRIDE`` steps), path length (m truly travelled), final and mean map and pose error,
collisions, relocations, false associations, and the episode's steps per second (wall clock, so
it is the one field that differs between reruns).

The summary adds the exploration-speed metrics of the exploration literature: steps to 50% and to
90% of a reference coverage, the frontier explorer's final coverage on the same layout, seed,
configuration and episode length when it ran in the same evaluation (``reference: frontier``),
else the whole reachable floor (``reference: floor``); an episode that never gets there does
not count in the mean, and ``reached_50`` / ``reached_90`` give the share that did.
"""

from __future__ import annotations

import json
import os
import time

import gymnasium as gym
import numpy as np

import slam_gym  # noqa: F401
from agents.policies import FrontierExplorer, PlanFollower, RandomWalk, WallFollower
from agents.routes import CORRIDOR_LOOP
from slam_gym.config import OBSERVATION_KEYS
from slam_gym.validation import json_native

SCRIPTED = ("random", "wall", "frontier", "plan")
CURVE_STRIDE = 5  # steps between the stored coverage-curve points
POLICY_KEYS = OBSERVATION_KEYS + ("ranges",)


def make_policy(name: str, seed: int, trust_pickle: bool = False):
    """A policy by name: one of ``SCRIPTED`` or ``ppo:PATH`` (a model saved by ``slam-gym train``;
    a legacy pickled ``.zip`` only with ``trust_pickle``)."""
    if name == "random":
        return RandomWalk(seed=seed)
    if name == "wall":
        return WallFollower()
    if name == "frontier":
        return FrontierExplorer(seed=seed)
    if name == "plan":
        return PlanFollower(CORRIDOR_LOOP, pose_source="estimate")
    if name.startswith("ppo:"):
        from agents.rl import PPOPolicy

        return PPOPolicy(name[4:], trust_pickle=trust_pickle)
    raise ValueError(f"unknown policy {name!r}; choose from {', '.join(SCRIPTED)} or ppo:PATH")


# Settings a task sets itself: given in a configuration they would be overridden, and the row
# would describe an environment that did not run.
TASK_SETTINGS = {"layout": "--layout", "max_episode_steps": "--max-steps"}
MAX_SEEDS = 100_000


def check_config(config: dict) -> None:
    """Refuse configuration keys that the task's own arguments set."""
    for key, flag in TASK_SETTINGS.items():
        if key in config:
            raise ValueError(f"--config {key}=...: give it as {flag}, which sets it for every episode")


def check_policy_config(policy: str, agent, config: dict) -> None:
    """A PPO model's saved environment settings must not conflict with the run's configuration
    (the model's would win, and the row would record a configuration that did not run), and the
    environment the run builds must give the observations the model was trained on."""
    model_kwargs = agent.env_kwargs
    for key, value in config.items():
        if key in model_kwargs and key not in TASK_SETTINGS and json_native(model_kwargs[key]) != json_native(value):
            raise ValueError(f"{policy} was trained with {key}={model_kwargs[key]!r}; --config {key}={value!r} "
                             "conflicts with it (drop it, or evaluate that model in its own configuration)")
    env = gym.make("ScoutSLAM-v0", **{"observation_keys": POLICY_KEYS, **config, **model_kwargs})
    try:
        agent.check_observation_space(env.observation_space)
    except ValueError as exc:
        raise ValueError(f"{policy} with --config {config}: {exc}") from None
    finally:
        env.close()


def run_episode(policy: str, layout: str, seed: int, config: dict, max_steps: int,
                trust_pickle: bool = False) -> list[dict]:
    agent = make_policy(policy, seed, trust_pickle)
    # The policy's own spaces (a PPO model's saved settings, which ``check_policy_config`` keeps
    # from conflicting with the run's config) join the config; the task sets layout and length.
    env_kwargs = {"observation_keys": POLICY_KEYS, **config, **getattr(agent, "env_kwargs", {})}
    env_kwargs.update(layout=layout, max_episode_steps=max_steps)
    env = gym.make("ScoutSLAM-v0", **env_kwargs)
    obs, info = env.reset(seed=seed)
    agent.reset(seed)
    totals = {"collisions": 0, "relocations": 0, "false_associations": 0, "kidnaps": 0}
    map_errors, pose_errors, reward = [], [], 0.0
    curve = [info["coverage"]]
    start = time.perf_counter()
    steps = 0
    for steps in range(1, max_steps + 1):
        obs, r, terminated, truncated, info = env.step(agent.act(obs, info))
        if steps % CURVE_STRIDE == 0:
            curve.append(round(info["coverage"], 5))
        reward += r
        totals["collisions"] += info["collision"]
        totals["relocations"] += info["relocalized"]
        totals["false_associations"] += info["n_false_associations"]
        totals["kidnaps"] += info["kidnapped"]
        map_errors.append(info["map_error"])
        pose_errors.append(info["pose_error"])
        if terminated or truncated:
            break
    elapsed = time.perf_counter() - start
    base = env.unwrapped
    area = float(base.world.occupancy.reachable.sum() * base.world.occupancy.cell_area)
    env.close()
    return [{
        "coverage": info["coverage"],
        "area_seen_m2": info["coverage_m2"],
        "reachable_m2": area,
        "coverage_curve": curve,
        "path_length_m": info["path_length"],
        "final_map_error": info["map_error"],
        "mean_map_error": float(np.mean(map_errors)),
        "final_pose_error": info["pose_error"],
        "mean_pose_error": float(np.mean(pose_errors)),
        "n_features": info["n_features"],
        "return": float(reward),
        "steps": steps,
        "steps_per_second": steps / max(elapsed, 1e-9),
        **totals,
    }]


ROW_FIELDS = ("policy", "layout", "seed", "config", "max_steps", "coverage", "final_map_error", "final_pose_error",
              "collisions")  # what a stored row must hold for the summary
METRICS = ("coverage", "area_seen_m2", "path_length_m", "final_map_error", "mean_map_error", "final_pose_error",
           "collisions", "relocations", "false_associations", "steps_per_second")
SPEED_LEVELS = (50, 90)  # steps to this % of the reference coverage


def steps_to(curve, level: float) -> int | None:
    """First step (to ``CURVE_STRIDE``) at which the coverage ``curve`` reaches ``level``; None if never."""
    reached = np.nonzero(np.asarray(curve, dtype=float) >= level)[0]
    return int(reached[0]) * CURVE_STRIDE if len(reached) else None


def summarize(rows: list[dict]) -> list[dict]:
    """Mean and SD of each metric per (policy, layout, config), and the exploration speed (steps
    to 50% and 90% of the reference coverage, module docstring)."""
    def episode(row):
        return row["layout"], row["seed"], json.dumps(row["config"], sort_keys=True), row.get("max_steps")

    frontier = {episode(r): r["coverage"] for r in rows if r["policy"] == "frontier"}
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["policy"], row["layout"], json.dumps(row["config"], sort_keys=True)), []).append(row)
    out = []
    for (policy, layout, config), rs in sorted(groups.items()):
        entry = {"policy": policy, "layout": layout, "config": config, "episodes": len(rs)}
        for m in METRICS:
            values = np.array([r.get(m, np.nan) for r in rs], dtype=float)
            entry[m] = float(values.mean())
            entry[m + "_sd"] = float(values.std())
        with_frontier = all(episode(r) in frontier for r in rs)
        entry["reference"] = "frontier" if with_frontier else "floor"
        for level in SPEED_LEVELS:
            steps = [steps_to(r["coverage_curve"], level / 100 * (frontier[episode(r)] if with_frontier else 1.0))
                     for r in rs if "coverage_curve" in r]
            got = [s for s in steps if s is not None]
            entry[f"steps_to_{level}"] = float(np.mean(got)) if got else None
            entry[f"reached_{level}"] = len(got) / len(steps) if steps else None
        out.append(entry)
    return out


def markdown_table(summary: list[dict]) -> str:
    head = ("| policy | layout | config | episodes | coverage | area (m^2) | steps to 50% / 90% (reached) | path (m) "
            "| final map error (m) | final pose error (m) | collisions |")
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in summary:
        speed = " / ".join(_speed(s, level) for level in SPEED_LEVELS) + f" (of {s.get('reference', 'floor')})"
        lines.append(
            f"| {s['policy']} | {s['layout']} | {s['config']} | {s['episodes']} | {s['coverage']:.3f} +- {s['coverage_sd']:.3f}"
            f" | {s['area_seen_m2']:.1f} | {speed} | {s['path_length_m']:.1f}"
            f" | {s['final_map_error']:.3f} +- {s['final_map_error_sd']:.3f} | {s['final_pose_error']:.3f} +- "
            f"{s['final_pose_error_sd']:.3f} | {s['collisions']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _speed(entry: dict, level: int) -> str:
    steps, reached = entry.get(f"steps_to_{level}"), entry.get(f"reached_{level}")
    if steps is None:
        return "never"
    return f"{steps:.0f}" + ("" if reached == 1 else f" ({reached:.0%})")


def parse_seeds(text: str) -> list[int]:
    """'0-9', '3', or '0,2,5' (ranges inclusive)."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                lo, hi = (int(v) for v in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                if hi - lo + 1 + len(seeds) > MAX_SEEDS:
                    raise OverflowError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
            if len(seeds) > MAX_SEEDS:
                raise OverflowError
    except ValueError:
        raise ValueError(f"--seeds {text!r}: use a range like 0-9, a number, or a comma list") from None
    except OverflowError:
        raise ValueError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds in one run") from None
    if any(s < 0 for s in seeds):
        raise ValueError(f"--seeds {text!r}: seeds must be non-negative")
    return seeds


_PYTHON_LITERALS = {"True": True, "False": False, "None": None}


def parse_config(text: str) -> dict:
    """'key=value,key=value' with values parsed as JSON where possible (numbers, null, true, [lists],
    {objects}), and Python's True, False and None as well; lists become tuples
    (``camera_shape=[36,64]``). Commas inside brackets, braces and quotes separate no items."""
    config = {}
    for item in filter(None, (p.strip() for p in _top_level_items(text))):
        if "=" not in item:
            raise ValueError(f"--config {text!r}: expected key=value, got {item!r}")
        key, value = item.split("=", 1)
        if value in _PYTHON_LITERALS:
            config[key] = _PYTHON_LITERALS[value]
            continue
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        config[key] = tuple(parsed) if isinstance(parsed, list) else parsed
    return config


def _top_level_items(text: str) -> list[str]:
    """``text`` split on the commas outside brackets and braces (and outside the JSON strings
    within them, or a value that starts with a quote), so that values like
    ``camera_shape=[36,64]`` or ``slam_config={"a": 1, "b": 2}`` stay whole; an apostrophe inside
    a plain value (``layout=Bob's.layout``) is only a character."""
    items, depth, quote, escaped, start = [], 0, None, False, 0
    for k, ch in enumerate(text):
        if quote:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == quote:
                quote = None
        elif ch in "\"'" and (depth or text[k - 1:k] == "="):
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth = max(depth - 1, 0)
        elif ch == "," and depth == 0:
            items.append(text[start:k])
            start = k + 1
    items.append(text[start:])
    return items


def episode_tasks(policies, layouts, seeds, configs, max_steps, trust_pickle: bool = False):
    for policy in policies:
        for layout in layouts:
            for config in configs:
                for seed in seeds:
                    key = {"policy": policy, "layout": layout, "seed": seed, "config": config, "max_steps": max_steps}
                    yield key, run_episode, {**key, "trust_pickle": trust_pickle}


def check_layout(layout: str) -> str:
    """``layout`` if it is "office", "random" or a readable ``.layout`` file (parsed here, so that
    a bad one fails before any episode runs), else a ``ValueError``."""
    if layout in ("office", "random"):
        return layout
    if not os.path.isfile(layout):
        raise ValueError(f"unknown layout {layout!r}; choose office, random or a .layout file")
    from slam_gym.world.layout import load_layout

    load_layout(layout)  # ValueError naming the file and line
    return layout
