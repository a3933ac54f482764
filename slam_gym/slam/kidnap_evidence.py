"""Which mapped features a scan is expected to re-find: the evidence ``kidnap.KidnapDetector``
judges (Kahn & Mazor 2002, section III-C).

Expected: confirmed features (seen at least twice), seen in the last ``recent_scans`` scans, that
the map says are in view from the estimated pose (``scan_association.features_in_view``).
Followed, for scans too thin to judge alone: the expected ones, and the confirmed features paired
in the previous scan that the map still predicts inside the sensor's view (0.97 of its range and
field of view: what a narrow sensor saw one step ago it almost surely sees now). While the thin
scans' evidence builds up, features born since it began count in neither (``born_before``).
"""

from __future__ import annotations

import math

import numpy as np

from .config import SensorModel
from .ekf import FeatureEKF
from .feature_table import FeatureTable
from .scan_association import features_in_view


def expected_features(ekf: FeatureEKF, table: FeatureTable, sensor: SensorModel, zhat, step: int,
                      recent_scans: int, born_before: int | None) -> np.ndarray:
    """(n,) bool: the features expected in view; ``zhat`` (n, 2) their predicted observations."""
    memory = table.memory
    expected = ((step - memory.last_seen) <= recent_scans) & features_in_view(ekf, sensor, zhat) & (memory.n_seen >= 2)
    if born_before is not None:
        expected &= table.born < born_before
    return expected


def followed_features(table: FeatureTable, sensor: SensorModel, zhat, step: int, expected,
                      born_before: int | None) -> np.ndarray:
    """(n,) bool: the features followed (``expected`` or paired one scan ago and still in view)."""
    memory = table.memory
    followed = (memory.last_seen == step - 1) & (memory.n_seen >= 2) & (zhat[:, 0] <= 0.97 * sensor.max_range)
    if sensor.fov < 2.0 * math.pi:
        followed &= np.abs(zhat[:, 1]) <= 0.485 * sensor.fov
    followed |= expected
    if born_before is not None:
        followed &= table.born < born_before
    return followed


def counted(features, assoc) -> tuple[int, int]:
    """(how many ``features`` (n,) bool there are, how many of them ``assoc`` (m,) paired)."""
    hit = np.zeros(len(features), bool)
    hit[assoc[assoc >= 0]] = True
    return np.count_nonzero(features), np.count_nonzero(features & hit)
