"""Adapters between the environment and the SLAM run inside ``step()``.

Each estimator sees only what a robot would (encoder odometry with its covariance, the feature
scan, the ring image) plus, for ``association="known"``, the scan's true identities. It reports
its pose estimate and map; the environment alone compares them with ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_gym.odometry import DeadReckoning


@dataclass
class EstimatorOutput:
    """What one SLAM step reports back to the environment."""

    pose: np.ndarray  # (3,) estimated pose
    covariance: np.ndarray  # (3, 3) its covariance
    n_false_associations: int = 0
    relocalized: bool = False
    n_forgotten: int = 0


class OracleEstimator:
    """``slam=None``: no estimator runs; the reported estimate is the true pose, zero covariance."""

    def reset(self, pose: np.ndarray) -> EstimatorOutput:
        return EstimatorOutput(np.asarray(pose, float).copy(), np.zeros((3, 3)))

    def step(self, motion, rows, true_ids, image, true_pose) -> EstimatorOutput:
        return EstimatorOutput(np.asarray(true_pose, float).copy(), np.zeros((3, 3)))

    def map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _empty_map()


class OdometryEstimator:
    """``slam="odometry"``: dead reckoning from the encoders; no map."""

    def reset(self, pose: np.ndarray) -> EstimatorOutput:
        self._dr = DeadReckoning(pose)
        return EstimatorOutput(self._dr.pose.copy(), self._dr.covariance.copy())

    def step(self, motion, rows, true_ids, image, true_pose) -> EstimatorOutput:
        self._dr.predict(motion.odometry, motion.covariance)
        return EstimatorOutput(self._dr.pose.copy(), self._dr.covariance.copy())

    def map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _empty_map()


def _empty_map() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (0, 2), covariances (0, 2, 2), true feature ids (0,))."""
    return np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, dtype=np.intp)


AVAILABLE_MODES = (None, "odometry")


def make_estimator(configs, rng: np.random.Generator):
    mode = configs.slam.slam
    if mode is None:
        return OracleEstimator()
    if mode == "odometry":
        return OdometryEstimator()
    raise NotImplementedError(
        f"slam={mode!r} is not available in this version yet; use slam='odometry' or slam=None"
    )
