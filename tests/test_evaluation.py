"""The evaluation runner (resume, backends, bad arguments) and the PPO baseline."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agents.cli import main
from agents.evaluation import parse_seeds

FAST = ["--config", "slam=odometry,camera_shape=[36,64]", "--max-steps", "60"]


def _rows(path):
    return [json.loads(line) for line in open(path)]


def _comparable(row):
    return {k: v for k, v in row.items() if k != "steps_per_second"}


def test_eval_writes_one_line_per_episode_with_the_required_fields(tmp_path):
    out = tmp_path / "ev"
    assert main(["eval", "--policy", "random,frontier", "--layout", "office,random", "--seeds", "0-1",
                 "--workers", "2", "--out", str(out)] + FAST) == 0
    rows = _rows(out / "episodes.jsonl")
    assert len(rows) == 2 * 2 * 2
    for row in rows:
        for key in ("policy", "layout", "seed", "config", "coverage", "final_map_error", "collisions"):
            assert key in row
        assert 0.0 < row["coverage"] <= 1.0
    assert "| frontier | office |" in (out / "summary.md").read_text()


def test_interrupted_eval_resumes_without_repeating(tmp_path):
    out = tmp_path / "ev"
    cmd = [sys.executable, "-m", "agents", "eval", "--policy", "random", "--seeds", "0-19", "--workers", "1",
           "--out", str(out)] + FAST
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stream = out / "episodes.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and (not stream.exists() or len(stream.read_text().splitlines()) < 2):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = _rows(stream)
    assert 2 <= len(before) < 20  # killed part way (20 episodes leave room on a loaded machine)
    assert main(["eval", "--policy", "random", "--seeds", "0-19", "--workers", "1", "--out", str(out)] + FAST) == 0
    after = _rows(stream)
    assert sorted(r["seed"] for r in after) == list(range(20))  # each episode exactly once
    assert [_comparable(r) for r in after[: len(before)]] == [_comparable(r) for r in before]
    # A finished episode rerun from scratch gives the same row (seeded), bar the wall clock.
    fresh = tmp_path / "fresh"
    main(["eval", "--policy", "random", "--seeds", "0", "--workers", "1", "--out", str(fresh)] + FAST)
    assert _comparable(_rows(fresh / "episodes.jsonl")[0]) == _comparable(next(r for r in after if r["seed"] == 0))


def test_local_and_ray_backends_agree(tmp_path):
    pytest.importorskip("ray")
    args = ["eval", "--policy", "random", "--seeds", "0-1", "--workers", "2"] + FAST
    assert main(args + ["--out", str(tmp_path / "local")]) == 0
    assert main(args + ["--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    key = lambda r: r["seed"]  # noqa: E731
    local = sorted(map(_comparable, _rows(tmp_path / "local" / "episodes.jsonl")), key=key)
    ray_rows = sorted(map(_comparable, _rows(tmp_path / "ray" / "episodes.jsonl")), key=key)
    assert local == ray_rows


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--policy", "teleporter"], "unknown policy"),
        (["--layout", "castle"], "unknown layout"),
        (["--seeds", "3-1"], "seeds"),
        (["--seeds", "a-b"], "seeds"),
        (["--config", "slam=fastslam"], "slam"),
        (["--policy", "ppo:/nonexistent/model"], "no saved model"),
        (["--policy", ","], "--policy names nothing"),
        (["--layout", ""], "--layout names nothing"),
    ],
)
def test_bad_eval_arguments_are_clear_errors(argv, message, tmp_path):
    with pytest.raises(SystemExit, match=message):
        main(["eval", "--out", str(tmp_path)] + argv)


def test_a_layout_file_that_is_no_layout_is_refused_before_any_episode(tmp_path):
    (tmp_path / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(SystemExit, match="passwd:1: unknown statement"):
        main(["eval", "--out", str(tmp_path / "out"), "--layout", str(tmp_path / "passwd")])
    assert not (tmp_path / "out").exists()


def test_seed_ranges():
    assert parse_seeds("0-3") == [0, 1, 2, 3] and parse_seeds("2,5") == [2, 5] and parse_seeds("7") == [7]


@pytest.mark.parametrize("actions,goal", [("goal", {"target": "frontier", "candidates": 0}),
                                          ("goal", {"candidates": 4}), ("wheels", {})])
def test_training_on_spawned_environments_from_the_command_line(tmp_path, actions, goal):
    """``slam-gym train --envs 2``: the workers are spawned processes that import nothing of the
    parent's, so the environment id (and the goal-actions wrapper) must load there. With frontier
    choices, the saved model acts the same episode step by step (``slam-gym eval``) as decision by
    decision (the training wrapper, validation)."""
    pytest.importorskip("stable_baselines3")
    import subprocess
    import sys

    flags = {"target": "--goal-target", "candidates": "--goal-candidates"}
    done = subprocess.run([sys.executable, "-m", "agents", "train", "--timesteps", "256", "--envs", "2",
                           "--max-steps", "64", "--config", "slam=odometry,camera_shape=[36,64]",
                           "--actions", actions, "--rollout-steps", "8", "--out", str(tmp_path)]
                          + [arg for key, value in goal.items() for arg in (flags[key], str(value))],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "ppo_model.pt").is_file() and (tmp_path / "ppo_model.json").is_file()
    settings = json.loads((tmp_path / "ppo_model.json").read_text())
    assert settings["actions"] == actions and settings["env_steps"] >= 256
    for key, value in goal.items():
        assert settings["goal"][key] == value
    if goal.get("candidates") == 0:
        # A goal model saved before frontier choices existed has no "candidates" key: point goals.
        from agents.rl import PPOPolicy

        del settings["goal"]["candidates"]
        (tmp_path / "ppo_model.json").write_text(json.dumps(settings))
        policy = PPOPolicy(str(tmp_path / "ppo_model.pt"))
        assert policy.follower.candidates == 0 and policy.policy.action_space.shape == (2,)
    if goal.get("candidates"):
        from agents.evaluation import run_episode
        from agents.rl import PPOPolicy, rollout_coverage

        policy = PPOPolicy(str(tmp_path / "ppo_model.pt"))
        assert policy.follower.candidates == 4 and policy.policy.action_space.n == 4
        stepwise = run_episode(f"ppo:{tmp_path / 'ppo_model.pt'}", "random", 7, {}, max_steps=200)[0]["coverage"]
        assert stepwise > 0.02
        assert stepwise == rollout_coverage(policy.policy, policy.env_kwargs, "random", 7, 200, "goal",
                                            policy.policy_keys, policy.meta["goal"])


def test_short_ppo_training_saves_a_model_that_loads_and_acts(tmp_path):
    """The recipe end to end at smoke size: local-map CNN, held-out evaluation, checkpoint,
    learning curve, resume, then the weights-only model loads and acts in ``slam-gym eval``."""
    pytest.importorskip("stable_baselines3")
    from agents.rl import EVAL_SEEDS, GOAL_SETTINGS, PPOPolicy

    out = tmp_path / "ppo"
    fast = ["--envs", "1", "--max-steps", "64", "--config", "slam=odometry,camera_shape=[36,64],layout=random",
            "--eval-every", "512", "--checkpoint-every", "512", "--rollout-steps", "8", "--out", str(out)]
    assert main(["train", "--timesteps", "512"] + fast) == 0
    assert not [p for p in os.listdir(out) if p.startswith(".")]  # no half-written temp file
    for name in ("ppo_model.pt", "ppo_model.json", "best_model.pt", "checkpoint.pt", "eval.csv", "progress.csv",
                 "learning_curve.png"):
        assert (out / name).is_file(), name
    evaluated = (out / "eval.csv").read_text().splitlines()
    rows_per_evaluation = sum(len(seeds) for seeds in EVAL_SEEDS.values())  # office and random buildings
    assert evaluated[0] == "timesteps,layout,seed,coverage" and len(evaluated) == 1 + rows_per_evaluation
    # the run ends at the first update past its budget: one evaluation, at 512 steps or just past
    best = json.loads((out / "best_model.json").read_text())
    assert 512 <= best["selected_at"] < 1024
    # the selection score weighs the two layouts alike, however many seeds each has
    rows = [line.split(",") for line in evaluated[1:]]
    by_layout = {layout: [float(r[3]) for r in rows if r[1] == layout] for layout in EVAL_SEEDS}
    assert best["validation_coverage"] == pytest.approx(np.mean([np.mean(v) for v in by_layout.values()]))
    assert best["validation_seeds"] == {layout: list(seeds) for layout, seeds in EVAL_SEEDS.items()}
    assert main(["train", "--timesteps", "1024", "--resume"] + fast) == 0  # continues to 1024 in all
    assert json.loads((out / "ppo_model.json").read_text())["timesteps"] == 1024
    assert len((out / "eval.csv").read_text().splitlines()) == 1 + 2 * rows_per_evaluation
    assert len(list(out.glob("progress-to-*.csv"))) == 1  # the first run's log, which SB3 would truncate
    from agents.rl import _monitor_episodes

    ends = [e["t"] for e in _monitor_episodes(str(out / "monitor"))]
    assert len(ends) >= 16 and ends == sorted(ends)
    policy = PPOPolicy(str(out / "ppo_model.pt"))
    import gymnasium as gym

    env = gym.make("ScoutSLAM-v0", **policy.env_kwargs)
    obs, info = env.reset(seed=0)
    assert "local_map" in obs
    action = policy.act(obs, info)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    assert main(["eval", "--policy", f"ppo:{out / 'ppo_model.pt'}", "--seeds", "0", "--workers", "1",
                 "--out", str(tmp_path / "ev")] + FAST) == 0
    # The model acting step by step (``slam-gym eval``) and decision by decision (the training
    # wrapper, validation) drive the same episode.
    from agents.evaluation import run_episode
    from agents.rl import rollout_coverage

    assert policy.actions == "goal" and policy.follower.candidates == GOAL_SETTINGS["candidates"] > 0
    stepwise = run_episode(f"ppo:{out / 'ppo_model.pt'}", "random", 7, {}, max_steps=64)[0]["coverage"]
    assert stepwise == rollout_coverage(policy.policy, policy.env_kwargs, "random", 7, 64, "goal", policy.policy_keys,
                                        policy.meta["goal"])


class _Payload:
    """Pickles to a call that creates a file: what a crafted model file can do to a pickle loader."""

    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_loading_a_model_never_runs_code_from_it(tmp_path):
    """A crafted ``ppo_model.pt`` (a pickle that opens a file when loaded) is refused by the
    weights-only loader; a pickled ``.zip`` needs ``--trust-pickle``."""
    pytest.importorskip("stable_baselines3")
    import pickle

    from agents.rl import PPOPolicy

    target = tmp_path / "pwned"
    settings = {"env_kwargs": {"observation_keys": ["odometry", "pose_estimate"], "flatten_observation": True,
                               "slam": "odometry"}, "policy_type": "mlp"}
    (tmp_path / "m.json").write_text(json.dumps(settings))
    with open(tmp_path / "m.pt", "wb") as fh:
        pickle.dump({"policy": _Payload(str(target))}, fh)
    with pytest.raises(ValueError, match="does not hold this model's weights"):
        PPOPolicy(str(tmp_path / "m.pt"))
    assert not target.exists()
    (tmp_path / "z.json").write_text(json.dumps(settings))
    (tmp_path / "z.zip").write_bytes(b"PK")
    with pytest.raises(ValueError, match="trust-pickle"):
        PPOPolicy(str(tmp_path / "z.zip"))
    with pytest.raises(SystemExit, match="trust-pickle"):
        main(["eval", "--policy", f"ppo:{tmp_path / 'z.zip'}", "--out", str(tmp_path / "ev")])
    # A flat model that learned its keys in another order than the environment flattens them.
    (tmp_path / "old.json").write_text(json.dumps({**settings, "env_kwargs": {
        **settings["env_kwargs"], "observation_keys": ["pose_estimate", "odometry"]}}))
    (tmp_path / "old.pt").write_bytes(b"")
    with pytest.raises(ValueError, match="retrain"):
        PPOPolicy(str(tmp_path / "old.pt"))


def test_exploration_speed_is_measured_against_the_frontier_explorer_on_the_same_episode():
    from agents.evaluation import CURVE_STRIDE, markdown_table, summarize

    def row(policy, seed, curve):
        return {"policy": policy, "layout": "office", "seed": seed, "config": {}, "max_steps": 100,
                "coverage": curve[-1], "coverage_curve": curve, "area_seen_m2": 1.0, "path_length_m": 2.0,
                "final_map_error": 0.0, "mean_map_error": 0.0, "final_pose_error": 0.0, "collisions": 0,
                "relocations": 0, "false_associations": 0, "steps_per_second": 1.0}

    rows = [row("frontier", 0, [0.0, 0.1, 0.2, 0.4]), row("frontier", 1, [0.0, 0.2, 0.2, 0.2]),
            row("random", 0, [0.0, 0.05, 0.2, 0.3]), row("random", 1, [0.0, 0.0, 0.1, 0.15])]
    by_policy = {s["policy"]: s for s in summarize(rows)}
    walk = by_policy["random"]
    assert walk["reference"] == "frontier"
    # seed 0: 50% of 0.4 = 0.2 at point 2; seed 1: 50% of 0.2 = 0.1 at point 2.
    assert walk["steps_to_50"] == 2 * CURVE_STRIDE and walk["reached_50"] == 1.0
    # 90%: seed 0 needs 0.36 (never), seed 1 needs 0.18 (never: 0.15 at the end).
    assert walk["steps_to_90"] is None and walk["reached_90"] == 0.0
    assert by_policy["frontier"]["steps_to_90"] == (3 + 1) / 2 * CURVE_STRIDE
    assert "never" in markdown_table(summarize(rows))
    alone = summarize(rows[2:])[0]  # no frontier run: the reachable floor is the reference
    assert alone["reference"] == "floor" and alone["steps_to_50"] is None




def test_the_shipped_baseline_loads_and_explores_more_than_the_random_walk():
    """``agents/models/ppo_exploration.pt`` (weights only) rebuilds from its JSON and, in the
    office (never a training building), covers clearly more than the random walk."""
    pytest.importorskip("stable_baselines3")
    from agents.evaluation import run_episode
    from agents.rl import BASELINE_MODEL

    settings = json.loads(open(BASELINE_MODEL[:-3] + ".json").read())
    assert settings["env_kwargs"]["observation_keys"][0] == "local_map"
    assert os.path.getsize(BASELINE_MODEL) < 5e6
    ppo = run_episode(f"ppo:{BASELINE_MODEL}", "office", 100_007, {}, max_steps=600)[0]
    walk = run_episode("random", "office", 100_007, {}, max_steps=600)[0]
    assert ppo["coverage"] > 1.2 * walk["coverage"], (ppo["coverage"], walk["coverage"])


def _quick_training(out, timesteps: int, rollout_steps: int) -> list[str]:
    """``slam-gym train`` arguments for a one-environment run of a few seconds."""
    return ["train", "--timesteps", str(timesteps), "--envs", "1", "--max-steps", "64", "--eval-every", "0",
            "--checkpoint-every", "0", "--config", "slam=odometry,camera_shape=[36,64]",
            "--rollout-steps", str(rollout_steps), "--out", str(out)]


def test_a_wall_clock_budget_ends_training_and_saves(tmp_path):
    """``--minutes``: the run stops once the budget has passed, far short of ``--timesteps``, and
    saves its model as at the end; a budget that is not a positive number is refused by name."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    args = _quick_training(out, 1_000_000, 8)
    assert main(args + ["--minutes", "0.02"]) == 0
    settings = json.loads((out / "ppo_model.json").read_text())
    assert settings["minutes"] == 0.02 and 0 < settings["env_steps"] < 1_000_000
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit, match="minutes"):
            main(args + ["--minutes", bad])


@pytest.mark.parametrize("change, needle", [
    ({"env_kwargs": 5}, "env_kwargs object"),
    ({"env_kwargs": {"slam": "odometry"}}, "observation_keys"),
    ({"policy_keys": 5}, "policy_keys"),
    ({"policy_kwargs": [1]}, "policy_kwargs"),
    ({"policy_kwargs": {"bogus": 1}}, "policy_kwargs"),
    ({"policy_kwargs": {"net_arch": {"pi": [200000, 200000]}}}, "net_arch"),
    ({"policy_kwargs": {"log_std_init": "x"}}, "log_std_init"),
])
def test_a_hostile_model_settings_file_is_refused_before_it_builds_anything(tmp_path, change, needle):
    pytest.importorskip("stable_baselines3")
    from agents.rl import PPOPolicy

    settings = {"env_kwargs": {"observation_keys": ["odometry", "pose_estimate"], "flatten_observation": True,
                               "slam": "odometry"}, "policy_type": "mlp", **change}
    (tmp_path / "m.json").write_text(json.dumps(settings))
    (tmp_path / "m.pt").write_bytes(b"")
    with pytest.raises(ValueError, match=f"m.json is not a model's settings file.*{needle}"):
        PPOPolicy(str(tmp_path / "m.pt"))
    (tmp_path / "m.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="m.json is not a model's settings file"):
        PPOPolicy(str(tmp_path / "m.pt"))


def test_training_refuses_bad_arguments_before_it_touches_an_earlier_run(tmp_path):
    """A bad seed, environment count or rollout length, or an unreadable checkpoint, is refused
    with the earlier run's best model and evaluations still in place."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    out.mkdir()
    for name in ("best_model.pt", "best_model.json", "eval.csv"):
        (out / name).write_text("kept")
    base = ["train", "--timesteps", "10", "--envs", "1", "--out", str(out)]
    for argv, needle in ((["--seed", "-1"], None), (["--envs", "1000"], "n_envs=1000"),
                         (["--rollout-steps", "1000000000"], "rollout_steps"),
                         (["--config", "max_episode_steps=5"], "is set by the trainer")):
        with pytest.raises(SystemExit) as err:
            main(base + argv)
        assert needle is None or needle in str(err.value)
    (out / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(SystemExit, match="checkpoint.pt is not a checkpoint of this trainer"):
        main(base + ["--resume"])
    assert all((out / name).read_text() == "kept" for name in ("best_model.pt", "best_model.json", "eval.csv"))
    (tmp_path / "afile").write_text("")
    with pytest.raises(SystemExit, match="cannot write the run there"):
        main(["train", "--timesteps", "10", "--envs", "1", "--out", str(tmp_path / "afile")])


def test_resuming_needs_the_action_mode_the_checkpoint_was_trained_with(tmp_path):
    """A wheel-speed checkpoint and a goal network have the same shapes; resuming one as the other
    would go on silently, so it is refused by name."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo"
    args = _quick_training(out, 256, 64)
    assert main(args + ["--actions", "wheels"]) == 0
    with pytest.raises(SystemExit, match="--actions wheels"):
        main(args + ["--resume", "--timesteps", "512"])
    assert main(args + ["--resume", "--timesteps", "512", "--actions", "wheels"]) == 0
    assert json.loads((out / "ppo_model.json").read_text())["env_steps"] == 512
    goals = tmp_path / "goals"
    args = _quick_training(goals, 64, 4)
    assert main(args + ["--goal-candidates", "0"]) == 0  # point goals
    with pytest.raises(SystemExit, match="--goal-candidates 0"):
        main(args + ["--resume", "--timesteps", "128"])  # the recipe's frontier choices


def test_unknown_or_bad_goal_settings_are_refused_before_training(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents import rl

    with pytest.raises(ValueError, match="goal settings"):
        rl.train(64, 0, str(tmp_path / "a"), n_envs=1, goal={"radius": 2.0})
    with pytest.raises(ValueError, match="target"):
        rl.train(64, 0, str(tmp_path / "b"), n_envs=1, goal={"target": "nearest"})
    with pytest.raises(ValueError, match="applies to point goals"):  # frontier choices need no target
        rl.train(64, 0, str(tmp_path / "c"), n_envs=1, goal={"target": "frontier", "candidates": 4})
    with pytest.raises(ValueError, match="apply to goal actions"):
        rl.train(64, 0, str(tmp_path / "d"), n_envs=1, actions="wheels", goal={"candidates": 4})
    assert not any((tmp_path / name).exists() for name in "abcd")


def test_config_values_parse_as_json_or_python_literals():
    from agents.evaluation import parse_config

    text = "local_map_frontiers=True,slam=None,flatten_observation=false,camera_shape=[36,64],layout=random"
    assert parse_config(text) == {
        "local_map_frontiers": True, "slam": None, "flatten_observation": False, "camera_shape": (36, 64),
        "layout": "random"}
    # commas inside an object or a quoted string separate nothing
    text = 'slam_config={"relocation": {"archive": 0}, "kidnap": {"recovery_sigma": null}},layout="a,b"'
    assert parse_config(text) == {"slam_config": {"relocation": {"archive": 0}, "kidnap": {"recovery_sigma": None}},
                                  "layout": "a,b"}
    # an apostrophe in a plain value is a character; an escaped backslash ends a JSON string
    assert parse_config("layout=/data/Bob's maps/x.layout,slam=ekf") == {"layout": "/data/Bob's maps/x.layout",
                                                                          "slam": "ekf"}
    assert parse_config('slam_config={"p": "a\\\\"},clutter_rate=0.5') == {"slam_config": {"p": "a\\"},
                                                                           "clutter_rate": 0.5}


def test_demo_and_noise_sweep_refuse_a_bad_out_or_seed_in_one_line(tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    with pytest.raises(SystemExit, match="afile: cannot write results there"):
        main(["demo", "--steps", "3", "--slam", "odometry", "--out", str(tmp_path / "afile")])
    for argv in (["demo", "--steps", "3", "--seed", "-1"], ["noise-sweep", "--paths", "1", "--seed", "-1"]):
        with pytest.raises(SystemExit):
            main(argv)
        assert "--seed: must be a non-negative integer" in capsys.readouterr().err


def test_noise_sweep_levels_and_goal_candidates_are_bounded():
    from agents.goal_actions import GoalFollower

    for levels in ("1-1000000000000", "10-120:0", "10-120:-5"):
        with pytest.raises(SystemExit, match="--levels"):
            main(["noise-sweep", "--paths", "1", "--levels", levels])
    with pytest.raises(ValueError, match="candidates=1000 must lie in"):
        GoalFollower(candidates=1000)
