"""The ``slam-gym`` command line (also ``python -m slam_gym``).

``slam-gym demo``: one scripted exploration episode on the default configuration; prints a
summary and writes the map picture (``map.png``), a ring-camera strip (``ring.png``) and the
summary (``summary.json``) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np


def _progress(done: int, total: int, start: float, stream=sys.stderr) -> None:
    if not stream.isatty() and done != total:
        return  # logs get the final line only
    width = 30
    filled = int(width * done / total)
    rate = done / max(time.perf_counter() - start, 1e-9)
    stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} steps {rate:6.0f} steps/s")
    if done == total:
        stream.write("\n")
    stream.flush()


def _write_atomic(path: str, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _write_png(path: str, rgb: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    _write_atomic(path, buf.tobytes())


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
    for step in range(1, args.steps + 1):
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        if step % max(args.steps // 6, 1) == 0:
            strip.append(obs["image"])
        if step % 20 == 0 or step == args.steps:
            _progress(step, args.steps, start)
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
    _write_png(os.path.join(args.out, "map.png"), env.render())
    _write_png(os.path.join(args.out, "ring.png"), np.vstack(strip) if strip else obs["image"])
    _write_atomic(os.path.join(args.out, "summary.json"), (json.dumps(summary, indent=2) + "\n").encode())
    env.close()
    for key, value in summary.items():
        print(f"{key:>20}: {value:.4g}" if isinstance(value, float) else f"{key:>20}: {value}")
    print(f"wrote {args.out}/map.png, ring.png, summary.json")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slam-gym", description="slam_gym: SLAM in the loop of a Gymnasium env")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="one scripted exploration episode; prints a summary, writes a map PNG")
    p.add_argument("--steps", type=_positive_int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--slam", choices=["ekf", "appearance", "odometry", "none"], default=None)
    p.add_argument("--out", default="out/demo")
    p.set_defaults(func=demo)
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
