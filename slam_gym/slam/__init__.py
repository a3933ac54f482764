"""Feature-based concurrent mapping and localisation (Kahn & Mazor 2002, sections II-IV) and the
appearance-based SLAM of the second paper (``slam_gym.slam.appearance``).

Pure math: numpy arrays in and out, no Gymnasium or pymunk. ``FeatureSLAM`` is the orchestrator the
environment calls once per step; the modules below it can be used on their own:

- ``config``: ``FeatureSLAMConfig`` and its groups; ``ekf``: the EKF; ``association``: the unary,
  individual, binary and joint tests; ``jcbb``: the JCBB search; ``scan_association``: a scan
  against the filter's map; ``bars``, ``memory``, ``feature_table``: per-feature bookkeeping;
  ``kidnap``: kidnap detection; ``thin_watch``: kidnaps seen through a narrow camera, by place
  recognition on the scans after a thin miss; ``relocation``: guess-and-proof relocation;
  ``relocation_session``: its state while tracking and while lost; ``slip``: wheel slip;
  ``noise_adaptation``: the learnt scale of the sensor noise; ``geometry``: the range-bearing
  observation model.

The configurations import nothing heavy; ``FeatureSLAM`` and ``StepReport`` are imported on first
use (the filter's modules load scipy.stats).
"""

from importlib import import_module

from .config import (ASSOCIATIONS, ESTIMATORS, ClutterConfig, FeatureSLAMConfig, GateConfig, KidnapConfig,
                     MemoryConfig, NoiseAdaptationConfig, RelocationConfig, SensorModel, SlipConfig)

_LAZY = {"FeatureSLAM": ".feature_slam", "StepReport": ".report"}

__all__ = [
    "ASSOCIATIONS",
    "ESTIMATORS",
    "ClutterConfig",
    "FeatureSLAM",
    "FeatureSLAMConfig",
    "GateConfig",
    "KidnapConfig",
    "MemoryConfig",
    "NoiseAdaptationConfig",
    "RelocationConfig",
    "SensorModel",
    "SlipConfig",
    "StepReport",
]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module 'slam_gym.slam' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
