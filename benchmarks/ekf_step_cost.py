"""EKF step cost vs number of features, against a dense textbook update measured in the same run;
JCBB association and guess-and-proof relocation time vs map size. Prints tables and ratios; asserts
nothing about time.

    python benchmarks/ekf_step_cost.py [--reps 30] [--sizes 20,50,100,140,200,300]

The "dense" peer is the textbook EKF: a full 2k x N Jacobian H, S = H P H^T + R, K = P H^T S^-1,
P - K S K^T, all dense products, and a full N x N F P F^T prediction. Ours touches only the pose and
observed-feature columns for P H^T and only the pose rows/columns in prediction (slam_gym/slam/ekf.py).
Small matrices make BLAS threading overhead visible on a shared machine; set OPENBLAS_NUM_THREADS=1 to
compare single-threaded.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import os
import sys

from slam_gym.angles import wrap_angle, wrap_half
from slam_gym.slam import GateConfig, RelocationConfig, SensorModel
from slam_gym.slam.bars import BarMap
from slam_gym.slam.ekf import FeatureEKF
from slam_gym.slam.relocation import MapIndex, relocate
from slam_gym.slam.scan_association import associate_scan

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from references import dense_textbook_update  # noqa: E402  (the test suite's reference peer)
from test_slam_synth import scan_map  # noqa: E402  (the test suite's synthetic scans)

R = np.diag([0.03**2, 0.02**2])


def med_time(fn, reps):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def world(rng, n, density=0.6):
    """n features with bars at a fixed density (features per m^2), like a growing building."""
    side = np.sqrt(n / density)
    means = rng.uniform(0, side, (n, 2))
    length = np.where(rng.random(n) < 0.3, 0.0, rng.uniform(0.1, 0.6, n))
    angle = wrap_half(rng.uniform(-np.pi, np.pi, n))
    return side, means, angle, length


def make_ekf(rng, means):
    n = len(means)
    N = 3 + 2 * n
    ekf = FeatureEKF([means[:, 0].mean(), means[:, 1].mean(), 0.3])
    ekf.x = np.concatenate([ekf.x, means.ravel()])
    A = rng.normal(size=(N, N)) * (0.05 / np.sqrt(N))
    ekf.P = A @ A.T + 1e-4 * np.eye(N)
    return ekf


def bench_update(sizes, reps, k=8):
    print(f"\nEKF update of k={k} observations and prediction, median of {reps} (ms)")
    print(f"{'n':>5} {'N':>5} | {'update':>8} {'dense':>8} {'ratio':>6} | {'predict':>8} {'dense':>8} {'ratio':>6}")
    rng = np.random.default_rng(0)
    for n in sizes:
        _, means, _, _ = world(rng, n)
        ekf = make_ekf(rng, means)
        idx = rng.choice(n, size=k, replace=False)
        zhat, Hr, Hf = ekf.predict_observations(idx)
        z = zhat + rng.normal(0, [0.03, 0.02], (k, 2))
        x0, P0 = ekf.x.copy(), ekf.P.copy()
        N = len(x0)

        def ours():
            ekf.x, ekf.P = x0.copy(), P0.copy()
            ekf.update(idx, z, R)

        def dense():
            x, P = x0.copy(), P0.copy()
            zh, Hr_, Hf_ = FeatureEKF.predict_observations(ekf, idx)
            H = np.zeros((2 * k, N))
            H[:, :3] = Hr_.reshape(2 * k, 3)
            for r_, j in enumerate(idx):
                H[2 * r_:2 * r_ + 2, 3 + 2 * j:5 + 2 * j] = Hf_[r_]
            nu = z - zh
            nu[:, 1] = wrap_angle(nu[:, 1])
            dense_textbook_update(x, P, H, nu.ravel(), np.kron(np.eye(k), R))

        copy_only = med_time(lambda: (x0.copy(), P0.copy()), reps)
        t_ours = med_time(ours, reps) - copy_only
        t_dense = med_time(dense, reps) - copy_only
        u, Q = np.array([0.05, 0.0, 0.02]), np.diag([1e-4, 1e-5, 1e-4])

        def pred_ours():
            ekf.predict(u, Q)

        def pred_dense():
            F = np.eye(N)
            F[0, 2], F[1, 2] = -0.01, 0.05
            G = np.zeros((N, 3))
            G[:3, :3] = np.eye(3)
            return F @ P0 @ F.T + G @ Q @ G.T

        ekf.x, ekf.P = x0.copy(), P0.copy()
        t_p = med_time(pred_ours, reps)
        t_pd = med_time(pred_dense, reps)
        print(f"{n:5d} {N:5d} | {1e3 * t_ours:8.3f} {1e3 * t_dense:8.3f} {t_dense / t_ours:6.1f} | "
              f"{1e3 * t_p:8.3f} {1e3 * t_pd:8.3f} {t_pd / t_p:6.1f}")


def bench_association_and_relocation(sizes, reps):
    print(f"\nAssociation (whole map gated, JCBB on candidates) and relocation (whole-map guess and proof), "
          f"median of {reps} (ms)")
    print(f"{'n':>5} {'m':>4} | {'JCBB':>7} {'NN':>7} | {'index':>7} {'reloc distinct':>14} {'ok':>4} "
          f"{'reloc normal':>13} {'ok':>4}")
    for n in sizes:
        rng = np.random.default_rng(n)
        side, means, angle, length = world(rng, n)
        max_range = 3.0
        row = {}
        sensor = SensorModel(sigma_bar_angle=0.05, max_range=max_range)
        for assoc in ("jcbb", "nn"):
            ekf = make_ekf(rng, means)
            ekf.P[:3, :3] += np.diag([0.05**2, 0.05**2, 0.02**2])
            bars = BarMap()
            bars.add(angle, 1e-4, length, 1e-4)
            # ground truth drawn from the filter's own belief, so the true hypothesis is consistent
            truth = rng.multivariate_normal(ekf.x, ekf.P)
            z, a, _ = scan_map(rng, truth[:3], truth[3:].reshape(-1, 2), angle, length, R, (0.05, 0.02), max_range, 0)
            row[assoc] = med_time(lambda: associate_scan(ekf, bars, z, a, R, assoc, GateConfig(), sensor), reps)
            m = len(z)
        P_ff = np.kron(np.eye(n), np.diag([0.02**2, 0.02**2]))
        t_idx = med_time(lambda: built_index(means, P_ff, angle, np.full(n, 1e-4), length, np.full(n, 1e-4)),
                         max(3, reps // 5))
        index = built_index(means, P_ff, angle, np.full(n, 1e-4), length, np.full(n, 1e-4))
        out = []
        for bars in ((0.05, 0.02), (1.0, 0.3)):
            sensor = SensorModel(*bars, 0.05, max_range)  # the filter's gates and proof settings
            ts, ok = [], 0
            for trial in range(reps):
                pose = np.array([*rng.uniform(0.2 * side, 0.8 * side, 2), rng.uniform(-np.pi, np.pi)])
                zz, aa, truth = scan_map(rng, pose, means, angle, length, R, bars, max_range, 0)
                t0 = time.perf_counter()
                res = relocate(zz, aa, R, index, sensor, RelocationConfig(), np.random.default_rng(trial))
                ts.append(time.perf_counter() - t0)
                if res.success and np.hypot(*(res.pose[:2] - pose[:2])) < 0.2:
                    ok += 1
            out.append((float(np.median(ts)), ok / reps))
        print(f"{n:5d} {m:4d} | {1e3 * row['jcbb']:7.2f} {1e3 * row['nn']:7.2f} | {1e3 * t_idx:7.2f} "
              f"{1e3 * out[0][0]:14.2f} {out[0][1]:4.0%} {1e3 * out[1][0]:13.2f} {out[1][1]:4.0%}")
    # While lost, the index also holds the archive of forgotten features (the default
    # RelocationConfig.archive of 500), each with its own 2x2 covariance.
    live, archived = 140, 500
    rng = np.random.default_rng(live + archived)
    _, means, angle, length = world(rng, live + archived)
    P_live = np.kron(np.eye(live), np.diag([0.02**2, 0.02**2]))
    extra = np.tile(np.diag([0.03**2, 0.03**2]), (archived, 1, 1))
    t_arch = med_time(lambda: built_index(means, P_live, angle, np.full(live + archived, 1e-4), length,
                                          np.full(live + archived, 1e-4), extra_covs=extra), max(3, reps // 5))
    print(f"index over {live} live + {archived} archived features: {1e3 * t_arch:.1f} ms")


def built_index(*args, **kwargs) -> MapIndex:
    """A ``MapIndex`` with the tables a search uses built (it computes them on first use)."""
    index = MapIndex(*args, **kwargs)
    index.D, index.tree  # noqa: B018 (built here, so that their cost is the index's)
    return index


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--sizes", default="20,50,100,140,200,300")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    bench_update(sizes, args.reps)
    bench_association_and_relocation(sizes, max(5, args.reps // 2))


if __name__ == "__main__":
    main()
