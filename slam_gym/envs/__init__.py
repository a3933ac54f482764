"""Gymnasium environments of slam_gym."""

from slam_gym.envs.scout_slam import ScoutSLAMEnv

__all__ = ["ScoutSLAMEnv"]
