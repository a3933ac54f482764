"""``ScoutSLAM-v0``: a tiny Scout robot explores a pymunk building while a SLAM runs in every step."""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np

from slam_gym.angles import wrap_angle
from slam_gym import metrics
from slam_gym import validation as check
from slam_gym.config import RANGES_STRIDE, Configs, make_configs
from slam_gym.envs.coverage import CoverageMap
from slam_gym.envs.local_map import RAY_STRIDE, LocalMap
from slam_gym.envs.observation import ObservationBuilder
from slam_gym.envs.slam_adapters import make_adapter
from slam_gym.ground_truth import MapView
from slam_gym.envs.trace import EpisodeTrace
from slam_gym.robot import Robot
from slam_gym.sensors import FeatureSensor, RingCamera
from slam_gym.slam_trace import SLAMInput
from slam_gym.world import WALL_CATEGORY, World


class _RenderModes(list):
    """The render modes, for ``metadata``: ``gym.make`` asks whether a ``render_mode`` is in them
    before the environment exists and, for a value that is not a string (``[1]``, ``True``),
    fails with an AttributeError of its own; a non-string is let through here, so that the
    environment's configuration refuses it with a ``ValueError`` naming ``render_mode``."""

    def __contains__(self, mode) -> bool:
        return not isinstance(mode, str) or list.__contains__(self, mode)


class ScoutSLAMEnv(gym.Env):
    """
    ## Description

    A differential-drive Scout (11 cm x 4 cm, wheels of 2 cm radius; the second paper's robot)
    drives through a building of static pymunk walls: the fixed "office" floor, a seeded "random"
    building, or a layout file. Every ``step()`` moves the robot by physics, reads its noisy wheel
    encoders and its bumper, scans wall features (range, bearing and a bar: angle and length, the
    first paper's distinctive characteristic), renders the 360-degree ring camera, and runs the
    embedded SLAM (``slam=``) on what the robot senses and nothing else. ``info`` reports how good
    the estimate is against ground truth that the SLAM never sees.

    SLAM modes: ``"ekf"``, feature CML (EKF over pose and features, JCBB data association,
    kidnap detection and guess-and-proof relocation, memory decay; first paper);
    ``"appearance"``, place nodes every 0.3 m, the KLT place sensor on ring images and a pose
    graph solved by ``estimator`` (second paper); ``"odometry"``, dead reckoning; ``None``, no
    SLAM (the estimate is the truth: an oracle for RL baselines).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: normalised [left, right] wheel speeds; 1.0 is
    ``max_wheel_speed`` rad/s (12.5 rad/s, 0.25 m/s with 2 cm wheels). Finite values outside
    [-1, 1] are clipped; NaN, infinite or wrongly shaped actions raise ``ValueError``.

    ## Observation Space

    A ``Dict`` with the keys chosen by ``observation_keys`` (the first six by default); K is
    ``max_detections`` (48), H x W is ``camera_shape`` (40 x 256):

    | key | space | meaning |
    | --- | --- | --- |
    | image | Box(0, 255, (H, W, 3), uint8) | ring camera; column c looks at heading + 2 pi c / W |
    | odometry | Box(-10, 10, (3,), float32) | this step's encoder increment [dx, dy, dtheta], robot frame |
    | pose_estimate | Box(-1e4, 1e4, (3,), float32) | the SLAM's [x, y, theta] |
    | pose_uncertainty | Box(0, 1e4, (3,), float32) | square roots of the pose covariance diagonal |
    | features | Box((4 K,), float32) | K padded scan rows [range, bearing, bar angle, bar length] |
    | features_mask | Box(0, 1, (K,), int8) | which rows are real detections |
    | ranges (opt-in) | Box(0, 40, (W / 4,), float32) | ring-camera depth every 4th column, from column 0 |
    | local_map (opt-in) | Box(0, 255, (M, M, C L), uint8) | egocentric heading-up map: free, obstacle, track, features (, frontier) |

    ``local_map`` (M is ``local_map_size``, 64, cells of ``local_map_resolution``, 0.15 m; L is
    ``local_map_scales``, 1; a second and third view are 4 and 16 times coarser; C is 4 channels a
    view, 5 with ``local_map_frontiers=True``, which adds the view's frontier cells: free floor
    next to unknown, away from obstacles, pooled into the coarse views) is drawn only from what the robot knows: its ring readings laid out from the SLAM's pose *estimate*,
    the estimated track and the SLAM's mapped features (``slam_gym.envs.local_map``); it drifts with
    the estimate and is exact with ``slam=None``.

    The Dict holds its keys in the space's (sorted) order. ``flatten_observation=True`` gives one
    float32 ``Box`` of the same values in the same order instead, for MLP policies: what
    Gymnasium's ``FlattenObservation`` gives, except that the image and the local map are scaled
    to [0, 1]; its default keys leave the image out (``FLAT_OBSERVATION_KEYS``).

    ## Rewards

    ``reward_exploration`` (1.0) per square metre of reachable floor first seen this step (within
    sensor range along the camera rays), minus ``reward_collision`` (0.1) on a step in contact
    with a wall, minus ``reward_map_error`` (1.0) times the growth of ``map_error`` this step.

    ## Starting State

    The layout's start pose (the office: (6.0, 4.7, 0.0), the south corridor, facing east), or
    ``options={"pose": (x, y, theta)}`` passed to ``reset``. The SLAM starts at the start pose
    with zero uncertainty: the map frame is the start pose. A ``"random"`` layout without
    ``layout_seed`` builds a new building from each ``reset(seed=...)``.

    ## Episode End

    No terminal states. The registered environment truncates at 1000 steps (``gym.make(...,
    max_episode_steps=N)`` changes that); ``max_episode_steps`` given to the class itself
    truncates inside the environment.

    ## Arguments

    Every keyword of ``slam_gym.config.KEYWORDS`` (an unknown keyword or a bad value raises
    ``ValueError`` naming it and what is allowed):

    - world (``WorldConfig``): ``layout`` ("office", "random" or a ``.layout`` file),
      ``layout_seed``, ``marker_spacing``, ``wall_thickness``;
    - robot (``RobotConfig``): ``encoder_noise_deg_s`` (30; the second paper sweeps 10..120),
      ``max_wheel_speed``, ``dt``, ``substeps``;
    - feature sensor (``FeatureSensorConfig``): ``sensor_range`` (3 m), ``fov_deg`` (360),
      ``sigma_range``, ``sigma_bearing_deg``, ``detection_probability``, ``clutter_rate``,
      ``feature_distinctiveness`` ("distinct", "normal" or a number in [0, 1]), ``max_detections``;
    - ring camera (``RingCameraConfig``): ``camera_shape``, ``camera_height``, ``wall_height``,
      ``elevation_min_deg``, ``elevation_max_deg``;
    - SLAM (``SlamConfig``): ``slam`` ("ekf", "appearance", "odometry", None), ``association``
      ("jcbb", "nn", "known"), ``memory_limit``, ``freshness_probability``, ``estimator``
      ("batch", "iekf", "spring"), ``slam_config`` (a ``FeatureSLAMConfig`` or
      ``AppearanceSLAMConfig``, or a nested dict of its fields: every setting of the SLAM; see
      ``slam_gym.config``). ``association``, ``memory_limit`` and ``freshness_probability``
      apply to ``slam="ekf"``, ``estimator`` to ``"appearance"``; set to other than their
      defaults for another SLAM they raise ``ValueError``;
    - environment (``EnvConfig``): ``observation_keys``, ``flatten_observation``,
      ``reward_exploration``, ``reward_collision``, ``reward_map_error``, ``max_episode_steps``,
      ``local_map_size``, ``local_map_resolution``, ``local_map_scales``, ``local_map_frontiers``,
      ``render_mode`` (None, "rgb_array", "human"),
      ``report_timing``.

    ## Reset Arguments

    ``reset(seed=None, options=None)``: ``seed`` seeds every random source of the episode
    (encoders, sensor, SLAM, a random building); ``options={"pose": (x, y, theta)}`` starts the
    robot there (``ValueError`` inside a wall or outside the building).

    ## Info

    After every ``reset`` and ``step``; plain Python scalars (``true_pose`` an array), never NaN,
    the same for the same seed and actions:

    - ``map_error``: m, RMS over the mapped features (confirmed, born from a true feature) of
      estimate vs truth; 0.0 while nothing is mapped. In the appearance mode, the landmark
      placement error of the revisited places (second paper, Fig. 6).
    - ``pose_error`` (m), ``heading_error`` (rad, absolute), ``nees`` (pose NEES; 0.0 when the
      covariance is zero).
    - ``n_features`` (mapped), ``n_forgotten`` (this step), ``n_false_associations`` (this step,
      judged by ground truth: an observation paired with a feature created from another true
      feature more than ``ground_truth.COINCIDENT_DISTANCE``, 5 cm, away, or from clutter), ``n_duplicate_features`` (mapped features whose true feature another
      mapped feature already stands for, by ground truth).
    - ``kidnapped`` (the robot was teleported since the last step), ``relocalized`` (the SLAM
      relocated itself this step), ``slam_lost`` (the SLAM believes it has lost track, from its
      own evidence: what an agent that relocates actively needs; always False for the appearance,
      odometry and oracle modes).
    - ``collision`` (in contact with a wall: the bumper), ``coverage`` (seen share of the
      reachable floor), ``coverage_m2`` (seen reachable floor, m^2), ``path_length`` (m the robot
      truly travelled this episode), ``true_pose``.
    - with ``report_timing=True`` also ``slam_ms`` and ``step_ms`` (wall clock, so off by default).

    ## Public Methods and Attributes

    ``teleport(x, y, theta)``, ``sample_free_pose(rng)``, ``estimated_map()``, ``episode_steps``,
    ``world``, ``camera``, ``true_pose``, ``slam``, ``trace``, ``coverage``, ``local_map`` (None
    unless it is an observation key), ``configs``; ``slam_input``
    (``slam_gym.slam_trace.SLAMInput``: what the SLAM was given this step, with the truth beside
    it), ``slam_start`` and ``slam_seed`` (the SLAM's start pose and random seed this episode),
    which ``slam_gym.wrappers.RecordSLAMTrace`` writes to a trace file for ``slam-gym replay``.

    ## Version History

    - v0: the initial version. The ``slam_config`` keyword and the ``slam``, ``camera``, ``trace``
      and ``coverage`` attributes were added to it without a version change: episodes run as
      before, with headings and the values computed from them equal to the last bit or two
      (one angle-wrapping formula throughout; ``CHANGELOG.md``). The feature SLAM's estimates
      then changed (the world and the robot run as before under the same actions; the sensor's
      noise draws shift by one scan): the reset scans at the start pose (the reset
      observation holds that scan), wall contacts correct the odometry's mean, the filter uses
      first-estimate Jacobians (then the right-invariant EKF, and a body wedged between walls
      keeps its heading), ambiguous observations become candidates and duplicate features
      are merged; ``info`` gained ``slam_lost`` and ``n_duplicate_features`` and the environment
      ``slam_input``, ``slam_seed``, ``slam_start``. Later additions within v0, which leave the
      feature SLAM's estimates as they are (details in ``CHANGELOG.md``): the opt-in
      ``local_map`` observation with ``local_map_size``, ``local_map_resolution``,
      ``local_map_scales`` and ``local_map_frontiers``;
      ``info["coverage_m2"]`` and ``info["path_length"]``; ``features_mask`` as a 0/1 int8
      ``Box`` (same values) for SB3's wrappers; Dict and flat observations in the space's sorted
      key order, and a flat default without the image; ``metadata["render_fps"]`` = ``1 / dt``;
      ``reset`` options checked; and, past 400 nodes (about 4,800 steps), appearance estimates
      from windowed re-solves (within 0.25 m of whole solves in the test with a 40-node window),
      with the newest of place candidates at equal descriptor distance first.

    ## References

    - I. Kahn and Y. Mazor, "Biologically Inspired Machines: Mapping and Localization", MIT, 2002
      (the first paper).
    - P. E. Rybski, S. I. Roumeliotis, M. Gini and N. Papanikolopoulos, "A Comparison of Maximum
      Likelihood Methods for Appearance-Based Minimalistic SLAM", ICRA 2004 (the second paper).
    - J. Neira and J. D. Tardos, "Data association in stochastic mapping using the joint
      compatibility test", IEEE Trans. Robotics and Automation 17(6), 2001.
    """

    metadata = {"render_modes": _RenderModes(["rgb_array", "human"]), "render_fps": 10}

    def __init__(self, **kwargs: Any):
        self.configs: Configs = make_configs(**kwargs)
        # One rendered frame per step: the window and recorded videos run at simulated speed.
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.configs.robot.dt}
        self.render_mode = self.configs.env.render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._observations = ObservationBuilder(self.configs)
        self.observation_space = self._observations.space
        self._world: World | None = None
        self._adapter = None
        self.trace = EpisodeTrace()  # empty until the first reset
        self.slam_input: SLAMInput | None = None
        self.slam_seed: int | None = None
        self.slam_start: np.ndarray | None = None
        self.coverage: CoverageMap | None = None
        self.local_map: LocalMap | None = None
        self._window = None
        self._steps = 0

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        pose_option = _checked_options(options)  # before any state changes
        super().reset(seed=seed)
        cfg = self.configs
        streams = self.np_random.integers(0, 2**63 - 1, size=4)
        self._motion_rng, self._sensor_rng, self._slam_rng = (np.random.default_rng(s) for s in streams[:3])
        self.slam_seed = int(streams[2])  # what a replay of this episode seeds the SLAM with
        if self._world is None or not cfg.world.fixed:
            self._build_world(int(streams[3] % (2**31)))
        start = self._world.start
        if pose_option is not None:
            start = self._checked_pose(*pose_option)
        self._robot.set_pose(*start)
        self._steps = 0
        self._kidnap_pending = False
        self.coverage = CoverageMap(self._world.occupancy, cfg.sensor.max_range)
        self._adapter = make_adapter(cfg, self._slam_rng)
        if hasattr(self._adapter, "bind"):
            self._adapter.bind(self._world.features.positions)
        pose = self._robot.pose
        rows, true_ids = self._sensor.scan(pose, self._sensor_rng)
        cast = self._camera.cast(pose)
        self._ranges = cast[1][::RANGES_STRIDE].astype(np.float32)
        self._image = self._camera.render(pose, cast) if self._needs_image else None
        self.slam_start = np.array(start, dtype=float)
        self.slam_input = SLAMInput(np.zeros(3), np.zeros((3, 3)), rows[:, :2], rows[:, 2:], False, np.zeros((0, 2)),
                                    true_ids, pose)
        out = self._adapter.reset(self.slam_start, self._image, pose, rows, true_ids)
        self.trace = EpisodeTrace()
        self.trace.record(self._robot.pose, out.pose)
        self._odometry = np.zeros(3)
        self.coverage.mark(self._robot.pose, cast)
        self._map_error = 0.0
        self._view = None  # the map view the map error and duplicate count were computed on
        self._path_length = 0.0
        self._last_xy = (pose[0], pose[1])  # path_length counts travel, not teleports
        info = self._info(out, collided=False, kidnapped=False)
        if self.render_mode == "human":
            self.render()
        if "local_map" in cfg.env.observation_keys:
            self.local_map = LocalMap(cfg.env.local_map_size, cfg.env.local_map_resolution, cfg.sensor.max_range,
                                      self._camera.ray_angles(0.0)[::RAY_STRIDE], cfg.env.local_map_scales,
                                      cfg.env.local_map_frontiers)
            self.local_map.reset(out.pose)
            self.local_map.integrate(out.pose, cast[1][::RAY_STRIDE])
        return self._observation(out, rows), info

    def step(self, action):
        self._require_reset("step()")
        t0 = time.perf_counter()
        action = self._checked_action(action)
        motion = self._robot.step(action, self._motion_rng)
        self._odometry = motion.odometry
        pose = self._robot.pose
        rows, true_ids = self._sensor.scan(pose, self._sensor_rng)
        cast = self._camera.cast(pose)
        self._ranges = cast[1][::RANGES_STRIDE].astype(np.float32)
        self._image = self._camera.render(pose, cast) if self._needs_image else None
        self.slam_input = SLAMInput(motion.odometry, motion.covariance, rows[:, :2], rows[:, 2:], motion.collided,
                                    motion.contact_normals, true_ids, pose)
        t1 = time.perf_counter()
        out = self._adapter.step(motion, rows, true_ids, self._image, pose)
        slam_ms = (time.perf_counter() - t1) * 1e3
        new_cells = self.coverage.mark(pose, cast)
        kidnapped = self._kidnap_pending
        self._kidnap_pending = False
        self._steps += 1
        self._path_length += math.hypot(pose[0] - self._last_xy[0], pose[1] - self._last_xy[1])
        self._last_xy = (pose[0], pose[1])
        previous_map_error = self._map_error
        info = self._info(out, collided=motion.collided, kidnapped=kidnapped, truth=pose)
        if self.local_map is not None:
            self.local_map.integrate(out.pose, cast[1][::RAY_STRIDE])
        self.trace.record(pose, out.pose, out.relocalized)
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
        if self.render_mode == "human":
            self.render()
        return self._observation(out, rows), float(reward), False, bool(truncated), info

    def render(self):
        """The top-down frame (``slam_gym.render.render_frame``) for "rgb_array"; shown in a window
        for "human"."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        self._require_reset("render()")
        from slam_gym.render import render_frame

        ring = self._image if self._image is not None else self._camera.render(self.true_pose)
        frame = render_frame(self._world, self.trace, self.coverage.seen, self.estimated_map(), self.true_pose,
                             self.configs.robot, ring)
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

    # ------------------------------------------------------------------ public extras
    def teleport(self, x: float, y: float, theta: float) -> None:
        """Move the robot without telling the SLAM (a kidnap); ``info["kidnapped"]`` marks the
        next step. A pose inside a wall or outside the building raises ``ValueError``."""
        self._require_reset("teleport()")
        pose = self._checked_pose(x, y, theta)
        self._robot.set_pose(*pose)
        self._last_xy = pose[:2]
        self._kidnap_pending = True
        self.trace.kidnaps.append(np.array(pose[:2]))

    def sample_free_pose(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A random pose where the robot fits (reachable floor, uniform heading), drawn from ``rng``."""
        self._require_reset("sample_free_pose()")
        while True:
            pose = self._world.sample_free_pose(rng)
            if self._pose_is_free(*pose):
                return pose

    def estimated_map(self) -> MapView:
        """The SLAM's current map: estimated feature (or, in the appearance mode, landmark)
        positions and covariances and, row by row, the true position each one should match (NaN
        for features born from clutter). Empty for ``slam="odometry"`` and ``slam=None``."""
        self._require_reset("estimated_map()")
        return self._adapter.map()

    @property
    def world(self) -> World:
        """The current building (``slam_gym.world.World``): layout, walls, true features, pymunk
        space, occupancy grid. None before the first reset."""
        return self._world

    @property
    def camera(self) -> RingCamera:
        """The ring camera of the current building; ``camera.render(pose)`` renders any pose."""
        self._require_reset("camera")
        return self._camera

    @property
    def episode_steps(self) -> int:
        """Steps since the last ``reset``."""
        return self._steps

    @property
    def true_pose(self) -> np.ndarray:
        """The robot's true pose [x, y, theta] (ground truth; the SLAM never reads it)."""
        self._require_reset("true_pose")
        return self._robot.pose

    @property
    def slam(self):
        """The SLAM object running inside ``step()``: ``slam_gym.slam.FeatureSLAM`` ("ekf"),
        ``slam_gym.slam.appearance.AppearanceSLAM`` ("appearance"),
        ``slam_gym.odometry.DeadReckoning`` ("odometry") or None."""
        self._require_reset("slam")
        return self._adapter.slam

    @property
    def spec(self):
        """The ``EnvSpec`` ``gym.make`` made this environment from (None for a direct construction).
        Tuple keyword values are kept as lists, so that ``EnvSpec.to_json()`` / ``from_json()``
        round-trip to an equal spec."""
        return self._spec

    @spec.setter
    def spec(self, value) -> None:
        if value is not None and value.kwargs:
            import dataclasses

            value = dataclasses.replace(value, kwargs=check.json_native(value.kwargs))
        self._spec = value

    _spec = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_window"] = None  # a pygame window does not pickle; the copy opens its own
        return state

    def _require_reset(self, what: str) -> None:
        if getattr(self, "_world", None) is None:
            raise gym.error.ResetNeeded(f"call reset() before {what}")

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
        self._robot = Robot(cfg.robot, self._world.space, self._world.start, self._world.wall_radius)
        self._sensor = FeatureSensor(cfg.sensor, self._world.features, self._world.space, WALL_CATEGORY)
        self._camera = RingCamera(cfg.camera, self._world.walls)

    def _checked_action(self, action) -> np.ndarray:
        try:
            a = np.asarray(action)
        except (TypeError, ValueError):
            a = None
        if a is not None and a.dtype.kind == "O":  # Fractions, Decimals, numbers of mixed types
            try:
                a = np.array([float(v) for v in a.ravel()]).reshape(a.shape) if a.ndim else np.array(float(a.item()))
            except (TypeError, ValueError):
                a = None
        if a is None or a.dtype.kind not in "iuf":  # strings, complex numbers, booleans, ragged lists
            raise ValueError(f"action must be two real numbers [left, right], got {action!r}") from None
        a = a.astype(np.float64, copy=False)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) [left, right wheel speed], got shape {a.shape}")
        if not (math.isfinite(a[0]) and math.isfinite(a[1])):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        return np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip's wrapper costs more than the work

    def _checked_pose(self, x, y, theta) -> tuple[float, float, float]:
        try:
            pose = tuple(float(v) for v in (x, y, theta))
        except (TypeError, ValueError):
            raise ValueError(f"pose must be three numbers (x, y, theta), got {(x, y, theta)!r}") from None
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"pose must be finite, got {pose}")
        # the physics adds each step's turn to the body's angle: a heading of 1e300 would never move
        pose = (pose[0], pose[1], wrap_angle(pose[2]))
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

    def _info(self, out, collided: bool, kidnapped: bool, truth=None) -> dict:
        truth = self._robot.pose if truth is None else truth  # pymunk's pose read is not free
        err = metrics.pose_error(out.pose, truth)
        view = self.estimated_map()
        if view is not self._view:  # an adapter that keeps its map between steps keeps its view
            self._view = view
            self._map_error = metrics.map_rmse(view.positions, view.true_positions)
            self._duplicates = metrics.n_duplicates(view.true_ids)
        return {
            "map_error": self._map_error,
            "pose_error": float(math.hypot(err[0], err[1])),
            "heading_error": float(abs(err[2])),
            "n_features": int(len(view.positions)),
            "n_forgotten": int(out.n_forgotten),
            "n_false_associations": int(out.n_false_associations),
            "kidnapped": bool(kidnapped),
            "relocalized": bool(out.relocalized),
            "slam_lost": bool(out.lost),
            "n_duplicate_features": self._duplicates,
            "nees": metrics.nees(err, out.covariance),
            "collision": bool(collided),
            "coverage": self.coverage.fraction,
            "coverage_m2": self.coverage.area_seen,
            "path_length": float(self._path_length),
            "true_pose": truth.astype(np.float64),
        }

    def _observation(self, out, rows):
        local = None if self.local_map is None else self.local_map.observation(out.pose, self._view.positions)
        return self._observations.build(self._image, self._odometry, out.pose, out.covariance, rows, self._ranges,
                                        local)


RESET_OPTIONS = ("pose",)


def _checked_options(options):
    """The ``pose`` of ``reset(options=...)``, or None; anything else is a ``ValueError``."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict with the keys {RESET_OPTIONS} or None, got {options!r}")
    unknown = sorted(set(options) - set(RESET_OPTIONS), key=str)
    if unknown:
        raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; accepted: {RESET_OPTIONS} "
                         "(pose: (x, y, theta))")
    if "pose" not in options:
        return None
    pose = options["pose"]
    if isinstance(pose, (str, bytes)) or not hasattr(pose, "__len__") or len(pose) != 3:
        raise ValueError(f"reset option pose must be three numbers (x, y, theta), got {pose!r}")
    return tuple(pose)
