"""Stand-alone 2D pose-graph estimation (pure numpy/scipy; no Gymnasium, no pymunk).

The second paper's estimators on graphs of SE(2) poses linked by odometry-like SE(2) edges (motion
cost, eq. 1, 7-12) and position-only place-revisit edges (virtual place sensor, eq. 2, 13-15):

* :func:`optimize` with ``method="batch"`` (Gauss-Newton on the sparse normal equations, eq. 6),
  ``"iekf"`` (Iterated EKF) or ``"spring"`` (spring/mass relaxation);
* :class:`PoseGraph`, the validated immutable graph type, with :meth:`PoseGraph.cost`;
* :func:`read_g2o` / :func:`write_g2o` for 2D g2o files.

Residual convention (GTSAM's): ``r = Log(Z^-1 X_i^-1 X_j)`` with the SE(2) logarithm, and the cost
``0.5 * sum r^T Omega r`` equals GTSAM's ``NonlinearFactorGraph.error`` for the same graph.
"""

from .g2o import format_g2o, read_g2o, write_g2o
from .graph import PoseGraph, chained_poses
from .optimizer import METHODS, optimize
from .result import OptimizationResult
from .synthetic import manhattan_world

__all__ = [
    "METHODS",
    "OptimizationResult",
    "PoseGraph",
    "chained_poses",
    "format_g2o",
    "manhattan_world",
    "optimize",
    "read_g2o",
    "write_g2o",
]
