"""``optimize(graph, method=...)``: one entry point for the three estimators of the paper."""

from __future__ import annotations

import inspect

from .batch import optimize_batch
from .graph import PoseGraph
from .iekf import optimize_iekf
from .result import OptimizationResult
from .spring import optimize_spring

METHODS = {"batch": optimize_batch, "iekf": optimize_iekf, "spring": optimize_spring}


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
        ValueError: unknown method or option, or a graph the method cannot handle.
    """
    if method not in METHODS:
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
    return func(graph, **options)
