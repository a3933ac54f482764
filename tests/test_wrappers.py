"""KidnapWrapper: kidnaps when told, to free poses, reproducibly, and reports it in info."""

import gymnasium as gym
import numpy as np
import pytest

from slam_gym.wrappers import KidnapWrapper


def _env(**kw):
    return KidnapWrapper(gym.make("ScoutSLAM-v0", slam="odometry", camera_shape=(36, 64)), **kw)


def test_kidnaps_exactly_at_the_given_steps_to_free_far_poses():
    env = _env(at_steps=(3, 10), min_distance=2.0)
    env.reset(seed=0)
    flags, jumps = [], []
    for _ in range(15):
        before = env.unwrapped.true_pose.copy()
        *_, info = env.step(np.zeros(2, np.float32))
        flags.append(info["kidnapped"])
        jumps.append(np.hypot(*(info["true_pose"][:2] - before[:2])))
    assert [i for i, f in enumerate(flags) if f] == [3, 10]
    assert all(jumps[i] >= 2.0 for i in (3, 10))
    assert max(j for i, j in enumerate(jumps) if i not in (3, 10)) < 0.05
    assert env.unwrapped._pose_is_free(*env.unwrapped.true_pose)


def test_rate_kidnaps_are_seeded_by_reset():
    runs = []
    for _ in range(2):
        env = _env(rate=0.2)
        env.reset(seed=5)
        runs.append([env.step(np.zeros(2, np.float32))[4]["kidnapped"] for _ in range(40)])
    assert runs[0] == runs[1] and 3 <= sum(runs[0]) <= 16


def test_reset_restarts_the_step_count():
    env = _env(at_steps=(1,))
    for _ in range(2):
        env.reset(seed=0)
        assert [env.step(np.zeros(2, np.float32))[4]["kidnapped"] for _ in range(3)] == [False, True, False]


def test_a_reset_through_the_unwrapped_env_restarts_the_schedule():
    env = _env(at_steps=(1,))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    env.step(np.zeros(2, np.float32))
    env.unwrapped.reset(seed=1)
    assert [env.step(np.zeros(2, np.float32))[4]["kidnapped"] for _ in range(3)] == [False, True, False]


@pytest.mark.parametrize("kw, name", [({"at_steps": (-1,)}, "at_steps"), ({"at_steps": "abc"}, "at_steps"),
                                      ({"at_steps": (float("inf"),)}, "at_steps"), ({"at_steps": (1.5,)}, "at_steps"),
                                      ({"rate": 1.5}, "rate"), ({"rate": float("nan")}, "rate"), ({"rate": "abc"}, "rate"),
                                      ({"min_distance": -1}, "min_distance"), ({"min_distance": True}, "min_distance")])
def test_bad_arguments_are_value_errors(kw, name):
    with pytest.raises(ValueError, match=name):
        _env(**kw)


def test_numpy_numbers_are_accepted():
    env = _env(at_steps=(np.int64(1),), rate=np.float32(0.0), min_distance=np.float32(2))
    env.reset(seed=0)
    assert [env.step(np.zeros(2, np.float32))[4]["kidnapped"] for _ in range(2)] == [False, True]


def test_records_constructor_args_for_spec_round_trip():
    env = _env(at_steps=(2,), rate=0.1)
    assert env.spec.additional_wrappers[-1].kwargs == {"at_steps": (2,), "rate": 0.1, "min_distance": 1.0}


def test_unreachable_min_distance_is_a_clear_error_not_a_silent_short_kidnap():
    env = _env(at_steps=(0,), min_distance=500.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="min_distance"):
        env.step(np.zeros(2, np.float32))
