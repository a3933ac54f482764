"""The feature CML outside the regime it was tuned in: a matrix of sensors, odometry, clutter,
drivers and data association, with a model-mismatch row and kidnaps seen through a narrow camera.

Each episode is simulated once and recorded as a SLAM trace (``slam_gym.slam_trace``); the filter
is then replayed on it with each association (``known``, ``jcbb``, ``nn``) and, for the mismatch
row, assuming 0.5x and 2x the simulator's true sensor and encoder noise (SD). The drivers do not
read the SLAM's estimate (the plan follower steers on the true pose), so a replay is exactly the
live run with that setting (``tests/test_slam_trace.py``).

Matrix: fov {68, 360} deg x encoder noise {30, 120} deg/s x clutter {0, 1} spurious detections a
scan x driver {plan, random, wall_pusher} x association, on the office and on random buildings,
``--seeds`` episodes of ``--steps`` steps each (``feature_distinctiveness="normal"``). Per cell,
the median over seeds of: final map error (m), duplicates (share of mapped features whose true
feature was already mapped, %), wrong pairings (% of pairings), median and 90th-percentile pose
NEES, the same two of the invariant NEES (``metrics.invariant_nees``: the NEES of the error the
right-invariant filter's Gaussian describes, which stays chi-square under a large heading error;
shown, judged by no target); and the sums over seeds of losses of track and relocations (none is
right: nothing kidnaps these episodes). Then the targets of issue 12: JCBB map error at most 1.5x
the known-association one; duplicates under 10% and wrong pairings under 2% (jcbb and nn); no
relocation; mismatch map error at most 2x the matched one; kidnaps at fov 68 detected within 30
steps, and the loss ending at the right place, whether by a relocation or by resuming: within 0.5 m
and 0.3 rad of the true pose, or where the next 20 steps (until another loss) pair at least 3
observations with features mapped before the kidnap, at most 10% of them wrongly (where an earlier
failure left that part of the map off, the place the map holds is the right one; the distance to
the true pose is printed beside the verdict); and on every seed of the wall pusher with known ids
(no clutter) median pose NEES inside the 3-dof 95% band [0.22, 9.35], at most 10% of steps above it
and pose error under 0.5 m.

    python benchmarks/cml_stress.py [--seeds 3] [--steps 2000] [--workers 2] [--out DIR]
                                    [--variant NAME=JSON ...]

A ``--variant`` replays every episode once more with JCBB and the given ``FeatureSLAMConfig``
settings laid over the recorded ones (``slam.config.overlay_settings``), e.g.
``--variant delayed='{"candidates": {"new_sightings": 2}}'``: its rows (association
``jcbb+NAME``) and its kidnap lines are shown beside the defaults' and judged by no target.

Drivers: ``plan`` follows the office's corridor loop (``agents.routes.CORRIDOR_LOOP``) or, in a
random building, its corridor end to end; ``random`` is ``agents.policies.RandomWalk``;
``wall_pusher`` is ``agents.policies.WallPusher`` (never backs off a wall).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import tempfile
import time
from multiprocessing import get_context

import numpy as np

FOVS = (68, 360)
NOISES = (30, 120)
CLUTTERS = (0, 1)
DRIVERS = ("plan", "random", "wall_pusher")
ASSOCIATIONS = ("known", "jcbb", "nn")
LAYOUTS = ("office", "random")
MISMATCH = (0.5, 2.0)


def _driver(name: str, env, seed: int):
    from agents.policies import PlanFollower, RandomWalk, WallPusher
    from agents.routes import CORRIDOR_LOOP

    if name == "random":
        return RandomWalk(seed=seed)
    if name == "wall_pusher":
        return WallPusher(seed=seed)
    layout = env.unwrapped.world.layout
    corridor = [r for r in layout.rooms if r.name == "corridor"]
    if layout.name == "office" or not corridor:
        return PlanFollower(CORRIDOR_LOOP, pose_source="truth")
    c = corridor[0]
    y = 0.5 * (c.y0 + c.y1)
    return PlanFollower([(c.x1 - 0.8, y), (c.x0 + 0.8, y)], pose_source="truth")


# A kidnap sets the robot down where it has been at least this many steps earlier (its map holds
# that place), at least KIDNAP_DISTANCE m away, at a pose whose scan held at least two features.
KIDNAP_AGE = 100
KIDNAP_DISTANCE = 3.0


def record(cell: dict, steps: int, directory: str, kidnap_at=()) -> tuple[str, list[int]]:
    """Simulate one episode and write its trace; returns the path and the steps kidnapped at.

    At each step of ``kidnap_at`` the robot is set down in a mapped place: a pose of its own
    route (with its heading, and the plan driver's next waypoint from there) drawn from the steps
    at least ``KIDNAP_AGE`` earlier, ``KIDNAP_DISTANCE`` m or more from where it is, whose scan
    saw at least two features; when none qualifies the step is skipped, with a line on stderr."""
    import gymnasium as gym

    import slam_gym  # noqa: F401
    from slam_gym.wrappers import RecordSLAMTrace

    name = "-".join(f"{k}{v}" for k, v in cell.items()) + (f"-kidnap{len(kidnap_at)}" if kidnap_at else "")
    env = gym.make("ScoutSLAM-v0", layout=cell["layout"], fov_deg=cell["fov"], encoder_noise_deg_s=cell["noise"],
                   clutter_rate=float(cell["clutter"]), feature_distinctiveness="normal", association="known",
                   max_episode_steps=steps, observation_keys=("pose_estimate", "ranges"))
    env = RecordSLAMTrace(env, directory, name_prefix=name)
    obs, info = env.reset(seed=cell["seed"])
    base = env.unwrapped
    policy = _driver(cell["driver"], env, cell["seed"])  # after the reset: a random building is built there
    rng = np.random.default_rng([cell["seed"], 12])
    places = []  # (true pose, the driver's waypoint index, features seen) after each step
    kidnapped = []
    for t in range(1, steps + 1):
        if t in kidnap_at:
            here = base.true_pose
            options = [p for p in places[:max(0, t - KIDNAP_AGE)]
                       if p[2] >= 2 and math.hypot(p[0][0] - here[0], p[0][1] - here[1]) >= KIDNAP_DISTANCE]
            if options:
                pose, index, _ = options[int(rng.integers(len(options)))]
                base.teleport(*pose)
                if index is not None:
                    policy.index = index
                info = {**info, "true_pose": base.true_pose}  # the plan driver steers on it
            else:
                print(f"cml_stress: {name}: no kidnap at step {t}: no pose of the route qualifies "
                      f"(at least {KIDNAP_AGE} steps old, {KIDNAP_DISTANCE} m away, two features seen)", file=sys.stderr)
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        if info["kidnapped"]:
            kidnapped.append(t)
        places.append((tuple(float(v) for v in info["true_pose"]), getattr(policy, "index", None),
                       int((base.slam_input.true_ids >= 0).sum())))
        if terminated or truncated:
            break
    env.close()
    return env.paths[0], kidnapped


def _scaled(trace, factor: float):
    """The trace as a filter assuming ``factor`` times the true noise SD would be given it."""
    import copy

    out = copy.copy(trace)
    out.R = trace.R * factor**2
    out.steps = [copy.copy(s) for s in trace.steps]
    for s in out.steps:
        s.Q = s.Q * factor**2
        if s.R is not None:
            s.R = s.R * factor**2
    return out


def _metrics(result) -> dict:
    s = result.summary
    mapped = max(s.get("n_features", 0), 1)
    return {"map_error": s.get("map_error", float("nan")),
            "duplicates_percent": 100.0 * s.get("n_duplicate_features", 0) / mapped,
            "wrong_percent": s.get("wrong_pairings_percent", float("nan")),
            "nees_median": s.get("nees_median", float("nan")), "nees_p90": s.get("nees_p90", float("nan")),
            "invariant_nees_median": s.get("invariant_nees_median", float("nan")),
            "invariant_nees_p90": s.get("invariant_nees_p90", float("nan")),
            "losses": s["losses"], "relocations": s["relocations"], "pose_error_max": s.get("pose_error_max")}


def _configs(trace, variants):
    """(label, FeatureSLAMConfig) of JCBB and of each variant (name, settings) on ``trace``."""
    from slam_gym.slam import FeatureSLAMConfig
    from slam_gym.slam.config import overlay_settings

    base = {**trace.config, "association": "jcbb"}
    return [("jcbb", FeatureSLAMConfig.from_dict(base))] + [
        (f"jcbb+{name}", FeatureSLAMConfig.from_dict(overlay_settings(base, settings))) for name, settings in variants]


def run_cell(args) -> list[dict]:
    """Record one episode and replay it with every association (the mismatch factors, the
    variants)."""
    cell, steps, directory, mismatch, variants = args
    from slam_gym.slam import FeatureSLAMConfig
    from slam_gym.slam_trace import SLAMTrace, replay

    path, _ = record(cell, steps, directory)
    trace = SLAMTrace.load(path)
    rows = []
    for association in ASSOCIATIONS:
        config = FeatureSLAMConfig.from_dict({**trace.config, "association": association})
        rows.append({**cell, "association": association, "factor": 1.0, **_metrics(replay(trace, config))})
        if mismatch and association == "jcbb":
            for factor in MISMATCH:
                rows.append({**cell, "association": association, "factor": factor,
                             **_metrics(replay(_scaled(trace, factor), config))})
    for label, config in _configs(trace, variants)[1:]:
        rows.append({**cell, "association": label, "factor": 1.0, **_metrics(replay(trace, config))})
    os.unlink(path)
    return rows


def run_kidnap(args) -> list[dict]:
    """Kidnaps at fov 68: detection delay, relocation, and whether the relocated pose is right."""
    cell, steps, directory, kidnap_at, variants = args
    from slam_gym.slam_trace import SLAMTrace

    path, kidnapped = record(cell, steps, directory, kidnap_at=kidnap_at)
    trace = SLAMTrace.load(path)
    rows = []
    for label, config in _configs(trace, variants):
        rows += [{**r, "variant": label} for r in _kidnap_rows(cell, trace, config, kidnapped)]
    os.unlink(path)
    return rows


# A loss is judged ended at the right place when the pose is near the true one, or when, in the
# steps from then on (this many, until the next loss or relocation), the pairings with features
# mapped before the kidnap are this many at least and at most this share of them wrong (the
# filter's usual rate at fov 68 is 1-5%). Pairings with features mapped since would prove
# nothing: from a wrong pose the filter maps what it sees and pairs it again, rightly.
JUDGED_STEPS = 20
JUDGED_PAIRINGS = 3
JUDGED_WRONG_SHARE = 0.1


def _old_pairings(result, steps, created: int) -> tuple[int, int]:
    """(pairings, wrong ones) of ``steps`` (a slice) with features whose handle is below
    ``created`` (``ReplayResult.features_created``: mapped before then)."""
    handles = result.paired_handles[steps]
    wrong = result.paired_wrong[steps]
    n = sum(int(np.count_nonzero(h < created)) for h in handles)
    return n, sum(int(np.count_nonzero(w[h < created])) for h, w in zip(handles, wrong))


def _near_pose(pose, target) -> bool:
    """Within 0.5 m and 0.3 rad of ``target``."""
    from slam_gym import metrics

    err = metrics.pose_error(pose, target)
    return bool(np.hypot(err[0], err[1]) < 0.5 and abs(err[2]) < 0.3)


def _kidnap_rows(cell, trace, config, kidnapped) -> list[dict]:
    """Per kidnap of one trace replayed with ``config``: detection delay, relocation, and whether
    the loss ended at the true pose; then a row of the relocations before the first kidnap."""
    from slam_gym import metrics
    from slam_gym.slam_trace import replay

    result = replay(trace, config)
    truth = np.array([s.true_pose for s in trace.steps])
    rows = []
    ends = kidnapped[1:] + [len(trace.steps)]
    for k, end in zip(kidnapped, ends):
        # a loss (or a relocation) that starts at or after the kidnap (one still running from
        # before is no detection)
        starts = np.flatnonzero((result.lost[k:end] & ~result.lost[k - 1:end - 1]) | result.relocalized[k:end])
        detected = int(starts[0]) if len(starts) else None
        reloc = np.flatnonzero(result.relocalized[k:end])
        right, world_error = None, None
        if detected is not None:
            # judged where the loss ends, whether by a relocation or by resuming where it believed:
            # at the true pose, or where the filter then pairs what it sees with the features the
            # map held of the same true landmarks (a part of the map left off by an earlier
            # failure is found where the map holds it)
            ended = np.flatnonzero(~result.lost[k + detected:end])
            if len(ended):
                t = k + detected + int(ended[0])
                stop = min(t + JUDGED_STEPS, end)
                again = np.flatnonzero(result.lost[t + 1:stop] | result.relocalized[t + 1:stop])
                stop = t + 1 + int(again[0]) if len(again) else stop
                n_paired, n_wrong = _old_pairings(result, slice(t, stop), int(result.features_created[k - 1]))
                world_error = float(np.hypot(*metrics.pose_error(result.poses[t], truth[t])[:2]))
                right = _near_pose(result.poses[t], truth[t]) or (
                    n_paired >= JUDGED_PAIRINGS and n_wrong <= JUDGED_WRONG_SHARE * n_paired)
        rows.append({**cell, "kidnap_step": k, "detected_after": detected,
                     "relocated_after": int(reloc[0]) if len(reloc) else None, "relocation_right": right,
                     "world_error": world_error})
    first = kidnapped[0] if kidnapped else len(trace.steps)
    rows.append({**cell, "kidnap_step": None, "relocations_without_kidnap": int(result.relocalized[:first].sum()),
                 "losses_without_kidnap": int((result.lost[1:first] & ~result.lost[:first - 1]).sum()
                                              + bool(first and result.lost[0]))})
    return rows


def _median(rows, key):
    values = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    return float(np.median(values)) if values else float("nan")


def summarise(rows: list[dict]) -> tuple[list[dict], list[str]]:
    """Per cell (over seeds): medians, worst relocations; and the target violations."""
    keyf = ("layout", "fov", "noise", "clutter", "driver", "association", "factor")
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keyf), []).append(r)
    table = []
    for key, rs in sorted(groups.items(), key=lambda kv: tuple(str(v) for v in kv[0])):
        entry = dict(zip(keyf, key))
        for m in ("map_error", "duplicates_percent", "wrong_percent", "nees_median", "nees_p90",
                  "invariant_nees_median", "invariant_nees_p90"):
            entry[m] = _median(rs, m)
        entry["losses"] = int(sum(r["losses"] for r in rs))
        entry["relocations"] = int(sum(r["relocations"] for r in rs))
        entry["seeds"] = len(rs)
        table.append(entry)
    index = {tuple(e[k] for k in keyf): e for e in table}
    failures = []
    for e in table:
        if "+" in e["association"]:
            continue  # a variant: shown, not judged
        where = "/".join(str(e[k]) for k in keyf)
        if not np.isfinite(e["map_error"]):
            failures.append(f"{where}: no map error (nothing mapped)")
        if e["factor"] == 1.0 and e["association"] == "jcbb":
            known = index.get(tuple(e[k] for k in keyf[:5]) + ("known", 1.0))
            if known and e["map_error"] > 1.5 * max(known["map_error"], 0.01):
                failures.append(f"{where}: JCBB map error {e['map_error']:.3f} > 1.5 x known {known['map_error']:.3f}")
        if e["factor"] == 1.0 and e["association"] != "known":
            if e["duplicates_percent"] >= 10.0:
                failures.append(f"{where}: duplicates {e['duplicates_percent']:.1f}%")
            if e["wrong_percent"] >= 2.0:
                failures.append(f"{where}: wrong pairings {e['wrong_percent']:.2f}%")
        if e["relocations"]:
            failures.append(f"{where}: {e['relocations']} relocations without a kidnap")
        if e["factor"] != 1.0:
            matched = index.get(tuple(e[k] for k in keyf[:6]) + (1.0,))
            if matched and e["map_error"] > 2.0 * max(matched["map_error"], 0.01):
                failures.append(f"{where}: mismatch map error {e['map_error']:.3f} > 2 x matched {matched['map_error']:.3f}")
    failures += wall_contact_failures(rows)
    return table, failures


# Issue 12, item 1: the 95% band of a 3-dof NEES.
NEES_BAND = (0.22, 9.35)


def wall_contact_failures(rows: list[dict]) -> list[str]:
    """The wall-contact targets, on every seed of the wall pusher with known ids and no clutter:
    median pose NEES inside ``NEES_BAND``, at most 10% of steps above its top (the 90th
    percentile inside it), pose error under 0.5 m throughout."""
    out = []
    for r in rows:
        if r["driver"] != "wall_pusher" or r["association"] != "known" or r["clutter"] or r["factor"] != 1.0:
            continue
        where = f"{r['layout']}/{r['fov']}/{r['noise']}/0/wall_pusher/known seed {r['seed']}"
        lo, hi = NEES_BAND
        if not lo <= r["nees_median"] <= hi:
            out.append(f"{where}: median NEES {r['nees_median']:.2f} outside [{lo}, {hi}]")
        if r["nees_p90"] > hi:
            out.append(f"{where}: more than 10% of steps above NEES {hi} (90th percentile {r['nees_p90']:.1f})")
        if r["pose_error_max"] is not None and r["pose_error_max"] >= 0.5:
            out.append(f"{where}: pose error up to {r['pose_error_max']:.2f} m")
    return out


def print_table(table: list[dict]) -> None:
    head = ("layout", "fov", "noise", "clutter", "driver", "assoc", "x noise", "map err", "dup %", "wrong %",
            "NEES med", "NEES p90", "inv NEES med", "inv NEES p90", "losses", "relocs")
    print("| " + " | ".join(head) + " |")
    print("|" + " --- |" * len(head))
    for e in table:
        print(f"| {e['layout']} | {e['fov']} | {e['noise']} | {e['clutter']} | {e['driver']} | {e['association']} | "
              f"{e['factor']:g} | {e['map_error']:.3f} | {e['duplicates_percent']:.1f} | {e['wrong_percent']:.2f} | "
              f"{e['nees_median']:.2f} | {e['nees_p90']:.1f} | {e['invariant_nees_median']:.2f} | "
              f"{e['invariant_nees_p90']:.1f} | {e['losses']} | {e['relocations']} |")


def print_variants(table: list[dict], kidnap_rows: list[dict]) -> None:
    """Each variant against JCBB with the defaults, over the cells of the matrix and the kidnaps."""
    labels = sorted({e["association"] for e in table if "+" in e["association"]})
    if not labels:
        return
    keyc = ("layout", "fov", "noise", "clutter", "driver")
    base = {tuple(e[k] for k in keyc): e for e in table if e["association"] == "jcbb" and e["factor"] == 1.0}
    print("\nVariants against jcbb (over the cells: map error better / worse by more than 10%, median"
          " duplicates and wrong pairings, losses and relocations summed; kidnaps detected within 30 steps,"
          " losses and relocations before the first kidnap):\n")
    print("| variant | cells better | cells worse | dup % (jcbb) | wrong % (jcbb) | losses (jcbb) | relocs (jcbb) |"
          " kidnaps detected (jcbb) | losses, relocs before a kidnap (jcbb) |")
    print("|" + " --- |" * 9)

    def kidnap_summary(variant):
        rs = [r for r in kidnap_rows if r["variant"] == variant]
        k = [r for r in rs if r["kidnap_step"] is not None]
        found = sum(r["detected_after"] is not None and r["detected_after"] <= 30 for r in k)
        pre = [r for r in rs if r["kidnap_step"] is None]
        return (f"{found}/{len(k)}", sum(r["losses_without_kidnap"] for r in pre),
                sum(r["relocations_without_kidnap"] for r in pre))

    kb = kidnap_summary("jcbb")
    for label in labels:
        pairs = [(e, base[tuple(e[k] for k in keyc)]) for e in table
                 if e["association"] == label and tuple(e[k] for k in keyc) in base]
        better = sum(v["map_error"] < 0.9 * b["map_error"] for v, b in pairs)
        worse = sum(v["map_error"] > 1.1 * b["map_error"] for v, b in pairs)

        def med(rows, key):
            values = [r[key] for r in rows if np.isfinite(r[key])]
            return float(np.median(values)) if values else float("nan")

        vs, bs = [v for v, _ in pairs], [b for _, b in pairs]
        kv = kidnap_summary(label)
        print(f"| {label} | {better} | {worse} | {med(vs, 'duplicates_percent'):.1f} ({med(bs, 'duplicates_percent'):.1f}) |"
              f" {med(vs, 'wrong_percent'):.2f} ({med(bs, 'wrong_percent'):.2f}) |"
              f" {sum(v['losses'] for v in vs)} ({sum(b['losses'] for b in bs)}) |"
              f" {sum(v['relocations'] for v in vs)} ({sum(b['relocations'] for b in bs)}) |"
              f" {kv[0]} ({kb[0]}) | {kv[1]}, {kv[2]} ({kb[1]}, {kb[2]}) |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="episodes per cell (seeds 0..N-1)")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--layouts", default=",".join(LAYOUTS))
    ap.add_argument("--drivers", default=",".join(DRIVERS))
    ap.add_argument("--out", default="", help="write cml_stress.json here")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON",
                    help="also replay with JCBB and these FeatureSLAMConfig settings (repeatable)")
    args = ap.parse_args(argv)
    variants = []
    for text in args.variant:
        name, sep, settings = text.partition("=")
        try:
            value = json.loads(settings) if sep and name.strip() else None
        except json.JSONDecodeError as exc:
            raise SystemExit(f"cml_stress: --variant {name}: {exc}") from None
        if not isinstance(value, dict):
            raise SystemExit(f"cml_stress: --variant must be NAME=JSON object, got {text!r}")
        from slam_gym.slam import FeatureSLAMConfig
        from slam_gym.slam.config import overlay_settings

        try:
            FeatureSLAMConfig.from_dict(overlay_settings({}, value))
        except (ValueError, TypeError) as exc:
            raise SystemExit(f"cml_stress: --variant {name}: {exc}") from None
        variants.append((name.strip(), value))
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    layouts, drivers = args.layouts.split(","), args.drivers.split(",")
    start = time.time()
    with tempfile.TemporaryDirectory() as directory:
        cells = [dict(layout=lay, fov=fov, noise=noise, clutter=clutter, driver=driver, seed=seed)
                 for lay, fov, noise, clutter, driver, seed in itertools.product(
                     layouts, FOVS, NOISES, CLUTTERS, drivers, range(args.seeds))]
        jobs = [(c, args.steps, directory, c["noise"] == 30 and c["clutter"] == 0 and c["driver"] == "wall_pusher",
                 variants) for c in cells]
        kidnaps = [(dict(layout=lay, fov=68, noise=30, clutter=0, driver="plan", seed=seed), args.steps, directory,
                    (args.steps // 3, 2 * args.steps // 3), variants) for lay in layouts for seed in range(args.seeds)]
        with get_context("spawn").Pool(args.workers) as pool:
            rows = [r for rs in pool.imap_unordered(run_cell, jobs) for r in rs]
            kidnap_rows = [r for rs in pool.imap_unordered(run_kidnap, kidnaps) for r in rs]
    table, failures = summarise(rows)
    print(f"cml_stress: {len(cells)} episodes of {args.steps} steps, {args.seeds} seeds a cell, "
          f"{time.time() - start:.0f} s\n")
    print_table(table)
    print("\nKidnaps at fov 68 (plan driver, jcbb), set down on its own route at least 3 m away (steps after the kidnap;"
          " None: never):\n")
    kidnap_rows.sort(key=lambda r: (r["variant"] != "jcbb", r["variant"], r["layout"], r["seed"],
                                    r["kidnap_step"] is None, r["kidnap_step"] or 0))
    for r in kidnap_rows:
        label = "" if r["variant"] == "jcbb" else f" [{r['variant']}]"
        if r["kidnap_step"] is None:
            print(f"- {r['layout']} seed {r['seed']}{label} before the first kidnap: "
                  f"{r['losses_without_kidnap']} losses, {r['relocations_without_kidnap']} relocations")
            if r["relocations_without_kidnap"] and not label:
                failures.append(f"kidnap run {r['layout']}/{r['seed']}: relocation before any kidnap")
            continue
        print(f"- {r['layout']} seed {r['seed']}{label} step {r['kidnap_step']}: detected after "
              f"{r['detected_after']}, relocated after {r['relocated_after']}, right: {r['relocation_right']}"
              + ("" if r.get("world_error") is None else f" ({r['world_error']:.2f} m from the true pose)"))
        if label:
            continue
        where = f"kidnap {r['layout']}/{r['seed']}@{r['kidnap_step']}"
        if r["detected_after"] is None or r["detected_after"] > 30:
            failures.append(f"{where}: not detected within 30 steps")
        if r["relocation_right"] is False:
            failures.append(f"{where}: the loss ended at a wrong pose")
        elif r["detected_after"] is not None and r["relocation_right"] is None:
            failures.append(f"{where}: still lost at the end of the episode")
    if not any(r["kidnap_step"] is not None and r["variant"] == "jcbb" for r in kidnap_rows):
        failures.append("no kidnap happened in the kidnap runs")
    print_variants(table, kidnap_rows)
    print(f"\n{len(failures)} target violations" + (":\n" if failures else ""))
    for f in failures:
        print("- " + f)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "cml_stress.json"), "w", encoding="utf-8") as fh:
            json.dump({"rows": rows, "kidnaps": kidnap_rows, "table": table, "failures": failures}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
