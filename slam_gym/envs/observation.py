"""The observation of ``ScoutSLAM-v0``: its spaces and its construction, as a Dict or flattened.

Keys (``EnvConfig.observation_keys``): ``image`` (ring camera), ``odometry`` (this step's encoder
increment), ``pose_estimate`` and ``pose_uncertainty`` (the SLAM's pose and the square roots of its
covariance diagonal), ``features`` / ``features_mask`` (the padded scan), and the opt-in
``ranges`` (ring-camera depth every ``RANGES_STRIDE``-th column) and ``local_map``
(``slam_gym.envs.local_map``). Every value is clipped into its space, so an observation is always
inside ``observation_space``. A Dict observation holds its keys in the space's order
(``spaces.Dict`` sorts them). The flat form concatenates the values in that order as float32, as
Gymnasium's ``FlattenObservation`` does, except that the uint8 image and local map are scaled to
[0, 1].
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from slam_gym.config import RANGES_STRIDE, Configs
from slam_gym.envs.local_map import channels as local_map_channels

POSE_BOUND = 1e4  # m (and rad): pose estimates and SDs beyond this are clipped
ODOMETRY_BOUND = 10.0  # m (and rad) per step
BAR_LENGTH_BOUND = 5.0  # m
_PIXEL_KEYS = ("image", "local_map")  # uint8 in 0..255, scaled to [0, 1] when flattened


class ObservationBuilder:
    """Spaces and observations for one environment configuration."""

    def __init__(self, configs: Configs):
        self.flatten = configs.env.flatten_observation
        k = configs.sensor.max_detections
        h, w = configs.camera.shape
        m = configs.env.local_map_size
        self.max_detections = k
        self.feature_low = np.tile(np.array([0.0, -np.pi, -np.pi / 2, 0.0], np.float32), k)
        self.feature_high = np.tile(
            np.array([configs.sensor.max_range + 1.0, np.pi, np.pi / 2, BAR_LENGTH_BOUND], np.float32), k)
        every = {
            "image": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "odometry": spaces.Box(-ODOMETRY_BOUND, ODOMETRY_BOUND, (3,), np.float32),
            "pose_estimate": spaces.Box(-POSE_BOUND, POSE_BOUND, (3,), np.float32),
            "pose_uncertainty": spaces.Box(0.0, POSE_BOUND, (3,), np.float32),
            "features": spaces.Box(self.feature_low, self.feature_high, dtype=np.float32),
            # A 0/1 Box rather than MultiBinary: SB3's VecNormalize and VecFrameStack take Boxes only.
            "features_mask": spaces.Box(0, 1, (k,), np.int8),
            "ranges": spaces.Box(0.0, configs.camera.max_range, (w // RANGES_STRIDE,), np.float32),
            "local_map": spaces.Box(0, 255, (m, m, len(local_map_channels(configs.env.local_map_frontiers))
                                             * configs.env.local_map_scales), np.uint8),
        }
        self.dict_space = spaces.Dict({key: every[key] for key in configs.env.observation_keys})
        self.keys = tuple(self.dict_space.spaces)  # the space's (sorted) order
        if self.flatten:
            low, high = self._flat_bounds()
            self.space = spaces.Box(low, high, dtype=np.float32)
        else:
            self.space = self.dict_space

    def _flat_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lows, highs = [], []
        for key in self.keys:  # the order ``build`` concatenates in
            space = self.dict_space[key]
            if key in _PIXEL_KEYS:
                lows.append(np.zeros(space.shape).ravel())
                highs.append(np.ones(space.shape).ravel())
            else:
                lows.append(space.low.ravel())
                highs.append(space.high.ravel())
        return np.concatenate(lows).astype(np.float32), np.concatenate(highs).astype(np.float32)

    def build(self, image, odometry, pose, covariance, rows, ranges, local_map=None):
        """The observation from this step's ring image, encoder increment, SLAM pose and covariance,
        scan rows (m, 4), ranges and local map (None unless it is a key)."""
        k = self.max_detections
        n = min(len(rows), k)
        feats = np.zeros((k, 4), dtype=np.float32)
        feats[:n] = rows[:n]
        mask = np.zeros(k, dtype=np.int8)
        mask[:n] = 1
        values = {
            "image": image,
            "odometry": _bounded(odometry, ODOMETRY_BOUND),
            "pose_estimate": _bounded(pose, POSE_BOUND),
            "pose_uncertainty": _bounded(np.sqrt(np.maximum(covariance.diagonal(), 0.0)), POSE_BOUND),
            "features": np.minimum(np.maximum(feats.ravel(), self.feature_low), self.feature_high),
            "features_mask": mask,
            "ranges": ranges,
            "local_map": local_map,
        }
        obs = {key: values[key] for key in self.keys}
        if not self.flatten:
            return obs
        parts = [(obs[key].astype(np.float32) / 255.0 if key in _PIXEL_KEYS else obs[key].astype(np.float32)).ravel()
                 for key in self.keys]
        return np.concatenate(parts)


def _bounded(values: np.ndarray, bound: float) -> np.ndarray:
    """float32 copy clipped to [-bound, bound] (np.clip's Python overhead shows in step())."""
    return np.minimum(np.maximum(values, -bound), bound).astype(np.float32)
