"""slam_gym: a Gymnasium environment in which a tiny Scout robot runs SLAM inside every step.

Importing the package registers ``ScoutSLAM-v0``. The entry point is a string, so registration
imports nothing heavy and the pure-math subpackages (``slam_gym.slam``, ``slam_gym.posegraph``)
stay importable on their own.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_ID = "ScoutSLAM-v0"
DEFAULT_MAX_EPISODE_STEPS = 1000

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="slam_gym.envs.scout_slam:ScoutSLAMEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
    )

__all__ = ["ENV_ID", "__version__"]
