"""Sensors of the Scout: the feature sensor and the 360-degree ring camera."""

from slam_gym.sensors.feature_sensor import FeatureSensor, FeatureSensorConfig
from slam_gym.sensors.ring_camera import RingCamera, RingCameraConfig

__all__ = ["FeatureSensor", "FeatureSensorConfig", "RingCamera", "RingCameraConfig"]
