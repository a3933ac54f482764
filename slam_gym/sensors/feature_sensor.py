"""The range-limited feature sensor: range, bearing, bar angle and bar length, no identities.

Each scan reports every feature within ``max_range`` and the field of view that a pymunk segment
query finds in line of sight, each detected with probability ``detection_probability``, plus
Poisson(``clutter_rate``) spurious detections uniform in range and bearing with random bars.
Noise is Gaussian: ``sigma_range`` (m), ``sigma_bearing_deg``, and on the bar the
distinctiveness-dependent ``bar_sigmas`` (first paper, sec. V: "distinctiveness was manipulated
by adding noise to these characteristics").

``feature_distinctiveness``: "distinct" (1.0) or "normal" (0.0) or a number in [0, 1]; the bar
noise standard deviations interpolate linearly between the distinct values (3 deg, 2 cm) and the
normal values (60 deg, 0.4 m), where the bar carries little information.

Output rows are ``[range, bearing, bar_angle, bar_length]`` with the bearing in (-pi, pi] and the
bar angle the bar's undirected orientation relative to the heading, in [-pi/2, pi/2). The true
feature index of each row (-1 for clutter) is returned separately for the environment's ground
truth; the SLAM gets it only with ``association="known"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk._chipmunk_cffi as _cp

from slam_gym import validation as check
from slam_gym.angles import wrap_angle, wrap_half
from slam_gym.world.features import FeatureSet

_MIN_CLUTTER_RANGE = 0.1  # m: the nearest a spurious detection is drawn, and the shortest sensor range

DISTINCT_BAR_SIGMAS = (math.radians(3.0), 0.02)
NORMAL_BAR_SIGMAS = (math.radians(60.0), 0.4)
_DISTINCTIVENESS = {"distinct": 1.0, "normal": 0.0}


@dataclass(frozen=True)
class FeatureSensorConfig:
    """Feature-sensor settings (module docstring for the model).

    max_range: range (m; the ``sensor_range`` keyword); features beyond it are not seen.
    fov_deg: field of view (deg), centred on the heading.
    sigma_range, sigma_bearing_deg: SD of the range (m) and bearing (deg) noise.
    detection_probability: chance that a visible feature is reported.
    clutter_rate: mean number of spurious detections per scan (Poisson).
    feature_distinctiveness: "distinct" (1.0), "normal" (0.0) or a number in [0, 1] (bar noise).
    max_detections: most rows per scan (the observation's K); the rest are dropped at random.
    """

    max_range: float = 3.0
    fov_deg: float = 360.0
    sigma_range: float = 0.02
    sigma_bearing_deg: float = 1.0
    detection_probability: float = 0.95
    clutter_rate: float = 0.1
    feature_distinctiveness: str | float = "distinct"
    max_detections: int = 48

    def __post_init__(self) -> None:
        # clutter is drawn from 0.1 m out (nothing is detected inside the robot's body)
        check.number("max_range", self.max_range, _MIN_CLUTTER_RANGE, 100.0)
        check.number("fov_deg", self.fov_deg, 0.0, 360.0, low_open=True)
        check.number("sigma_range", self.sigma_range, 0.0, 10.0)
        check.number("sigma_bearing_deg", self.sigma_bearing_deg, 0.0, 180.0)
        check.number("detection_probability", self.detection_probability, 0.0, 1.0)
        check.number("clutter_rate", self.clutter_rate, 0.0, 100.0)
        check.integer("max_detections", self.max_detections, 1, 10_000)
        d = self.feature_distinctiveness
        if isinstance(d, str):
            check.choice("feature_distinctiveness", d, tuple(_DISTINCTIVENESS))
        else:
            check.number("feature_distinctiveness", d, 0.0, 1.0)

    @property
    def distinctiveness(self) -> float:
        d = self.feature_distinctiveness
        return _DISTINCTIVENESS[d] if isinstance(d, str) else float(d)

    @property
    def bar_sigmas(self) -> tuple[float, float]:
        """(sigma_bar_angle rad, sigma_bar_length m) for this distinctiveness."""
        k = self.distinctiveness
        return tuple(n + k * (d - n) for d, n in zip(DISTINCT_BAR_SIGMAS, NORMAL_BAR_SIGMAS))

    @property
    def measurement_covariance(self) -> np.ndarray:
        """R = diag(sigma_range^2, sigma_bearing^2), what the SLAM is told, each SD at least
        ``ASSUMED_SIGMA_FLOOR``: a noiseless sensor (sigma 0) is simulated exactly, but a filter
        told R = 0 has singular innovation covariances on a new feature's first sighting."""
        sigma_range = max(self.sigma_range, ASSUMED_SIGMA_FLOOR[0])
        sigma_bearing = max(math.radians(self.sigma_bearing_deg), ASSUMED_SIGMA_FLOOR[1])
        return np.diag([sigma_range**2, sigma_bearing**2])


ASSUMED_SIGMA_FLOOR = (1e-3, math.radians(0.01))  # (m, rad): the least noise the SLAM is told


class FeatureSensor:
    """Scans a ``FeatureSet`` from a pose, using the pymunk space for line of sight."""

    def __init__(self, config: FeatureSensorConfig, features: FeatureSet, space: pymunk.Space, wall_mask: int):
        self.config = config
        self.features = features
        self.space = space
        self._filter = pymunk.ShapeFilter(mask=wall_mask)

    def scan(self, pose: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Returns ``(rows (m, 4), true_ids (m,))`` in random order (no identity leaks by order)."""
        cfg = self.config
        delta = self.features.positions - pose[:2]
        rng_true = np.hypot(delta[:, 0], delta[:, 1])
        # Bearings only of the features in range (a few of the building's hundreds).
        in_range = (rng_true < cfg.max_range).nonzero()[0]
        bearing_true = np.empty(len(rng_true))
        bearing_true[in_range] = wrap_angle(np.arctan2(delta[in_range, 1], delta[in_range, 0]) - pose[2])
        candidates = in_range[np.abs(bearing_true[in_range]) <= math.radians(cfg.fov_deg) / 2 + 1e-12]
        visible = self._line_of_sight(pose, candidates, rng_true)
        ids = visible[rng.random(len(visible)) < cfg.detection_probability]
        sig_a, sig_l = cfg.bar_sigmas
        n = len(ids)
        # One draw of 4n standard normals is the four per-column draws in sequence (same stream).
        noise = rng.standard_normal((4, n))
        rows = np.empty((n, 4))
        rows[:, 0] = np.abs(rng_true[ids] + cfg.sigma_range * noise[0])
        rows[:, 1] = wrap_angle(bearing_true[ids] + math.radians(cfg.sigma_bearing_deg) * noise[1])
        rows[:, 2] = wrap_half(self.features.bar_angle[ids] - pose[2] + sig_a * noise[2])
        rows[:, 3] = np.abs(self.features.bar_length[ids] + sig_l * noise[3])
        n_clutter = int(rng.poisson(cfg.clutter_rate)) if cfg.clutter_rate > 0 else 0
        true_ids = ids
        if n_clutter:
            clutter = np.column_stack(
                [
                    rng.uniform(_MIN_CLUTTER_RANGE, cfg.max_range, n_clutter),
                    rng.uniform(-math.radians(cfg.fov_deg) / 2, math.radians(cfg.fov_deg) / 2, n_clutter),
                    rng.uniform(-np.pi / 2, np.pi / 2, n_clutter),
                    rng.uniform(0.0, 0.6, n_clutter),
                ]
            )
            rows = np.vstack([rows, clutter])
            true_ids = np.concatenate([ids, -np.ones(n_clutter, dtype=np.intp)])
        order = rng.permutation(len(rows))[: cfg.max_detections]
        return rows[order], true_ids[order]

    def _line_of_sight(self, pose: np.ndarray, candidates: np.ndarray, distance: np.ndarray) -> np.ndarray:
        # Features sit just off a wall face: stop the query 2 cm short so the feature's own wall
        # does not hide it, while a wall between robot and feature still does.
        if len(candidates) == 0:
            return candidates
        shorten = np.maximum(distance[candidates] - 0.02, 0.0) / np.maximum(distance[candidates], 1e-9)
        ends = pose[:2] + (self.features.positions[candidates] - pose[:2]) * shorten[:, None]
        origin = (float(pose[0]), float(pose[1]))
        # pymunk's first-hit segment query, called through its cffi binding: this loop runs for every
        # feature in range each step, and Space.segment_query_first builds a result object per call
        # (2.5 us with a hit, 0.4 us here; same chipmunk function, same answer).
        query, space, null = _cp.lib.cpSpaceSegmentQueryFirst, self.space._space, _cp.ffi.NULL
        wall_filter = _cp.ffi.new("cpShapeFilter *", tuple(self._filter))[0]
        keep = [k for k, end in zip(candidates.tolist(), ends.tolist())
                if query(space, origin, end, 0.0, wall_filter, null) == null]
        return np.array(keep, dtype=np.intp)
