"""From ``gym.make`` keywords to one validated, frozen configuration per component.

``make_configs(**kwargs)`` splits the keywords of ``ScoutSLAM-v0`` among the world, robot,
feature sensor, ring camera, SLAM and environment configurations; an unknown keyword raises
``ValueError`` listing every allowed one, and each component rejects its own bad values.

The SLAM's own configuration (``slam_config``: a ``FeatureSLAMConfig`` for ``slam="ekf"``, an
``AppearanceSLAMConfig`` for ``slam="appearance"``, or a nested dict of their fields) is resolved
here too, so that ``Configs.slam.slam_config`` is exactly what runs:

- The shortcut keywords ``association``, ``memory_limit``, ``freshness_probability`` (feature
  SLAM) and ``estimator`` (appearance SLAM) fill the settings a ``slam_config`` dict leaves out.
  A setting given in both places must agree, or it is a ``ValueError``; an instance (of the whole
  configuration or of a group) sets every one of its fields, so a shortcut keyword given with it
  must repeat its value.
- The feature SLAM's sensor model is the simulated feature sensor's (bar noise, range, field of
  view) unless ``slam_config`` gives one: a ``SensorModel`` is used as it is, a dict changes only
  the fields it names.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

from slam_gym import validation as check
from slam_gym.robot import RobotConfig
from slam_gym.sensors.feature_sensor import FeatureSensorConfig
from slam_gym.sensors.ring_camera import RingCameraConfig
from slam_gym.slam.config import ASSOCIATIONS, ESTIMATORS, FeatureSLAMConfig, MemoryConfig, SensorModel
from slam_gym.world import WorldConfig

SLAM_MODES = ("ekf", "appearance", "odometry", None)
OBSERVATION_KEYS = ("image", "odometry", "pose_estimate", "pose_uncertainty", "features", "features_mask")
FLAT_OBSERVATION_KEYS = tuple(key for key in OBSERVATION_KEYS if key != "image")  # the flat default
# Keys a user may add: "ranges" is the ring camera's depth (distance to the wall along every
# ``RANGES_STRIDE``-th column), a coarse 360-degree range ring for obstacle-aware policies;
# "local_map" is an egocentric top-down grid built from the pose estimate and the robot's own
# readings (``slam_gym.envs.local_map``), for exploration policies.
OPTIONAL_OBSERVATION_KEYS = ("ranges", "local_map")
RANGES_STRIDE = 4
RENDER_MODES = (None, "rgb_array", "human")


@dataclass(frozen=True)
class SlamConfig:
    """Which SLAM runs inside ``step()`` and its settings.

    slam: "ekf" (feature CML, first paper), "appearance" (ring-camera place recognition and a
        pose graph, second paper), "odometry" (dead reckoning from the encoders) or None (no
        SLAM: the pose estimate is the ground truth, an oracle for RL baselines).
    association: "jcbb", "nn" or "known" (simulator identities, the first paper's baseline).
    memory_limit: most features the map may hold (None: unlimited).
    freshness_probability: chance a new feature gets a decaying freshness function.
    estimator: pose-graph estimator of the appearance mode: "batch", "iekf" or "spring".
    slam_config: the whole configuration of the SLAM (``FeatureSLAMConfig`` or
        ``AppearanceSLAMConfig``, or a nested dict of its fields); ``make_configs`` resolves it
        with the keywords above (module docstring), so after it this is what runs (None for
        "odometry" and None).
    """

    slam: str | None = "ekf"
    association: str = FeatureSLAMConfig.association
    memory_limit: int | None = MemoryConfig.limit
    freshness_probability: float = MemoryConfig.freshness_probability
    estimator: str = ESTIMATORS[0]
    slam_config: Any = None

    def __post_init__(self) -> None:
        check.choice("slam", self.slam, SLAM_MODES)
        check.choice("association", self.association, ASSOCIATIONS)
        check.optional_integer("memory_limit", self.memory_limit, 1)
        check.number("freshness_probability", self.freshness_probability, 0.0, 1.0)
        check.choice("estimator", self.estimator, ESTIMATORS)
        if self.slam_config is not None and self.slam not in ("ekf", "appearance"):
            raise ValueError(f"slam_config is for slam='ekf' or slam='appearance', not slam={self.slam!r}")


@dataclass(frozen=True)
class EnvConfig:
    """Observation, reward, episode and rendering settings of ``ScoutSLAM-v0``.

    observation_keys: which entries the Dict observation holds (any of ``OBSERVATION_KEYS`` and
        ``OPTIONAL_OBSERVATION_KEYS``; None, the default, is ``OBSERVATION_KEYS``, and with
        ``flatten_observation`` ``FLAT_OBSERVATION_KEYS``: without the image, whose 30,720 float32
        values would swamp a flat vector and an off-policy replay buffer).
    flatten_observation: give one float32 vector of those keys instead (MLP policies): the Dict
        observation's values in its space's (sorted) key order, as Gymnasium's
        ``FlattenObservation`` gives them, except that the uint8 image and local map are scaled
        to [0, 1].
    reward_exploration: reward per square metre of newly seen floor; reward_collision: penalty
        per step in contact with a wall; reward_map_error: penalty per metre of map-error growth.
    max_episode_steps: truncation inside the env (None: only the registered TimeLimit, 1000).
    local_map_size: cells per side of the ``local_map`` observation (even, 8 to 256).
    local_map_resolution: metres per ``local_map`` cell (0.02 to 2).
    local_map_scales: views the ``local_map`` stacks (1 to 3), each 4 times coarser than the
        last, 4 channels each, 5 with ``local_map_frontiers`` (``slam_gym.envs.local_map``).
    local_map_frontiers: add a fifth channel to each ``local_map`` view, its frontier cells (free
        floor next to unknown, away from obstacles; a coarse view's cell is one if any finer cell
        it covers is; ``slam_gym.envs.local_map``).
    render_mode: None, "rgb_array" (top-down frame with the ring strip) or "human" (a window).
    report_timing: add wall-clock ``slam_ms`` and ``step_ms`` to info (not deterministic).
    """

    observation_keys: tuple[str, ...] | None = None
    flatten_observation: bool = False
    reward_exploration: float = 1.0
    reward_collision: float = 0.1
    reward_map_error: float = 1.0
    max_episode_steps: int | None = None
    local_map_size: int = 64
    local_map_resolution: float = 0.15
    local_map_scales: int = 1
    local_map_frontiers: bool = False
    render_mode: str | None = None
    report_timing: bool = False

    def __post_init__(self) -> None:
        check.flag("flatten_observation", self.flatten_observation)
        keys = self.observation_keys
        if keys is None:
            keys = FLAT_OBSERVATION_KEYS if self.flatten_observation else OBSERVATION_KEYS
        if isinstance(keys, str) or not isinstance(keys, (tuple, list)) or not keys:
            raise ValueError(f"observation_keys={keys!r} must be a non-empty sequence of {OBSERVATION_KEYS}")
        for key in keys:
            check.choice("observation_keys entry", key, OBSERVATION_KEYS + OPTIONAL_OBSERVATION_KEYS)
        if len(set(keys)) != len(keys):
            raise ValueError(f"observation_keys={keys!r} repeats a key")
        object.__setattr__(self, "observation_keys", tuple(keys))
        check.number("reward_exploration", self.reward_exploration)
        check.number("reward_collision", self.reward_collision)
        check.number("reward_map_error", self.reward_map_error)
        check.optional_integer("max_episode_steps", self.max_episode_steps, 1)
        check.integer("local_map_size", self.local_map_size, 8, 256)
        if self.local_map_size % 2:
            raise ValueError(f"local_map_size={self.local_map_size!r} must be even (the robot sits at the centre)")
        object.__setattr__(self, "local_map_size", int(self.local_map_size))
        object.__setattr__(self, "local_map_resolution",
                           check.number("local_map_resolution", self.local_map_resolution, 0.02, 2.0))
        check.integer("local_map_scales", self.local_map_scales, 1, 3)
        object.__setattr__(self, "local_map_scales", int(self.local_map_scales))
        frontiers = check.flag("local_map_frontiers", self.local_map_frontiers)
        object.__setattr__(self, "local_map_frontiers", bool(frontiers))
        check.choice("render_mode", self.render_mode, RENDER_MODES)
        check.flag("report_timing", self.report_timing)


@dataclass(frozen=True)
class Configs:
    """The validated configuration of one environment, one frozen dataclass per component: world,
    robot, sensor (the feature sensor), camera (the ring camera), slam and env."""

    world: WorldConfig
    robot: RobotConfig
    sensor: FeatureSensorConfig
    camera: RingCameraConfig
    slam: SlamConfig
    env: EnvConfig


# gym.make keyword -> (component, field); a keyword is the field's name except where listed here.
_KEYWORDS = {
    "sensor_range": ("sensor", "max_range"),
    "camera_shape": ("camera", "shape"),
}
_COMPONENTS = {
    "world": WorldConfig,
    "robot": RobotConfig,
    "sensor": FeatureSensorConfig,
    "camera": RingCameraConfig,
    "slam": SlamConfig,
    "env": EnvConfig,
}
_CAMERA_FIELDS = ("camera_height", "wall_height", "elevation_min_deg", "elevation_max_deg")
_ROBOT_FIELDS = ("encoder_noise_deg_s", "max_wheel_speed", "dt", "substeps")
_SENSOR_FIELDS = (
    "fov_deg",
    "sigma_range",
    "sigma_bearing_deg",
    "detection_probability",
    "clutter_rate",
    "feature_distinctiveness",
    "max_detections",
)
for _name in _ROBOT_FIELDS:
    _KEYWORDS[_name] = ("robot", _name)
for _name in _SENSOR_FIELDS:
    _KEYWORDS[_name] = ("sensor", _name)
for _name in _CAMERA_FIELDS:
    _KEYWORDS[_name] = ("camera", _name)
for _component in ("world", "slam", "env"):
    for _field in fields(_COMPONENTS[_component]):
        _KEYWORDS[_field.name] = (_component, _field.name)

KEYWORDS = tuple(sorted(_KEYWORDS))


def make_configs(**kwargs) -> Configs:
    """Validated component configurations from ``ScoutSLAM-v0`` keyword arguments."""
    check.unknown_keys("ScoutSLAM-v0 keyword", kwargs, _KEYWORDS)
    grouped: dict[str, dict] = {name: {} for name in _COMPONENTS}
    for key, value in kwargs.items():
        component, field_name = _KEYWORDS[key]
        grouped[component][field_name] = check.plain(value)
    built = {}
    for name, cls in _COMPONENTS.items():
        try:
            built[name] = cls(**grouped[name])
        except ValueError as exc:
            message = str(exc)
            for keyword, (component, field_name) in _KEYWORDS.items():
                if component == name and keyword in kwargs and message.startswith(f"{field_name}="):
                    message = f"{keyword}{message[len(field_name):]}"  # the name the caller gave
            raise ValueError(message) from None
    built["slam"] = resolve_slam(built["slam"], built["sensor"], explicit=set(grouped["slam"]))
    if built["slam"].slam == "appearance":
        bands, height = built["slam"].slam_config.recognizer.profile_bands, built["camera"].shape[0]
        if height < bands:  # the place recogniser averages the ring image's rows into that many bands
            raise ValueError(f"slam_config recognizer.profile_bands={bands} needs a ring image of at least "
                             f"{bands} rows; camera_shape has {height}")
    return Configs(**built)


def matched_sensor_model(sensor: FeatureSensorConfig) -> SensorModel:
    """The feature SLAM's model of the simulated feature sensor: its bar noise, range, field of view
    and clutter rate."""
    sigma_angle, sigma_length = sensor.bar_sigmas
    return SensorModel(sigma_bar_angle=sigma_angle, sigma_bar_length=sigma_length, max_range=sensor.max_range,
                       fov=math.radians(sensor.fov_deg), clutter_rate=sensor.clutter_rate)


# Shortcut keyword -> (group of the SLAM configuration or None for a top-level field, field).
_FEATURE_SHORTCUTS = {"association": (None, "association"), "memory_limit": ("memory", "limit"),
                      "freshness_probability": ("memory", "freshness_probability")}
_APPEARANCE_SHORTCUTS = {"estimator": (None, "estimator")}


def resolve_slam(slam: SlamConfig, sensor: FeatureSensorConfig, explicit=()) -> SlamConfig:
    """``slam`` with ``slam_config`` resolved against the shortcut keywords and the simulated
    ``sensor`` (module docstring); ``explicit``: the shortcut keywords the user gave. A shortcut
    of another SLAM than ``slam`` raises ``ValueError`` (it would be ignored)."""
    applies = {"ekf": _FEATURE_SHORTCUTS, "appearance": _APPEARANCE_SHORTCUTS}.get(slam.slam, {})
    defaults = {f.name: f.default for f in fields(SlamConfig)}
    for keyword in sorted(set(explicit) & (set(_FEATURE_SHORTCUTS) | set(_APPEARANCE_SHORTCUTS)) - set(applies)):
        if getattr(slam, keyword) != defaults[keyword]:  # a default passed along says nothing
            owner = "ekf" if keyword in _FEATURE_SHORTCUTS else "appearance"
            raise ValueError(f"{keyword}={getattr(slam, keyword)!r} applies to slam={owner!r}, not slam={slam.slam!r}")
    if slam.slam == "ekf":
        cls, shortcuts = FeatureSLAMConfig, _FEATURE_SHORTCUTS
    elif slam.slam == "appearance":
        from slam_gym.slam.appearance import AppearanceSLAMConfig  # loads OpenCV: only when used

        cls, shortcuts = AppearanceSLAMConfig, _APPEARANCE_SHORTCUTS
    else:
        return slam
    given = slam.slam_config
    if given is not None and not isinstance(given, (cls, dict)):
        raise ValueError(f"slam_config for slam={slam.slam!r} must be a {cls.__name__} or a dict of its fields, "
                         f"got {type(given).__name__}")
    settings = _nested_dict(given or {})
    for keyword, (group, name) in shortcuts.items():
        value = getattr(slam, keyword)
        where = settings if group is None else settings.setdefault(group, {})
        if isinstance(where, dict) and name in where:
            if keyword in explicit and where[name] != value:
                label = name if group is None else f"{group}.{name}"
                raise ValueError(f"{keyword}={value!r} conflicts with slam_config {label}={where[name]!r}; "
                                 "give it in one place")
        elif isinstance(where, dict):
            where[name] = value
    if cls is FeatureSLAMConfig:
        settings["sensor"] = _sensor_model(given, matched_sensor_model(sensor))
    config = check.component("slam_config", settings, cls)
    mirrored = {keyword: _lookup(config, group, name) for keyword, (group, name) in shortcuts.items()}
    return dataclasses.replace(slam, slam_config=config, **mirrored)


def _sensor_model(given, matched: SensorModel):
    """The filter's sensor model: ``matched`` unless ``given`` (a ``FeatureSLAMConfig``, a dict or
    None) names one; a dict changes only the fields it names."""
    raw = given.sensor if isinstance(given, FeatureSLAMConfig) else (given or {}).get("sensor")
    if raw is None:
        return matched
    if isinstance(raw, dict):
        return check.component("sensor", {**_nested_dict(matched), **raw}, SensorModel)
    return raw  # a SensorModel, or a bad value that FeatureSLAMConfig rejects


def _nested_dict(value):
    """A configuration (dataclass or dict, nested) as nested dicts; other values as they are."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _nested_dict(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, dict):
        return {key: _nested_dict(v) for key, v in value.items()}
    return value


def _lookup(config, group: str | None, name: str):
    return getattr(config if group is None else getattr(config, group), name)
