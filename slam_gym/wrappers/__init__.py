"""Wrappers for ScoutSLAM-v0."""

from slam_gym.wrappers.kidnap import KidnapWrapper

__all__ = ["KidnapWrapper"]
