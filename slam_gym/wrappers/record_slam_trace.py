"""RecordSLAMTrace: write what the feature SLAM is given each step, with the ground truth beside
it, to one trace file per episode (``slam_gym.slam_trace``), for ``slam-gym replay``."""

from __future__ import annotations

import os

import gymnasium as gym

from slam_gym.slam_trace import SLAMTrace, config_as_dict


class RecordSLAMTrace(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Record every episode of a ``ScoutSLAM-v0`` environment (``slam="ekf"``) as a SLAM trace.

    Args:
        env: a ScoutSLAM-v0 environment (possibly wrapped).
        directory: where the traces go: ``{name_prefix}-{episode:04d}.npz``, written when the next
            episode starts or the wrapper closes (temporary file, then rename). It is created
            here, and one that cannot be written is refused here.
        name_prefix: the file names' prefix (no path separators).

    ``paths`` lists the files written so far.
    """

    def __init__(self, env: gym.Env, directory: str, name_prefix: str = "episode"):
        if not isinstance(env, gym.Env):
            raise TypeError(f"env must be a gymnasium.Env, got {type(env).__name__}")
        if not isinstance(directory, (str, os.PathLike)):
            raise TypeError(f"directory must be a str or os.PathLike, got {type(directory).__name__}")
        if not isinstance(name_prefix, str) or not name_prefix or any(c in name_prefix for c in "/\\\0") \
                or name_prefix in (".", ".."):
            raise ValueError(f"name_prefix={name_prefix!r} must be a file-name stem (no path separators)")
        base = env.unwrapped
        if getattr(getattr(base, "configs", None), "slam", None) is None or base.configs.slam.slam != "ekf":
            raise ValueError("RecordSLAMTrace records the feature SLAM: make the environment with slam='ekf'")
        try:
            os.makedirs(directory, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"{directory}: cannot write traces there ({exc.strerror or exc})") from None
        if not os.access(directory, os.W_OK):
            raise ValueError(f"{directory}: cannot write traces there (not writable)")
        gym.utils.RecordConstructorArgs.__init__(self, directory=directory, name_prefix=name_prefix)
        gym.Wrapper.__init__(self, env)
        self.directory, self.name_prefix = directory, name_prefix
        self.paths: list[str] = []
        self._trace: SLAMTrace | None = None
        self._episode = 0

    def reset(self, **kwargs):
        self._flush()
        out = self.env.reset(**kwargs)
        base = self.env.unwrapped
        configs = base.configs
        self._trace = SLAMTrace(base.slam_start.copy(), configs.sensor.measurement_covariance,
                                config=config_as_dict(base.slam.config), seed=base.slam_seed,
                                true_features=base.world.features.positions.copy(),
                                source={"env": "ScoutSLAM-v0", "layout": str(configs.world.layout),
                                        "episode": self._episode})
        self._trace.steps.append(base.slam_input)
        return out

    def step(self, action):
        out = self.env.step(action)
        if self._trace is not None:
            self._trace.steps.append(self.env.unwrapped.slam_input)
        return out

    def close(self):
        self._flush()
        super().close()

    def _flush(self) -> None:
        if self._trace is None or not self._trace.steps:
            return
        path = os.path.join(self.directory, f"{self.name_prefix}-{self._episode:04d}.npz")
        self._trace.save(path)
        self.paths.append(path)
        self._trace = None
        self._episode += 1
