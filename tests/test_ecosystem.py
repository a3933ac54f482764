"""Gymnasium's and Stable-Baselines3's conventions: human rendering, specs, render_fps, SB3's
VecEnv wrappers on the default observation, reset options, uniform numeric checks, and the
atomic writer's treatment of the target path."""

import fractions
import os
import pickle
import stat

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

from slam_gym.atomic_file import write_atomically
from slam_gym.envs import ScoutSLAMEnv

FAST = {"slam": "odometry", "camera_shape": (36, 64)}


def test_human_mode_starts_the_display_only_renders_on_reset_and_pickles(monkeypatch):
    pygame = pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")

    def no_init():
        raise AssertionError("pygame.init() also starts the mixer; initialise the display only")

    monkeypatch.setattr(pygame, "init", no_init)
    env = ScoutSLAMEnv(render_mode="human", **FAST)
    env.reset(seed=0)
    assert env._window is not None  # reset rendered, as Gymnasium's human-mode envs do
    env.step(np.zeros(2))
    copy = pickle.loads(pickle.dumps(env))  # the window stays behind; the copy runs on
    assert copy._window is None
    a = copy.step(np.array([0.5, 0.5]))[0]
    b = env.step(np.array([0.5, 0.5]))[0]
    assert all(np.array_equal(a[k], b[k]) for k in a)
    copy.close()
    env.close()


def test_methods_before_reset_raise_reset_needed():
    env = ScoutSLAMEnv(render_mode="rgb_array", **FAST)
    for call in (env.render, lambda: env.true_pose, lambda: env.sample_free_pose(np.random.default_rng(0)),
                 lambda: env.step(np.zeros(2)), env.estimated_map):
        with pytest.raises(gym.error.ResetNeeded):
            call()


def test_env_spec_round_trips_through_json_with_tuple_keywords():
    env = gym.make("ScoutSLAM-v0", camera_shape=(36, 64), observation_keys=("odometry", "ranges"), slam="odometry")
    spec = env.spec
    again = EnvSpec.from_json(spec.to_json())
    assert again == spec
    remade = gym.make(again)
    assert remade.observation_space == env.observation_space
    assert remade.unwrapped.configs == env.unwrapped.configs
    env.close()
    remade.close()


@pytest.mark.parametrize("dt", [0.1, 0.05, 0.2])
def test_render_fps_follows_the_time_step(dt):
    env = gym.make("ScoutSLAM-v0", dt=dt, **FAST)
    assert env.metadata["render_fps"] == pytest.approx(1.0 / dt)
    assert ScoutSLAMEnv.metadata["render_fps"] == 10  # the class default (dt = 0.1)
    env.close()


# VecNormalize replaces the normalised keys' spaces by float32 Boxes inside the Dict it shares with
# the environment (SB3's behaviour), so Gymnasium's passive checker then warns about the image.
@pytest.mark.filterwarnings("ignore:.*expecting numpy array dtype:UserWarning")
@pytest.mark.filterwarnings("ignore:.*not within the observation space:UserWarning")
def test_default_observation_works_with_sb3_vecnormalize_and_framestack():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    venv = make_vec_env("ScoutSLAM-v0", n_envs=2, seed=0, env_kwargs=FAST)
    normalized = VecNormalize(venv)
    obs = normalized.reset()
    for _ in range(3):
        obs, *_ = normalized.step(np.zeros((2, 2), np.float32))
    assert set(obs) == set(venv.observation_space.spaces)
    stacked = VecFrameStack(make_vec_env("ScoutSLAM-v0", n_envs=1, seed=0, env_kwargs=FAST), n_stack=2)
    obs = stacked.reset()
    assert obs["features_mask"].shape == (1, 2 * 48)
    stacked.close()
    normalized.close()


@pytest.mark.parametrize("options, message", [
    ({"start": (1, 2, 3)}, "unknown reset option"),
    ("pose", "must be a dict"),
    ({"pose": (6.0, 4.7)}, "three numbers"),
    ({"pose": ("a", 1, 2)}, "three numbers"),
])
def test_bad_reset_options_are_named(options, message):
    env = ScoutSLAMEnv(**FAST)
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)
    obs, info = env.reset(seed=0, options={"pose": (6.0, 4.7, 0.5)})
    assert info["true_pose"][2] == pytest.approx(0.5)
    env.step(np.array([0.5, 0.5]))
    with pytest.raises(ValueError):
        env.reset(seed=1, options=options)
    # A refused reset changes nothing: the episode goes on where it was.
    _, _, _, _, info = env.step(np.array([0.5, 0.5]))
    assert env.episode_steps == 2 and info["true_pose"][2] == pytest.approx(0.5, abs=0.05)


@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes:UserWarning")
@pytest.mark.parametrize("mode", [[1], 0, True, "text"])
def test_bad_render_modes_are_named(mode):
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("ScoutSLAM-v0", render_mode=mode, **FAST)


def test_rgb_array_list_still_gets_gymnasiums_render_collection():
    env = gym.make("ScoutSLAM-v0", render_mode="rgb_array_list", **FAST)
    env.reset(seed=0)
    env.step(np.zeros(2))
    frames = env.render()
    assert isinstance(frames, list) and frames[0].ndim == 3
    env.close()


@pytest.mark.parametrize("kwargs", [{"max_detections": np.int64(3)}, {"sensor_range": np.float32(2.5)},
                                    {"memory_limit": np.int32(40), "slam": "ekf"}, {"camera_shape": (np.int64(36), np.int64(64))},
                                    {"dt": np.float64(0.1)}, {"local_map_size": np.int16(32)}])
def test_numpy_scalars_of_the_right_kind_are_accepted(kwargs):
    env = gym.make("ScoutSLAM-v0", **{**FAST, **kwargs})
    obs, _ = env.reset(seed=0)
    env.step(np.zeros(2))
    import dataclasses

    def numpy_values(obj):
        if dataclasses.is_dataclass(obj):
            return [v for f in dataclasses.fields(obj) for v in numpy_values(getattr(obj, f.name))]
        if isinstance(obj, (tuple, list)):
            return [v for item in obj for v in numpy_values(item)]
        return [obj] if isinstance(obj, np.generic) else []

    assert numpy_values(env.unwrapped.configs) == []  # stored as Python numbers: JSON-serialisable, hashable
    env.close()


@pytest.mark.parametrize("kwargs, name", [({"dt": fractions.Fraction(1, 10)}, "dt"),
                                          ({"max_detections": True}, "max_detections"),
                                          ({"sensor_range": np.bool_(True)}, "sensor_range"),
                                          ({"memory_limit": 2.0}, "memory_limit"),
                                          ({"max_episode_steps": True}, "max_episode_steps"),
                                          ({"camera_height": 3}, "camera_height"),
                                          ({"encoder_noise_deg_s": fractions.Fraction(30)}, "encoder_noise_deg_s")])
def test_booleans_fractions_and_unsound_values_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ScoutSLAMEnv(**{**FAST, **kwargs})


def test_atomic_writer_respects_the_umask_and_never_replaces_links_or_devices(tmp_path):
    old = os.umask(0o022)
    try:
        write_atomically(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644
    (tmp_path / "target").write_text("keep")
    os.symlink(tmp_path / "target", tmp_path / "link")
    with pytest.raises(ValueError, match="symlink"):
        write_atomically(tmp_path / "link", "new")
    assert os.path.islink(tmp_path / "link") and (tmp_path / "target").read_text() == "keep"
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(ValueError, match="special file"):
        write_atomically(tmp_path / "fifo", "new")
    assert stat.S_ISFIFO(os.lstat(tmp_path / "fifo").st_mode)
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "fifo", "link", "target"]  # no temp file left
