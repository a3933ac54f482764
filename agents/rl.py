"""The stable-baselines3 PPO exploration baseline: a training recipe on vectorised ScoutSLAM-v0, a
weights-only model format, and a policy wrapper so ``slam-gym eval --policy ppo:PATH`` runs it
like the scripted ones.

The recipe (``train``; ``slam-gym train``):

- observation ``LOCAL_MAP_KEYS``: the egocentric ``local_map`` (built from the SLAM's pose
  estimate, ``slam_gym.envs.local_map``) for a CNN, and the odometry and pose uncertainty for an
  MLP, joined by SB3's ``MultiInputPolicy`` (``CombinedExtractor``: NatureCNN on the map);
  ``policy_type="mlp"`` with flat keys is the reactive alternative;
- ``n_envs`` environments in spawned subprocesses (``SubprocVecEnv``), training on seeded random
  buildings (``layout="random"``, a new one every episode) with ``TRAIN_CONFIG``: the local map
  with a second view 4 times coarser and a collision penalty of 0.3; one torch thread in every
  process (with two threads on two cores PPO runs several times slower);
- actions (``actions``, one of ``ACTION_MODES``): ``"goal"`` (the default), a decision every 25
  steps (or on arrival) that a planner on the robot's own readings carries out
  (``agents.goal_actions``, the split of Active Neural SLAM, Chaplot et al. 2020, Sec. 3): with
  ``GOAL_SETTINGS`` (``candidates`` 4) a choice among the 4 nearest frontier clusters on the
  robot's map, whose table (``frontier_candidates``) the MLP reads too (a learnt frontier
  selector, Niroui et al. 2019), or with ``candidates=0`` a point up to 8 m off; PPO with
  ``GOAL_PPO_SETTINGS`` (one PPO step per decision); or ``"wheels"``, the wheel speeds every step,
  PPO with ``PPO_SETTINGS`` (gamma 0.995). A Gaussian policy (points, wheels) starts at SD e^-1
  (``LOG_STD_INIT``); ``timesteps``, ``eval_every`` and ``checkpoint_every`` count environment
  steps;
- logs: ``progress.csv`` (SB3's logger; TensorBoard too when it is installed), ``monitor/``
  (every training episode's return, length and final coverage), ``eval.csv`` (every
  ``eval_every`` steps, the deterministic policy's coverage on held-out seeds ``EVAL_SEEDS`` of
  the office and of random buildings, seeds that training never resets with) and
  ``learning_curve.png``;
- ``checkpoint.pt`` every ``checkpoint_every`` steps; ``resume=True`` continues from it;
- ``ppo_model.pt``, the policy at the end, and ``best_model.pt``, the policy with the best mean
  of the per-layout mean coverages on ``EVAL_SEEDS`` (model selection; the reported evaluation
  runs on other seeds).

Model files: ``ppo_model.pt`` holds only tensors (the policy's ``state_dict``), read with
``torch.load(weights_only=True)``, which cannot run code; ``ppo_model.json`` holds the
environment keywords, the action mode (with goal actions, the goal settings and the keys the
network reads) and the network settings that rebuild the policy. A legacy SB3 ``.zip``
(a pickle: loading it can run any code inside) loads only with ``trust_pickle=True``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time

import numpy as np

from slam_gym.atomic_file import write_atomically
from slam_gym.validation import json_native

TRAIN_KEYS = ("pose_estimate", "pose_uncertainty", "odometry", "ranges")  # the flat, reactive variant
LOCAL_MAP_KEYS = ("local_map", "odometry", "pose_uncertainty")
# Module-qualified, so that a spawned worker (which has not imported slam_gym) registers it itself.
ENV_ID = "slam_gym:ScoutSLAM-v0"
# Bounds of a run's shape: environment processes, and PPO steps per environment between updates
# (the rollout buffer holds n_envs x rollout_steps observations of about 16 KB each).
MAX_ENVS = 64
MAX_ROLLOUT_STEPS = 100_000
POLICY_TYPES = ("multi", "mlp")
# "wheels": the policy sets the wheel speeds every step; "goal": every GOAL_SETTINGS
# ["decision_steps"] steps it picks a frontier cluster (or a point) on its map and a planner
# drives there
# (``agents.goal_actions``, as in Active Neural SLAM).
ACTION_MODES = ("goal", "wheels")
# "candidates": K > 0 for a choice among the K nearest frontier clusters, 0 for point goals
# (``agents.goal_actions``; "target" applies to points). Four: a random building offers one to
# three clusters most of the time and the office up to eight, and a slot that is mostly empty
# costs nothing (an empty slot's choice takes the nearest cluster).
GOAL_SETTINGS = {"reach": 8.0, "decision_steps": 25, "target": "point", "candidates": 4}
# Held out (training seeds its environments with seed .. seed + n_envs - 1). Coverage on random
# buildings varies from seed to seed by about 0.15 and in the office by about 0.02, so twelve
# random buildings (a standard error near 0.04) and three office starts; the selection score is
# the mean of the two layouts' means.
EVAL_SEEDS = {"office": tuple(range(100_000, 100_003)), "random": tuple(range(100_000, 100_012))}
# Environment settings of the recipe under any --config: random buildings; a local map with a
# view 4 times coarser (38 m across), so that a frontier beyond the fine crop is in sight; a
# wall contact costing about what three steps of average exploration earn.
TRAIN_CONFIG = {"layout": "random", "local_map_scales": 2, "reward_collision": 0.3}
# PPO settings of the recipe: SB3 defaults except the rollout and batch sizes and epochs, chosen so
# that an update takes a few seconds on two cores, and gamma: a frontier 10 m off is 400 steps
# away at full speed, and 0.995 weighs rewards about 200 steps ahead.
PPO_SETTINGS = {"n_steps": 512, "batch_size": 256, "n_epochs": 4, "learning_rate": 3e-4, "gamma": 0.995,
                "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}
NET_ARCH = {"pi": [64, 64], "vf": [64, 64]}
# The Gaussian's initial SD (e^-1 = 0.37 of the wheel-speed range): with SB3's 1.0, samples
# are clipped to +-1 so often that the policy's mean, which evaluation acts on, drifts far from
# what training sampled (the deterministic policy then drives saturated and gets stuck).
LOG_STD_INIT = -1.0
# With goal actions, one PPO step is a decision of up to 25 environment steps: rollouts of 256
# decisions per environment (about 6 episodes), SB3's 10 epochs (an update is cheap next to the
# rollout), and gamma 0.95 per decision (0.995 per step over 25 steps is 0.88; 0.95 weighs about
# 20 decisions, 500 steps, ahead).
GOAL_PPO_SETTINGS = {**PPO_SETTINGS, "n_steps": 256, "batch_size": 128, "n_epochs": 10, "gamma": 0.95}
# The trained baseline shipped with the package (weights-only), its settings and learning curve.
BASELINE_MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models", "ppo_exploration.pt")


def _require_sb3():
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as exc:
        raise RuntimeError(
            'training needs stable-baselines3: pip install torch==2.13.0 && pip install "slam_gym[rl]"'
        ) from exc


def env_kwargs_for(policy_type: str, keys=LOCAL_MAP_KEYS, config: dict | None = None, actions: str = "wheels") -> dict:
    """The environment keywords of a model: ``config`` with its observation keys (with goal
    actions, the policy's keys and the goal follower's)."""
    if policy_type not in POLICY_TYPES:
        raise ValueError(f"policy_type={policy_type!r}; choose one of {POLICY_TYPES}")
    if actions not in ACTION_MODES:
        raise ValueError(f"actions={actions!r}; choose one of {ACTION_MODES}")
    if actions == "goal" and policy_type != "multi":
        raise ValueError("actions='goal' needs policy_type='multi' (the goal follower reads unflattened observations)")
    kwargs = dict(config or {})
    keys = tuple(keys)
    if actions == "goal":
        from agents.goal_actions import FOLLOWER_KEYS

        keys += tuple(k for k in FOLLOWER_KEYS if k not in keys)
    kwargs["observation_keys"] = keys
    kwargs["flatten_observation"] = policy_type == "mlp"
    return kwargs


def make_env(env_kwargs: dict, actions: str = "wheels", policy_keys=None, goal: dict | None = None, **overrides):
    """One environment of a model: ``ScoutSLAM-v0`` with ``env_kwargs`` and ``overrides``, wrapped
    in ``GoalActions`` (seeing ``policy_keys``, with ``goal`` over ``GOAL_SETTINGS``) for goal actions."""
    import gymnasium as gym

    env = gym.make(ENV_ID, **{**env_kwargs, **overrides})
    return goal_actions(env, policy_keys, goal) if actions == "goal" else env


def _policy_class(policy_type: str):
    from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy

    return MultiInputActorCriticPolicy if policy_type == "multi" else ActorCriticPolicy


def train(timesteps: int, seed: int, out: str, n_envs: int = 2, policy_type: str = "multi", keys=LOCAL_MAP_KEYS,
          config: dict | None = None, max_episode_steps: int = 1000, eval_every: int = 50_000,
          checkpoint_every: int = 50_000, resume: bool = False, actions: str | None = None,
          minutes: float | None = None, rollout_steps: int | None = None, goal: dict | None = None) -> dict:
    """Train PPO for ``timesteps`` environment steps in all (the recipe in the module docstring);
    write ``out/ppo_model.pt`` and ``.json`` atomically; return a summary. ``config``: env keywords
    (over ``TRAIN_CONFIG``); ``actions``: one of ``ACTION_MODES`` (None: ``"goal"`` for the
    ``"multi"`` policy, ``"wheels"`` for the flat ``"mlp"`` one). ``eval_every`` and
    ``checkpoint_every`` count environment steps too (with goal actions a PPO step is a decision
    of several). ``minutes``: a wall-clock budget; the run also ends (saving as at the end) once
    this much time has passed since it started. The run ends at the first PPO update after either
    budget. ``rollout_steps``: PPO steps per environment between updates (the recipe's
    ``n_steps`` unless given; smaller for a quick try). ``goal``: goal-follower settings over
    ``GOAL_SETTINGS`` (``GoalFollower``'s ``reach``, ``decision_steps``, ``target``,
    ``candidates``)."""
    _require_sb3()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if actions is None:
        actions = "goal" if policy_type == "multi" else "wheels"
    for name, value, low, high in (("timesteps", timesteps, 1, None), ("seed", seed, 0, None),
                                   ("n_envs", n_envs, 1, MAX_ENVS), ("rollout_steps", rollout_steps, 2, MAX_ROLLOUT_STEPS),
                                   ("max_episode_steps", max_episode_steps, 1, None)):
        if value is None and name == "rollout_steps":
            continue
        if (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low
                or (high is not None and value > high)):
            bound = f"at least {low}" if high is None else f"in [{low}, {high}]"
            raise ValueError(f"{name}={value!r} must be an integer {bound}")
    if minutes is not None and not (np.isfinite(minutes) and minutes > 0):
        raise ValueError(f"minutes={minutes!r} must be a positive number")
    owned = sorted(set(config or {}) & {"observation_keys", "flatten_observation", "max_episode_steps"})
    if owned:
        raise ValueError(f"config {owned} is set by the trainer (--keys, --policy-type, --max-steps); give it there")
    torch.set_num_threads(1)
    config = {**TRAIN_CONFIG, **(config or {})}
    kwargs = env_kwargs_for(policy_type, keys, config, actions)
    policy_keys = tuple(keys) if actions == "goal" else None
    unknown = sorted(set(goal or {}) - set(GOAL_SETTINGS))
    if unknown:
        raise ValueError(f"goal settings {unknown}: choose from {sorted(GOAL_SETTINGS)}")
    if goal and actions != "goal":
        raise ValueError(f"goal settings {sorted(goal)} apply to goal actions, not actions={actions!r}")
    goal = {**GOAL_SETTINGS, **(goal or {})}
    probe = make_env(kwargs, actions, policy_keys, goal)  # validate the configuration before starting workers
    if policy_type == "multi" and "local_map" in kwargs["observation_keys"] and probe.unwrapped.configs.env.local_map_size < 36:
        raise ValueError("local_map_size must be at least 36 for the CNN (NatureCNN's 8x8, 4x4, 3x3 strides)")
    probe.close()
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{out}: cannot write the run there ({exc.strerror or exc})") from None
    checkpoint = os.path.join(out, "checkpoint.pt")
    if resume and not os.path.isfile(checkpoint):
        raise ValueError(f"--resume: no checkpoint at {checkpoint}")
    saved = _load_checkpoint(checkpoint) if resume else {}
    if resume and (saved.get("actions", "wheels"), saved.get("policy_type", policy_type)) != (actions, policy_type):
        raise ValueError(f"--resume: {checkpoint} was trained with --actions {saved.get('actions', 'wheels')} and "
                         f"--policy-type {saved.get('policy_type', policy_type)}; resume it with the same")
    if resume and actions == "goal" and int(saved.get("candidates", 0)) != goal["candidates"]:
        # a checkpoint without the key was trained before frontier choices existed: point goals
        raise ValueError(f"--resume: {checkpoint} was trained with --goal-candidates {int(saved.get('candidates', 0))}"
                         f"; resume it with the same")
    resumed_at = int(saved.get("env_steps", saved.get("num_timesteps", 0))) if resume else 0
    if resume:
        _eval_rows(os.path.join(out, "eval.csv"))  # a file it cannot read fails before any worker starts
    vec_cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    env = make_vec_env(ENV_ID, n_envs=n_envs, seed=seed, vec_env_cls=vec_cls,
                       env_kwargs={**kwargs, "max_episode_steps": max_episode_steps},
                       wrapper_class=goal_actions if actions == "goal" else None,
                       wrapper_kwargs={"policy_keys": policy_keys, "goal": goal} if actions == "goal" else None,
                       monitor_dir=os.path.join(out, "monitor"),
                       monitor_kwargs={"info_keywords": ("coverage",), "override_existing": not resume},
                       vec_env_kwargs={"start_method": "spawn"} if n_envs > 1 else None)
    policy_kwargs = {"net_arch": NET_ARCH, "log_std_init": LOG_STD_INIT}
    ppo_settings = dict(GOAL_PPO_SETTINGS if actions == "goal" else PPO_SETTINGS)
    if rollout_steps is not None:
        ppo_settings["n_steps"] = rollout_steps
        ppo_settings["batch_size"] = min(ppo_settings["batch_size"], rollout_steps * n_envs)
    model = PPO("MultiInputPolicy" if policy_type == "multi" else "MlpPolicy", env, seed=seed, verbose=0,
                device="cpu", policy_kwargs=policy_kwargs, **ppo_settings)
    if resume:
        try:
            model.policy.load_state_dict(saved["policy"])
            model.policy.optimizer.load_state_dict(saved["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:
            env.close()
            raise ValueError(f"--resume: {checkpoint} does not fit this policy ({str(exc)[:300]})") from None
        model.num_timesteps = int(saved["num_timesteps"])
    # Only now, with the run about to start, are the earlier run's logs and best model set aside.
    _prepare_logs(out, resumed_at if resume else None)
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    model.set_logger(configure(out, formats))
    meta = {"env_kwargs": json_native(kwargs), "observation_order": sorted(kwargs["observation_keys"]),
            "policy_type": policy_type, "policy_kwargs": policy_kwargs, "ppo": ppo_settings, "actions": actions,
            **({"goal": goal, "policy_keys": list(policy_keys)} if actions == "goal" else {}),
            "max_episode_steps": max_episode_steps, "timesteps": timesteps, "seed": seed, "n_envs": n_envs,
            "eval_every": eval_every, "validation_seeds": {layout: list(seeds) for layout, seeds in EVAL_SEEDS.items()},
            **({"minutes": minutes} if minutes is not None else {})}
    callback = _callback(out, kwargs, eval_every, checkpoint_every, max_episode_steps, meta, timesteps, resumed_at,
                         None if minutes is None else 60.0 * minutes)
    start = time.perf_counter()
    try:
        # A PPO step is at least one environment step, so this budget never ends the run before
        # the callback does, at the first update after ``timesteps`` environment steps (or after
        # ``minutes``). SB3's ``progress_remaining`` follows PPO steps against this bound, so a
        # learning-rate schedule would not reach its end with goal actions (the recipe's are constant).
        if timesteps > resumed_at:
            model.learn(total_timesteps=timesteps - resumed_at, progress_bar=False, callback=callback,
                        reset_num_timesteps=not resume)
    finally:
        env.close()
    elapsed = time.perf_counter() - start
    path = os.path.join(out, "ppo_model.pt")
    env_steps = max(callback.env_steps, resumed_at)
    save_policy(model.policy, path, {**meta, "train_seconds": elapsed, "env_steps": env_steps,
                                     "steps_per_second": (env_steps - resumed_at) / max(elapsed, 1e-9)})
    _save_checkpoint(model, checkpoint, env_steps, meta)
    learning_curve(out)
    return {"model": path, **json.loads(open(path[:-3] + ".json", encoding="utf-8").read())}


def _load_checkpoint(path: str) -> dict:
    """The training state ``_save_checkpoint`` wrote (tensors only: ``torch.load`` with
    ``weights_only``), or a ``ValueError`` naming the file."""
    import torch

    try:
        saved = torch.load(path, weights_only=True)
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike for a bad file
        raise ValueError(f"--resume: {path} is not a checkpoint of this trainer ({type(exc).__name__})") from None
    needed = ("policy", "optimizer", "num_timesteps")
    if not isinstance(saved, dict) or any(k not in saved for k in needed):
        raise ValueError(f"--resume: {path} is not a checkpoint of this trainer (it needs {', '.join(needed)})")
    try:
        for key in ("num_timesteps", "env_steps", "candidates"):
            if key in saved:
                int(saved[key])
    except (TypeError, ValueError):
        raise ValueError(f"--resume: {path}: {key} is not an integer") from None
    return saved


def _prepare_logs(out: str, resumed_at: int | None) -> None:
    """A fresh run (``resumed_at`` None) starts its logs and best model anew in ``out``; a resumed
    one keeps them: the earlier ``progress.csv`` (which SB3's logger would truncate) is kept as
    ``progress-to-STEPS.csv``, and evaluations after the checkpoint (to be run again) are dropped."""
    evals = os.path.join(out, "eval.csv")
    if resumed_at is None:
        for name in ("eval.csv", "best_model.pt", "best_model.json"):
            if os.path.isfile(os.path.join(out, name)):
                os.unlink(os.path.join(out, name))
        return
    rows = [r for r in _eval_rows(evals) if r["timesteps"] <= resumed_at]
    progress = os.path.join(out, "progress.csv")
    if os.path.isfile(progress):
        os.replace(progress, os.path.join(out, f"progress-to-{resumed_at}.csv"))
    best = _read_json(os.path.join(out, "best_model.json")) or {}
    if best.get("selected_at", 0) > resumed_at:
        # chosen by an evaluation the resumed run repeats; the best before it was overwritten
        for name in ("best_model.pt", "best_model.json"):
            if os.path.isfile(os.path.join(out, name)):
                os.unlink(os.path.join(out, name))
    if os.path.isfile(evals):
        import io

        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=["timesteps", "layout", "seed", "coverage"])
        writer.writeheader()
        writer.writerows(rows)
        write_atomically(evals, buf.getvalue())


def save_policy(policy, path: str, meta: dict) -> None:
    """``path`` (``.pt``): the policy's tensors only; ``path[:-3] + ".json"``: ``meta``."""
    import torch

    from agents.results_io import write_json

    write_atomically(path, lambda fh: torch.save(policy.state_dict(), fh))
    write_json(path[:-3] + ".json", meta)


def goal_actions(env, policy_keys, goal: dict | None = None):
    """``env`` wrapped in ``GoalActions`` with ``goal`` over the recipe's ``GOAL_SETTINGS``, the
    network seeing ``policy_keys`` (module level: ``make_vec_env``'s spawned workers import it)."""
    from agents.goal_actions import GoalActions

    return GoalActions(env, policy_keys, **{**GOAL_SETTINGS, **(goal or {})})


def _save_checkpoint(model, path: str, env_steps: int, meta: dict) -> None:
    import torch

    state = {"policy": model.policy.state_dict(), "optimizer": model.policy.optimizer.state_dict(),
             "num_timesteps": int(model.num_timesteps), "env_steps": int(env_steps),
             "actions": meta["actions"], "policy_type": meta["policy_type"],
             "candidates": int(meta.get("goal", {}).get("candidates", 0))}
    write_atomically(path, lambda fh: torch.save(state, fh))


def _callback(*args):
    """Periodic held-out evaluation and checkpoints during ``model.learn`` (an SB3 callback;
    defined here so that importing this module does not import SB3)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Callback(BaseCallback):
        def __init__(self, out, env_kwargs, eval_every, checkpoint_every, max_steps, meta, timesteps, env_steps,
                     seconds):
            super().__init__()
            self.seconds = seconds
            self.out, self.env_kwargs, self.max_steps, self.meta = out, env_kwargs, max_steps, meta
            self.eval_every, self.checkpoint_every = eval_every, checkpoint_every
            self.timesteps, self.env_steps = timesteps, env_steps  # environment steps: the budget, and done
            self.next_eval = self.next_checkpoint = 0
            self.done = False

        def _on_training_start(self) -> None:
            self.started = time.perf_counter()
            # multiples of the period, a resumed run's included (it resumes between two)
            self.next_eval = _next_multiple(self.env_steps, self.eval_every) if self.eval_every else None
            self.next_checkpoint = (_next_multiple(self.env_steps, self.checkpoint_every) if self.checkpoint_every
                                    else None)

        def _on_step(self) -> bool:
            self.env_steps += sum(int(info.get("decision_steps", 1)) for info in self.locals["infos"])
            if self.done:
                return False  # the budget ran out in the last rollout, which PPO has now learnt from
            if self.next_checkpoint is not None and self.env_steps >= self.next_checkpoint:
                _save_checkpoint(self.model, os.path.join(self.out, "checkpoint.pt"), self.env_steps, self.meta)
                self.next_checkpoint = _next_multiple(self.env_steps, self.checkpoint_every)
            if self.next_eval is not None and self.env_steps >= self.next_eval:
                self._evaluate()
                self.next_eval = _next_multiple(self.env_steps, self.eval_every)
            return True

        def _on_rollout_end(self) -> None:
            self.logger.record("time/env_steps", self.env_steps)
            self.done = self.env_steps >= self.timesteps or (
                self.seconds is not None and time.perf_counter() - self.started >= self.seconds)

        def _evaluate(self) -> None:
            path = os.path.join(self.out, "eval.csv")
            rows = []
            for layout, seeds in EVAL_SEEDS.items():
                for seed in seeds:
                    coverage = rollout_coverage(self.model.policy, self.env_kwargs, layout, seed, self.max_steps,
                                                self.meta["actions"], self.meta.get("policy_keys"),
                                                self.meta.get("goal"))
                    rows.append({"timesteps": self.env_steps, "layout": layout, "seed": seed,
                                 "coverage": coverage})
            new = not os.path.isfile(path)
            with open(path, "a", newline="", encoding="utf-8") as fh:
                writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
                if new:
                    writer.writeheader()
                writer.writerows(rows)
            for row in rows:
                self.logger.record(f"eval/coverage_{row['layout']}_{row['seed']}", row["coverage"])
            # Model selection on the held-out validation seeds (as SB3's EvalCallback keeps its
            # best model): the final evaluation uses other seeds still.
            mean = float(np.mean([np.mean([row["coverage"] for row in rows if row["layout"] == layout])
                                  for layout in EVAL_SEEDS]))
            best = os.path.join(self.out, "best_model.pt")
            if mean > _best_so_far(best):
                save_policy(self.model.policy, best, {**self.meta, "selected_at": self.env_steps,
                                                      "validation_coverage": mean,
                                                      "selected_after_seconds": time.perf_counter() - self.started})

    return Callback(*args)


def _next_multiple(steps: int, every: int) -> int:
    """The first multiple of ``every`` above ``steps`` (one PPO step can pass several)."""
    return (steps // every + 1) * every


def _best_so_far(path: str) -> float:
    """The validation coverage of the best model saved at ``path`` (-1 when there is none)."""
    try:
        return float((_read_json(path[:-3] + ".json") or {})["validation_coverage"])
    except (KeyError, TypeError, ValueError):
        return -1.0


def rollout_coverage(policy, env_kwargs: dict, layout: str, seed: int, max_steps: int, actions: str = "wheels",
                     policy_keys=None, goal: dict | None = None) -> float:
    """Final coverage of one deterministic episode of ``policy`` (an SB3 policy)."""
    env = make_env(env_kwargs, actions, policy_keys, goal, layout=layout, max_episode_steps=max_steps)
    obs, info = env.reset(seed=seed)
    for _ in range(max_steps):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    env.close()
    return float(info["coverage"])


def learning_curve(out: str) -> str | None:
    """``out/learning_curve.png``: training episodes' final coverage (monitor files, a moving
    mean), the held-out evaluation coverage (``eval.csv``) and the step of the best model against
    training steps."""
    from agents.results_io import save_figure

    episodes = _monitor_episodes(os.path.join(out, "monitor"))
    evals = _read_csv(os.path.join(out, "eval.csv"))
    if not episodes and not evals:
        return None

    def draw(ax):
        if episodes:
            steps = np.cumsum([e["l"] for e in episodes])
            coverage = np.array([e["coverage"] for e in episodes])
            window = max(1, min(20, len(coverage) // 5))
            mean = np.convolve(coverage, np.ones(window) / window, mode="valid")
            ax.plot(steps[window - 1:], mean, color="0.5", label=f"training episodes (random buildings, mean of {window})")
        for layout, color in (("office", "tab:blue"), ("random", "tab:orange")):
            rows = [r for r in evals if r["layout"] == layout]
            if rows:
                ts = sorted({int(r["timesteps"]) for r in rows})
                ax.plot(ts, [np.mean([float(r["coverage"]) for r in rows if int(r["timesteps"]) == t]) for t in ts],
                        "o-", color=color, label=f"validation seeds, {layout} (deterministic policy)")
        best = _read_json(os.path.join(out, "best_model.json"))
        if best and "selected_at" in best:
            ax.axvline(best["selected_at"], color="0.3", ls=":", lw=1, label="best on validation (best_model.pt)")
        ax.set_xlabel("training steps")
        ax.set_ylabel("coverage at episode end")
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)

    path = os.path.join(out, "learning_curve.png")
    save_figure(path, draw)
    return path


def _monitor_episodes(folder: str) -> list[dict]:
    """Every episode of every SB3 monitor file in ``folder``, ordered by wall-clock end time."""
    if not os.path.isdir(folder):
        return []
    rows = []
    for name in sorted(os.listdir(folder)):
        if name.endswith(".monitor.csv"):
            with open(os.path.join(folder, name), encoding="utf-8") as fh:
                lines = fh.readlines()
            # Each run (a resume appends) writes a '#{"t_start": ...}' header; t counts from it.
            t_start = 0.0
            for line in lines:
                if line.startswith("#"):
                    t_start = float((_json_or_none(line[1:]) or {}).get("t_start", t_start))
                    continue
                if line.startswith("r,"):
                    header = line.strip().split(",")
                    continue
                values = dict(zip(header, line.strip().split(",")))
                try:
                    rows.append({"l": int(values["l"]), "t": t_start + float(values["t"]),
                                 "coverage": float(values["coverage"])})
                except (KeyError, ValueError):
                    continue  # a torn last line of a killed run
    return sorted(rows, key=lambda r: r["t"])


def _json_or_none(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return None


def _read_json(path: str) -> dict | None:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def _eval_rows(path: str) -> list[dict]:
    """The rows of a run's ``eval.csv`` (``timesteps`` as int), or a ``ValueError`` naming the
    file and line of one that is not such a row."""
    try:
        rows = _read_csv(path)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path}: not a CSV file of evaluations ({exc})") from None
    for line, row in enumerate(rows, start=2):
        try:
            row["timesteps"] = int(row["timesteps"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{path}:{line}: timesteps {row.get('timesteps')!r} is not an integer") from None
    return rows


def _read_csv(path: str) -> list[dict]:
    if not os.path.isfile(path):
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def saved_goal_settings(meta: dict) -> dict:
    """The goal settings a saved model (its JSON ``meta``) was trained with: what it records,
    and for what it does not the settings before each key existed (point goals, ``candidates``
    0; the reached cell, ``target`` "point")."""
    goal = meta.get("goal") if isinstance(meta.get("goal"), dict) else {}
    return {**GOAL_SETTINGS, "target": "point", "candidates": 0, **goal}


def _policy_space(space):
    """The observation space SB3's policy sees: image boxes channels-first (``VecTransposeImage``)."""
    from gymnasium import spaces
    from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
    from stable_baselines3.common.vec_env import VecTransposeImage

    if isinstance(space, spaces.Dict):
        return spaces.Dict({key: _policy_space(sub) for key, sub in space.spaces.items()})
    if is_image_space(space) and not is_image_space_channels_first(space):
        return VecTransposeImage.transpose_space(space)
    return space


# A model's settings file is a few kilobytes; its network a few layers of at most this width.
MAX_SETTINGS_BYTES = 1 << 20
MAX_LAYERS, MAX_WIDTH = 8, 4096


def _model_settings(meta_path: str) -> tuple[dict, dict, str, dict]:
    """(meta, env keywords, policy type, policy keywords) of a saved model's JSON, checked: a
    ``ValueError`` (or ``KeyError``, ``TypeError``) for a file that is not one ``save_policy``
    writes, before any of it builds an environment or a network."""
    if os.path.getsize(meta_path) > MAX_SETTINGS_BYTES:
        raise ValueError(f"more than {MAX_SETTINGS_BYTES} bytes")
    with open(meta_path, encoding="utf-8") as fh:
        meta = json.load(fh)
    if not isinstance(meta, dict) or not isinstance(meta.get("env_kwargs"), dict):
        raise ValueError("it needs a JSON object with an env_kwargs object")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["env_kwargs"].items()}
    keys = kwargs.get("observation_keys")
    if not isinstance(keys, tuple) or not keys or not all(isinstance(k, str) for k in keys):
        raise ValueError("env_kwargs observation_keys must be a list of key names")
    if "policy_keys" in meta and (not isinstance(meta["policy_keys"], list)
                                  or not all(isinstance(k, str) for k in meta["policy_keys"])):
        raise ValueError("policy_keys must be a list of key names")
    policy_type = meta.get("policy_type", "mlp")
    policy_kwargs = meta.get("policy_kwargs", {})
    if not isinstance(policy_kwargs, dict) or set(policy_kwargs) - {"net_arch", "log_std_init"}:
        raise ValueError("policy_kwargs must be an object of net_arch and log_std_init")
    arch = policy_kwargs.get("net_arch", [])
    layers = list(arch.values()) if isinstance(arch, dict) else [arch]
    if (isinstance(arch, dict) and set(arch) - {"pi", "vf"}) or not all(
            isinstance(layer, list) and len(layer) <= MAX_LAYERS
            and all(isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_WIDTH for w in layer)
            for layer in layers):
        raise ValueError(f"net_arch must be lists (pi, vf) of at most {MAX_LAYERS} layer widths in [1, {MAX_WIDTH}]")
    log_std = policy_kwargs.get("log_std_init", 0.0)
    if isinstance(log_std, bool) or not isinstance(log_std, (int, float)) or not math.isfinite(log_std):
        raise ValueError("log_std_init must be a finite number")
    return meta, kwargs, policy_type, policy_kwargs


class PPOPolicy:
    """A saved PPO model as a policy with the scripted policies' interface.

    ``path``: ``ppo_model.pt`` (or the path without suffix) with its ``.json``; the network is
    rebuilt from the JSON and filled from the weights-only file. A legacy ``.zip`` (an SB3 pickle)
    needs ``trust_pickle=True``.
    """

    def __init__(self, path: str, trust_pickle: bool = False):
        _require_sb3()
        import gymnasium as gym
        import torch

        stem = path[:-3] if path.endswith(".pt") else path[:-4] if path.endswith(".zip") else path
        meta_path = stem + ".json"
        if not os.path.isfile(meta_path) or not (os.path.isfile(stem + ".pt") or os.path.isfile(stem + ".zip")):
            raise ValueError(f"ppo:{path}: no saved model (expected {stem}.pt and {meta_path})")
        try:
            meta, kwargs, policy_type, policy_kwargs = _model_settings(meta_path)
        except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, RecursionError) as exc:
            raise ValueError(f"ppo:{path}: {meta_path} is not a model's settings file "
                             f"({type(exc).__name__}: {str(exc)[:300]})") from None
        self.env_kwargs = kwargs
        self.meta = meta
        self.actions = meta.get("actions", "wheels")
        if self.actions not in ACTION_MODES:
            raise ValueError(f"ppo:{path}: {meta_path} gives actions={self.actions!r}; this version knows {ACTION_MODES}")
        self.policy_keys = tuple(meta.get("policy_keys", ())) or None
        self.follower = None
        if self.actions == "goal":
            from agents.goal_actions import GoalFollower

            if self.policy_keys is None:
                raise ValueError(f"ppo:{path}: {meta_path} has goal actions but no policy_keys")
            settings = saved_goal_settings(meta)
            try:
                self.follower = GoalFollower(reach=settings["reach"], decision_steps=settings["decision_steps"],
                                             target=settings["target"], candidates=settings["candidates"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"ppo:{path}: {meta_path} has no valid goal settings ({exc!r})") from None
        keys = list(kwargs["observation_keys"])
        if policy_type == "mlp" and meta.get("observation_order", keys) != sorted(keys):
            # Flat vectors follow the space's sorted key order; a model that learned another order
            # would read permuted inputs without any error.
            raise ValueError(f"ppo:{path}: this flat model was trained on the keys in the order {keys}, the "
                             f"environment flattens them as {sorted(keys)}; retrain it")
        if os.path.isfile(stem + ".pt") and not path.endswith(".zip"):
            env = make_env(kwargs, self.actions, self.policy_keys, saved_goal_settings(meta) if self.follower else None)
            space, action_space = env.observation_space, env.action_space
            env.close()
            self.policy = _policy_class(policy_type if policy_type in POLICY_TYPES else "mlp")(
                _policy_space(space), action_space, lambda _: 0.0, **policy_kwargs)
            try:
                state = torch.load(stem + ".pt", weights_only=True, map_location="cpu")
                self.policy.load_state_dict(state)
            except Exception as exc:  # a torn, foreign or mismatched file: say which
                raise ValueError(f"ppo:{path}: {stem}.pt does not hold this model's weights ({exc})") from None
            self.policy.set_training_mode(False)
        else:
            if not trust_pickle:
                raise ValueError(f"ppo:{path}: {stem}.zip is a pickled SB3 model, and loading a pickle runs any code "
                                 "inside it; pass --trust-pickle only for a file you trust")
            from stable_baselines3 import PPO

            self.policy = PPO.load(stem + ".zip", device="cpu").policy

    def check_observation_space(self, space) -> None:
        """ValueError unless ``space`` (an environment's) gives what this model was trained on."""
        if self.policy_keys is not None:
            from gymnasium import spaces

            if not isinstance(space, spaces.Dict) or any(k not in space.spaces for k in self.env_kwargs["observation_keys"]):
                raise ValueError(f"the environment's observation space {space} lacks keys of {self.env_kwargs['observation_keys']}")
            space = spaces.Dict({k: space.spaces[k] for k in self.policy_keys})
            if self.follower is not None and self.follower.candidates:
                from agents.goal_actions import CANDIDATES_KEY, candidates_space

                space = spaces.Dict({**space.spaces, CANDIDATES_KEY: candidates_space(self.follower.candidates)})
        if _policy_space(space) != self.policy.observation_space:
            raise ValueError(f"the environment's observation space {space} is not the model's "
                             f"{self.policy.observation_space} (a setting such as local_map_size, local_map_scales, "
                             "local_map_frontiers or camera_shape differs)")

    def reset(self, seed: int | None = None) -> None:
        if self.follower is not None:
            self.follower.reset(seed)

    def act(self, observation, info: dict) -> np.ndarray:
        """The model's action; with goal actions, the goal follower's wheel command, the model
        choosing a new goal whenever a decision ends (as ``GoalActions`` does)."""
        if self.follower is None:
            action, _ = self.policy.predict(observation, deterministic=True)
            return np.asarray(action, dtype=np.float32)
        from agents.goal_actions import policy_observation

        self.follower.observe(observation, info)
        if self.follower.needs_goal:
            goal, _ = self.policy.predict(policy_observation(observation, self.policy_keys, self.follower),
                                          deterministic=True)
            self.follower.set_goal(goal)
        return self.follower.act(info)
