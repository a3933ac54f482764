"""Feature-based concurrent mapping and localisation (Kahn & Mazor 2002, sections II-IV).

Pure math: numpy arrays in and out, no Gymnasium or pymunk. ``FeatureSLAM`` is the orchestrator the
environment calls once per step; the modules below it can be used on their own.
"""

from .feature_slam import FeatureSLAM, FeatureSLAMConfig, StepReport

__all__ = ["FeatureSLAM", "FeatureSLAMConfig", "StepReport"]
