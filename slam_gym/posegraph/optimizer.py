"""``optimize(graph, method=...)``: one entry point for the three estimators of the paper."""

from __future__ import annotations

import inspect

import numpy as np

from .batch import optimize_batch
from .graph import PoseGraph
from .iekf import optimize_iekf
from .result import OptimizationResult
from .spring import optimize_spring

METHODS = {"batch": optimize_batch, "iekf": optimize_iekf, "spring": optimize_spring}
MAX_COORDINATE = 1e9  # m: beyond this, squared distances overflow and steps drown in rounding


def optimize(graph: PoseGraph, method: str = "batch", **options) -> OptimizationResult:
    """Estimate the poses of ``graph`` with one of the paper's estimators.

    Args:
        graph: the pose graph; its ``poses`` are the initial estimate (batch, spring) and its first
            pose the gauge (all methods).
        method: "batch" (linearised ML, Gauss-Newton on the sparse normal equations, eq. 6),
            "iekf" (Iterated EKF over the pose-augmented state) or "spring" (physics-inspired
            spring/mass relaxation).
        **options: keyword options of the method (see ``optimize_batch``, ``optimize_iekf``,
            ``optimize_spring``).

    Returns:
        An :class:`OptimizationResult` whose ``cost`` is ``0.5 * sum r^T Omega r`` with GTSAM's
        residual ``Log(Z^-1 X_i^-1 X_j)`` (and eq. 13's for position edges).

    Raises:
        ValueError: unknown method or option, a bad option value (named), a pose whose heading no
            SE(2) edge constrains (position edges fix positions only), a coordinate beyond
            ``MAX_COORDINATE``, or a graph the method cannot handle.
    """
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(map(repr, METHODS))}")
    if not isinstance(graph, PoseGraph):
        raise ValueError(f"graph must be a PoseGraph, got {type(graph).__name__}")
    func = METHODS[method]
    allowed = [
        name for name, p in inspect.signature(func).parameters.items() if p.kind is p.KEYWORD_ONLY
    ]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for method {method!r}; "
            f"allowed: {', '.join(allowed)}"
        )
    _check_solvable(graph)
    return func(graph, **options)


def _check_solvable(graph: PoseGraph) -> None:
    """What every method needs, checked alike for all: coordinates the arithmetic can hold and a
    heading constraint on every pose but the gauge."""
    for name, values in (("pose", graph.poses[:, :2]), ("measurement", graph.measurements[:, :2]),
                         ("position measurement", graph.position_measurements)):
        big = np.flatnonzero(np.any(np.abs(values) > MAX_COORDINATE, axis=1)) if len(values) else []
        if len(big):
            raise ValueError(f"{name} {int(big[0])} has a coordinate beyond {MAX_COORDINATE:g} m; "
                             "rescale the graph (units of metres are expected)")
    oriented = np.zeros(graph.n_poses, dtype=bool)
    oriented[0] = True  # the gauge
    oriented[graph.i] = True
    oriented[graph.j] = True
    if not oriented.all():
        k = int(np.flatnonzero(~oriented)[0])
        raise ValueError(f"pose {k} (id {int(graph.ids[k])}) has no SE(2) edge: position edges fix its position, "
                         "nothing its heading")
