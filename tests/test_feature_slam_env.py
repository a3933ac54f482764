"""slam="ekf" inside ScoutSLAM-v0, judged against the simulator's ground truth."""

import gymnasium as gym
import numpy as np
import pytest

from agents.policies import PlanFollower
from slam_gym.wrappers import KidnapWrapper

LOOP = [(15.3, 4.7), (15.3, 9.3), (4.7, 9.3), (4.7, 4.7)]


def run(steps, wrapper=None, seed=0, **kwargs):
    env = gym.make("ScoutSLAM-v0", max_episode_steps=10_000, observation_keys=("pose_estimate",), **kwargs)
    if wrapper is not None:
        env = wrapper(env)
    policy = PlanFollower(LOOP, pose_source="truth")
    obs, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(steps):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        infos.append(info)
    env.close()
    return infos


@pytest.fixture(scope="module")
def loop_infos():
    return run(1800)


def test_default_mode_is_ekf_and_maps_the_corridor(loop_infos):
    env = gym.make("ScoutSLAM-v0")
    assert env.unwrapped.configs.slam.slam == "ekf"
    final = loop_infos[-1]
    assert final["n_features"] >= 40
    assert final["map_error"] < 0.2
    assert final["pose_error"] < 0.3


def test_ekf_beats_dead_reckoning(loop_infos):
    odometry = run(1800, slam="odometry")
    ekf_err = np.mean([i["pose_error"] for i in loop_infos[900:]])
    dr_err = np.mean([i["pose_error"] for i in odometry[900:]])
    assert ekf_err < 0.5 * dr_err


def test_pose_nees_is_plausible_and_no_spurious_relocation(loop_infos):
    nees = np.array([i["nees"] for i in loop_infos[50:]])
    assert np.median(nees) < 7.8  # chi-square(3) 95% bound
    assert not any(i["relocalized"] for i in loop_infos)


def test_false_associations_are_rare_with_jcbb_and_absent_with_known_ids(loop_infos):
    assert sum(i["n_false_associations"] for i in loop_infos) < 0.01 * 15 * len(loop_infos)
    known = run(600, association="known")
    assert sum(i["n_false_associations"] for i in known) == 0


def test_relocates_after_a_kidnap_onto_the_mapped_corridor():
    # At step 1300 the robot is on its second loop heading east at (8.7, 4.9); kidnap it 3.8 m
    # further along the mapped corridor, so the plan goes on through mapped space.
    class ToMappedCorridor(KidnapWrapper):
        def step(self, action):
            if self._step == 1300:
                self.env.unwrapped.teleport(12.5, 4.7, 0.0)
            self._step += 1
            return self.env.step(action)

    infos = run(1700, wrapper=lambda e: ToMappedCorridor(e))
    kidnapped = [k for k, i in enumerate(infos) if i["kidnapped"]]
    relocated = [k for k, i in enumerate(infos) if i["relocalized"]]
    assert kidnapped == [1301]
    assert infos[1301]["pose_error"] > 3.0
    assert relocated and 1301 <= relocated[0] <= 1320
    assert not any(k < 1301 for k in relocated)
    assert infos[relocated[0]]["pose_error"] < 0.3
    assert infos[-1]["pose_error"] < 0.3


def test_memory_limit_is_never_exceeded_and_features_are_forgotten():
    infos = run(1500, memory_limit=30, freshness_probability=1.0)
    assert max(i["n_features"] for i in infos) <= 30
    assert sum(i["n_forgotten"] for i in infos) > 0
