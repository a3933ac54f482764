"""ScoutSLAM-v0: a tiny Scout robot explores a pymunk building while a SLAM runs in every step.

## Description

A differential-drive Scout (11 cm x 4 cm, second paper) drives through a building of static
pymunk walls (the fixed "office" floor, seeded "random" buildings or a layout file). Every
``step()`` moves the robot by physics, reads its noisy wheel encoders, scans wall features
(range, bearing and a bar: angle and length, first paper), renders the 360-degree ring camera,
and runs the embedded SLAM (``slam=``) on what the robot senses: encoders, bumper (``info["collision"]``;
the feature SLAM does not trust a bumped step's travel), feature scan and camera. ``info`` reports
how good the estimate is against ground truth that the SLAM never sees.

## Action Space

``Box(-1, 1, (2,), float32)``: normalised [left, right] wheel speeds; 1.0 is
``max_wheel_speed`` rad/s (0.25 m/s with 2 cm wheels). Finite values outside [-1, 1] are
clipped; NaN, infinite or wrongly shaped actions raise ``ValueError``.

## Observation Space

A ``Dict`` with the keys chosen by ``observation_keys`` (all by default):

| key | space | meaning |
| --- | --- | --- |
| image | Box(0, 255, (H, W, 3), uint8) | ring camera, column c looks at heading + 2 pi c / W |
| odometry | Box((3,), float32) | this step's encoder increment [dx, dy, dtheta], robot frame |
| pose_estimate | Box((3,), float32) | the SLAM's [x, y, theta] |
| pose_uncertainty | Box((3,), float32) | square roots of the pose covariance diagonal |
| features | Box((4 K,), float32) | K padded scan rows [range, bearing, bar_angle, bar_length] |
| features_mask | MultiBinary(K) | which rows are real detections |
| ranges (optional) | Box(0, 40, (W/4,), float32) | ring-camera depth every 4th column, from column 0 |

``flatten_observation=True`` gives one float32 vector of the same keys instead.

## Rewards

``reward_exploration`` per square metre of reachable floor first seen this step (within sensor
range along the camera rays), minus ``reward_collision`` on steps in contact with a wall, minus
``reward_map_error`` times the growth of ``map_error`` this step.

## Episode End

No terminal states. The registered env truncates at 1000 steps (``gym.make(...,
max_episode_steps=N)`` changes that); ``max_episode_steps`` passed to the class directly truncates
inside the env.

## Info

``map_error`` (m, RMS over mapped true features of estimate vs truth; 0.0 while nothing is
mapped), ``pose_error`` (m), ``heading_error`` (rad, absolute), ``n_features``, ``n_forgotten``
(this step), ``n_false_associations`` (this step, judged by ground truth), ``kidnapped`` (the
robot was teleported since the last step), ``relocalized`` (the SLAM relocated itself this step),
``nees`` (pose NEES; 0.0 when the covariance is zero), ``collision``, ``coverage`` (fraction of the
reachable floor seen), ``true_pose``; with ``report_timing=True`` also ``slam_ms`` and ``step_ms``.

## Arguments

Every keyword of ``slam_gym.config.KEYWORDS``: ``layout``, ``slam``, ``association``,
``memory_limit``, ``freshness_probability``, ``estimator``, ``encoder_noise_deg_s``,
``feature_distinctiveness``, ``camera_shape``, ``render_mode``, ``max_episode_steps`` and the
component settings documented on ``WorldConfig``, ``RobotConfig``, ``FeatureSensorConfig``,
``RingCameraConfig``, ``SlamConfig`` and ``EnvConfig``. Unknown keywords and bad values raise
``ValueError`` naming them and what is allowed.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.linalg.lapack import dgesv as _dgesv

from slam_gym.config import RANGES_STRIDE, Configs, make_configs
from slam_gym.envs.estimators import make_estimator
from slam_gym.odometry import wrap_angle
from slam_gym.robot import Robot
from slam_gym.sensors import FeatureSensor, RingCamera
from slam_gym.world import WALL_CATEGORY, World

_POSE_BOUND = 1e4
_ODOMETRY_BOUND = 10.0
_COVERAGE_COLUMN_STRIDE = 2
_COVERAGE_SAMPLE_SPACING = 0.1


class ScoutSLAMEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, **kwargs: Any):
        self.configs: Configs = make_configs(**kwargs)
        cfg = self.configs
        self.render_mode = cfg.env.render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._dict_space = self._make_dict_space()
        if cfg.env.flatten_observation:
            low, high = self._flat_bounds()
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        else:
            self.observation_space = self._dict_space
        self._world: World | None = None
        self._window = None
        self._steps = 0

    # ------------------------------------------------------------------ spaces
    def _make_dict_space(self) -> spaces.Dict:
        cfg = self.configs
        k = cfg.sensor.max_detections
        h, w = cfg.camera.shape
        feature_low = np.tile(np.array([0.0, -np.pi, -np.pi / 2, 0.0], np.float32), k)
        feature_high = np.tile(np.array([cfg.sensor.max_range + 1.0, np.pi, np.pi / 2, 5.0], np.float32), k)
        all_spaces = {
            "image": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "odometry": spaces.Box(-_ODOMETRY_BOUND, _ODOMETRY_BOUND, (3,), np.float32),
            "pose_estimate": spaces.Box(-_POSE_BOUND, _POSE_BOUND, (3,), np.float32),
            "pose_uncertainty": spaces.Box(0.0, _POSE_BOUND, (3,), np.float32),
            "features": spaces.Box(feature_low, feature_high, dtype=np.float32),
            "features_mask": spaces.MultiBinary(k),
            "ranges": spaces.Box(0.0, cfg.camera.max_range, (w // RANGES_STRIDE,), np.float32),
        }
        self._feature_low, self._feature_high = feature_low, feature_high
        return spaces.Dict({key: all_spaces[key] for key in cfg.env.observation_keys})

    def _flat_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lows, highs = [], []
        for key in self.configs.env.observation_keys:  # the order _observation concatenates in
            space = self._dict_space[key]
            if key == "image":
                lows.append(np.zeros(space.shape).ravel())
                highs.append(np.ones(space.shape).ravel())
            elif isinstance(space, spaces.MultiBinary):
                lows.append(np.zeros(space.n))
                highs.append(np.ones(space.n))
            else:
                lows.append(space.low.ravel())
                highs.append(space.high.ravel())
        return np.concatenate(lows).astype(np.float32), np.concatenate(highs).astype(np.float32)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        cfg = self.configs
        streams = self.np_random.integers(0, 2**63 - 1, size=4)
        self._motion_rng, self._sensor_rng, self._slam_rng = (np.random.default_rng(s) for s in streams[:3])
        if self._world is None or not cfg.world.fixed:
            self._build_world(int(streams[3] % (2**31)))
        else:
            self._robot.set_pose(*self._world.layout.start)
        start = self._world.layout.start
        if options and "pose" in options:
            start = self._checked_pose(*options["pose"])
        self._robot.set_pose(*start)
        self._steps = 0
        self._kidnap_pending = False
        self._seen = np.zeros(self._world.occupancy.shape, dtype=bool)
        self._n_seen = 0  # == count_nonzero(self._seen), kept by _mark_seen
        self._reachable_flat = self._world.occupancy.reachable.reshape(-1)
        self._n_reachable = max(int(self._reachable_flat.sum()), 1)
        self._coverage_steps = np.arange(0.0, cfg.sensor.max_range, _COVERAGE_SAMPLE_SPACING)
        self._estimator = make_estimator(cfg, self._slam_rng)
        if hasattr(self._estimator, "bind"):
            self._estimator.bind(self._world.features.positions)
        cast = self._camera.cast(self._robot.pose)
        self._ranges = cast[1][::RANGES_STRIDE].astype(np.float32)
        self._image = self._camera.render(self._robot.pose, cast) if self._needs_image else None
        out = self._estimator.reset(np.array(start, dtype=float), self._image, self._robot.pose)
        self._true_path = [self._robot.pose[:2].copy()]
        self._est_path = [out.pose[:2].copy()]
        self._kidnap_marks: list[np.ndarray] = []
        self._relocation_marks: list[np.ndarray] = []
        self._odometry = np.zeros(3)
        rows = np.zeros((0, 4))
        true_ids = np.zeros(0, dtype=np.intp)
        self._mark_seen(self._robot.pose, cast)
        self._map_error = 0.0
        info = self._info(out, rows, true_ids, collided=False, kidnapped=False)
        self._last = (out, rows)
        return self._observation(out, rows), info

    def step(self, action):
        if self._world is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        t0 = time.perf_counter()
        action = self._checked_action(action)
        motion = self._robot.step(action, self._motion_rng)
        self._odometry = motion.odometry
        pose = self._robot.pose
        rows, true_ids = self._sensor.scan(pose, self._sensor_rng)
        cast = self._camera.cast(pose)
        self._ranges = cast[1][::RANGES_STRIDE].astype(np.float32)
        self._image = self._camera.render(pose, cast) if self._needs_image else None
        t1 = time.perf_counter()
        out = self._estimator.step(motion, rows, true_ids, self._image, pose)
        slam_ms = (time.perf_counter() - t1) * 1e3
        new_cells = self._mark_seen(pose, cast)
        kidnapped = self._kidnap_pending
        self._kidnap_pending = False
        self._steps += 1
        previous_map_error = self._map_error
        info = self._info(out, rows, true_ids, collided=motion.collided, kidnapped=kidnapped, truth=pose)
        self._true_path.append(pose[:2].copy())
        self._est_path.append(out.pose[:2].copy())
        if out.relocalized:
            self._relocation_marks.append(out.pose[:2].copy())
        cfg = self.configs.env
        reward = (
            cfg.reward_exploration * new_cells * self._world.occupancy.cell_area
            - cfg.reward_collision * float(motion.collided)
            - cfg.reward_map_error * max(0.0, info["map_error"] - previous_map_error)
        )
        truncated = cfg.max_episode_steps is not None and self._steps >= cfg.max_episode_steps
        if cfg.report_timing:
            info["slam_ms"] = slam_ms
            info["step_ms"] = (time.perf_counter() - t0) * 1e3
        self._last = (out, rows)
        if self.render_mode == "human":
            self.render()
        return self._observation(out, rows), float(reward), False, bool(truncated), info

    def teleport(self, x: float, y: float, theta: float) -> None:
        """Move the robot without telling the SLAM (a kidnap); ``info["kidnapped"]`` marks the
        next step. A pose inside a wall or outside the building raises ``ValueError``."""
        if self._world is None:
            raise gym.error.ResetNeeded("call reset() before teleport()")
        pose = self._checked_pose(x, y, theta)
        self._robot.set_pose(*pose)
        self._kidnap_pending = True
        self._kidnap_marks.append(np.array(pose[:2]))

    def sample_free_pose(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A random pose where the robot fits (reachable floor), drawn from ``rng``."""
        while True:
            pose = self._world.sample_free_pose(rng)
            if self._pose_is_free(*pose):
                return pose

    @property
    def world(self) -> World:
        return self._world

    def estimated_map(self):
        """The SLAM's current map as ``slam_gym.envs.estimators.MapView``: estimated feature (or
        landmark) positions and covariances, and row by row the true position each one should match
        (NaN for features born from clutter). Empty for ``slam="odometry"`` and ``slam=None``."""
        if self._world is None:
            raise gym.error.ResetNeeded("call reset() before estimated_map()")
        return self._estimator.map()

    @property
    def true_pose(self) -> np.ndarray:
        return self._robot.pose

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        from slam_gym.render import render_frame

        frame = render_frame(self)
        if self.render_mode == "rgb_array":
            return frame
        from slam_gym.render import show_in_window

        self._window = show_in_window(self._window, frame, self.metadata["render_fps"])
        return None

    def close(self):
        if self._window is not None:
            from slam_gym.render import close_window

            close_window(self._window)
            self._window = None

    # ------------------------------------------------------------------ internals
    @property
    def _needs_image(self) -> bool:
        return (
            "image" in self.configs.env.observation_keys
            or self.configs.slam.slam == "appearance"
            or self.render_mode is not None
        )

    def _build_world(self, episode_seed: int) -> None:
        cfg = self.configs
        self._world = World.build(cfg.world, episode_seed, cfg.robot.radius)
        self._robot = Robot(cfg.robot, self._world.space, self._world.layout.start)
        self._sensor = FeatureSensor(cfg.sensor, self._world.features, self._world.space, WALL_CATEGORY)
        self._camera = RingCamera(cfg.camera, self._world.walls)

    def _checked_action(self, action) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action must be two numbers [left, right], got {action!r}") from None
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) [left, right wheel speed], got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a.tolist()}")
        return np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip's wrapper costs more than the work

    def _checked_pose(self, x, y, theta) -> tuple[float, float, float]:
        try:
            pose = tuple(float(v) for v in (x, y, theta))
        except (TypeError, ValueError):
            raise ValueError(f"pose must be three numbers (x, y, theta), got {(x, y, theta)!r}") from None
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"pose must be finite, got {pose}")
        if not self._world.inside(pose[0], pose[1]):
            raise ValueError(f"pose {pose[:2]} is outside the building {self._world.layout.bounds}")
        if not self._pose_is_free(*pose):
            raise ValueError(f"pose {pose} puts the robot inside a wall")
        return pose

    def _pose_is_free(self, x: float, y: float, theta: float) -> bool:
        body = self._robot.body
        saved = (body.position, body.angle)
        body.position, body.angle = (x, y), theta
        self._world.space.reindex_shapes_for_body(body)
        overlaps = self._world.space.shape_query(self._robot.shape)
        body.position, body.angle = saved
        self._world.space.reindex_shapes_for_body(body)
        return not any(hit.contact_point_set.points for hit in overlaps)

    def _mark_seen(self, pose, cast) -> int:
        """Mark reachable cells along the camera rays within sensor range; count the new ones."""
        directions, dist, _, _ = cast
        directions = directions[::_COVERAGE_COLUMN_STRIDE]
        reach = np.minimum(dist[::_COVERAGE_COLUMN_STRIDE], self.configs.sensor.max_range)
        along = self._coverage_steps[None, :] * (self._coverage_steps[None, :] <= reach[:, None])  # (R, S)
        grid = self._world.occupancy
        rows, cols = self._seen.shape
        # OccupancyGrid.cell_of, one coordinate at a time: truncation equals its floor once clipped.
        c = ((pose[0] + along * directions[:, 0:1]) - grid.origin[0]) / grid.resolution
        r = ((pose[1] + along * directions[:, 1:2]) - grid.origin[1]) / grid.resolution
        flat = (np.minimum(np.maximum(r.astype(np.intp), 0), rows - 1) * cols
                + np.minimum(np.maximum(c.astype(np.intp), 0), cols - 1))
        flat = flat.ravel()
        seen = self._seen.reshape(-1)
        fresh = flat[self._reachable_flat[flat] & ~seen[flat]]
        if len(fresh) == 0:
            return 0
        fresh = np.unique(fresh)
        seen[fresh] = True
        self._n_seen += len(fresh)
        return int(len(fresh))

    def _info(self, out, rows, true_ids, collided: bool, kidnapped: bool, truth=None) -> dict:
        truth = self._robot.pose if truth is None else truth  # pymunk's pose read is not free
        est, cov = out.pose, out.covariance
        err = np.array([est[0] - truth[0], est[1] - truth[1], float(wrap_angle(est[2] - truth[2]))])
        nees = 0.0
        if cov.any():
            # LAPACK's general solve (what np.linalg.solve calls) without numpy's wrapper overhead.
            _, _, x, singular = _dgesv(cov, err)
            nees = 0.0 if singular else float(err @ x)
        view = self.estimated_map()
        mapped = np.isfinite(view.true_positions[:, 0])
        if mapped.any():
            diff = view.positions[mapped] - view.true_positions[mapped]
            self._map_error = math.sqrt(float(np.vdot(diff, diff)) / len(diff))
        else:
            self._map_error = 0.0
        return {
            "map_error": self._map_error,
            "pose_error": float(math.hypot(err[0], err[1])),
            "heading_error": float(abs(err[2])),
            "n_features": int(len(view.positions)),
            "n_forgotten": int(out.n_forgotten),
            "n_false_associations": int(out.n_false_associations),
            "kidnapped": bool(kidnapped),
            "relocalized": bool(out.relocalized),
            "nees": nees if math.isfinite(nees) else 0.0,
            "collision": bool(collided),
            "coverage": float(self._n_seen / self._n_reachable),
            "true_pose": truth.astype(np.float64),
        }

    def _observation(self, out, rows):
        cfg = self.configs
        k = cfg.sensor.max_detections
        n = min(len(rows), k)
        feats = np.zeros((k, 4), dtype=np.float32)
        feats[:n] = rows[:n]
        mask = np.zeros(k, dtype=np.int8)
        mask[:n] = 1
        values = {
            "image": self._image,
            "odometry": _bounded(self._odometry, _ODOMETRY_BOUND),
            "pose_estimate": _bounded(out.pose, _POSE_BOUND),
            "pose_uncertainty": _bounded(np.sqrt(np.maximum(out.covariance.diagonal(), 0.0)), _POSE_BOUND),
            "features": np.minimum(np.maximum(feats.ravel(), self._feature_low), self._feature_high),
            "features_mask": mask,
            "ranges": self._ranges,
        }
        obs = {key: values[key] for key in cfg.env.observation_keys}
        if not cfg.env.flatten_observation:
            return obs
        parts = [
            (obs[key].astype(np.float32) / 255.0).ravel() if key == "image" else obs[key].astype(np.float32).ravel()
            for key in cfg.env.observation_keys
        ]
        return np.concatenate(parts)


def _bounded(values: np.ndarray, bound: float) -> np.ndarray:
    """float32 copy clipped to [-bound, bound] (np.clip's Python overhead shows in step())."""
    return np.minimum(np.maximum(values, -bound), bound).astype(np.float32)
