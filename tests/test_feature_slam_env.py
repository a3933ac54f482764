"""slam="ekf" inside ScoutSLAM-v0, judged against the simulator's ground truth."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents.policies import PlanFollower
from agents.routes import CORRIDOR_LOOP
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
            if self.env.unwrapped.episode_steps == 1300:
                self.env.unwrapped.teleport(12.5, 4.7, 0.0)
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


def test_office_tour_with_a_memory_limit_keeps_mapping_and_never_relocates():
    """The whole office tour (twelve rooms, ~165 features) with a limit of 80 and freshness
    probability 0.5: permanent features keep to half the memory, so the rooms visited last are still
    mapped, and the filter never believes itself kidnapped (a memory frozen full of permanent
    features would leave a later room nothing to match)."""
    from agents.routes import OFFICE_TOUR

    env = gym.make("ScoutSLAM-v0", max_episode_steps=10_000, observation_keys=("pose_estimate",),
                   memory_limit=80, freshness_probability=0.5)
    policy = PlanFollower(OFFICE_TOUR, pose_source="truth", loop=False)
    obs, info = env.reset(seed=0)
    slam = env.unwrapped.slam
    lost = relocated = 0
    first_late_handle = None
    while not policy.done:
        obs, _, _, _, info = env.step(policy.act(obs, info))
        lost += slam.lost
        relocated += info["relocalized"]
        assert info["n_features"] <= 80
        if slam.t == 2500:
            first_late_handle = slam.table.next_handle
    assert lost == 0 and relocated == 0
    assert (~slam.table.memory.has_freshness).sum() <= 40
    # the end of the tour is mapped: features first seen in its last ~900 steps are in the map
    assert (slam.table.handles >= first_late_handle).sum() >= 20
    assert info["pose_error"] < 0.2
    env.close()


@pytest.mark.parametrize("archive", [500, 0])
def test_a_kidnap_into_a_forgotten_look_alike_corridor_leg(archive):
    """Fig. 4 with a memory limit of 80, and what the archive of forgotten features is for. The
    corridor's east and west legs carry the same corners; after the office tour the memory has
    forgotten most of the leg the robot is set down in (seed 10, first kidnap). Against the live
    map alone the other leg is the only match and relocation lands 10 m off. With the archive of
    forgotten features both legs are candidates and the other leg cannot win; a proof that rests
    mostly on archived features is refused (``RelocationSession.attempt``), so the robot is
    placed in the right leg if enough of it is still live, or stays lost. (That relocation with
    the archive does succeed in a half-forgotten place is the next test's.)"""
    from agents import relocation_trials

    (row,) = relocation_trials.run_episode(10, memory_limit=80, n_kidnaps=1, route="tour",
                                           slam_config={"relocation": {"archive": archive}})
    if archive:
        assert row["outcome"] in ("relocated", "missed")
        if row["outcome"] == "relocated":
            # judged in the map's frame: the map itself may have drifted by decimetres there
            assert np.hypot(row["map_error_x"], row["map_error_y"]) < 0.3
    else:
        assert row["outcome"] == "wrong"
        assert np.hypot(row["map_error_x"], row["map_error_y"]) > 5.0


def test_a_half_forgotten_place_still_rivals_its_live_look_alike():
    """Seed 8, third kidnap, limit 80: set down in the east leg, whose features are mostly archived,
    with the west leg still live. Archived estimates are no longer corrected (hence the slack of
    ``RelocationConfig.archive_std`` on them), so their place must still prove as many pairings
    as the live look-alike: the robot is relocated where it is, never 10 m off in the other leg."""
    from agents import relocation_trials

    rows = relocation_trials.run_episode(8, memory_limit=80, n_kidnaps=3, route="tour")
    assert [r["outcome"] for r in rows] == ["relocated", "relocated", "relocated"]
    assert np.hypot(rows[2]["map_error_x"], rows[2]["map_error_y"]) < 0.5


@pytest.mark.parametrize("second_look", [True, False])
def test_an_encoder_reading_four_sd_off_is_not_a_kidnap(second_look):
    """A random walk in a seeded random building (seed 7): at step 587 the wheel encoders' turn is
    4 SD off (0.067 rad), and every observation of that scan fails its individual gate. With the
    second look at 4 SD (``KidnapConfig.recovery_sigma``) the scan pairs; without it the filter
    declares itself lost, until a scan pairs where it believes it is
    (``KidnapConfig.localised_pairings``): a brief loss of track, never a relocation."""
    from agents.policies import RandomWalk

    kidnap = {} if second_look else {"recovery_sigma": None}
    env = gym.make("ScoutSLAM-v0", layout="random", max_episode_steps=700, observation_keys=("pose_estimate",),
                   slam_config={"kidnap": kidnap})
    obs, info = env.reset(seed=7)
    policy = RandomWalk(seed=7)
    worst, lost, relocated = 0.0, 0, 0
    for _ in range(660):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        worst = max(worst, info["pose_error"])
        lost += env.unwrapped.slam.lost
        relocated += info["relocalized"]
    env.close()
    assert worst < 0.05  # the estimate itself was never far off
    if second_look:
        assert lost == 0 and relocated == 0
    else:
        assert 0 < lost <= 10 and relocated == 0


@pytest.mark.parametrize("limit,seed,lost_at", [(60, 0, 2689), (40, 4, None)])
def test_losing_track_in_a_forgotten_room_is_no_relocation(limit, seed, lost_at):
    """Office tours on thin memories. Limit 60, seed 0: the room north of the corridor's west leg has
    been forgotten, and at its doorway (step 2689) the corridor's features drop out of view while
    nothing in the room is in the map, which reads as a kidnap. The filter holds its map, dead
    reckons through the room and, back in the corridor, is found where it believed it was (the
    proof of its own pose): a loss of track, not a relocation. Limit 40, seed 4: the tour's doorways,
    where a share of the expected features drops out of view at once, pass without a loss of
    track (``KidnapConfig.max_hit_ratio`` 0.45, ``localised_pairings``)."""
    from agents.routes import OFFICE_TOUR

    env = gym.make("ScoutSLAM-v0", max_episode_steps=10_000, observation_keys=("pose_estimate",),
                   memory_limit=limit, freshness_probability=0.5)
    policy = PlanFollower(OFFICE_TOUR, pose_source="truth", loop=False)
    obs, info = env.reset(seed=seed)
    slam = env.unwrapped.slam
    lost_steps, relocated, worst = [], 0, 0.0
    while not policy.done:
        obs, _, _, _, info = env.step(policy.act(obs, info))
        if slam.lost:
            lost_steps.append(slam.t)
        relocated += info["relocalized"]
        worst = max(worst, info["pose_error"])
    env.close()
    if lost_at is None:
        assert not lost_steps
    else:
        assert lost_steps and abs(lost_steps[0] - lost_at) <= 10 and len(lost_steps) > 50
    assert relocated == 0 and worst < 0.3


def test_duplicates_and_loss_of_track_are_in_info_by_ground_truth_and_by_the_filter():
    """``n_duplicate_features`` counts mapped features whose true feature is already mapped (a filter
    whose new-feature gate lies inside its pairing gate makes some: an observation it leaves
    unpaired next to its feature becomes a second one); ``slam_lost`` is the filter's own belief,
    raised after a kidnap into a room it has not mapped, and held while it stays there."""
    from agents.policies import WallPusher
    from slam_gym import metrics

    env = gym.make("ScoutSLAM-v0", association="nn", encoder_noise_deg_s=120, observation_keys=("pose_estimate",),
                   max_episode_steps=2000, slam_config={"gates": {"new_feature_confidence": 0.9}})
    obs, info = env.reset(seed=2)
    assert info["n_duplicate_features"] == 0 and info["slam_lost"] is False
    policy = WallPusher(seed=2)
    duplicates = 0
    for _ in range(400):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        view = env.unwrapped.estimated_map()
        assert info["n_duplicate_features"] == metrics.n_duplicates(view.true_ids) <= info["n_features"]
        assert info["slam_lost"] == env.unwrapped.slam.lost
        duplicates = max(duplicates, info["n_duplicate_features"])
    assert duplicates > 0
    env.close()

    env = gym.make("ScoutSLAM-v0", observation_keys=("pose_estimate",), max_episode_steps=2000)
    obs, info = env.reset(seed=0)
    policy = PlanFollower(CORRIDOR_LOOP, pose_source="truth")
    for _ in range(700):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        assert not info["slam_lost"]
    env.unwrapped.teleport(12.0, 7.0, 0.0)  # into a room the corridor loop has not mapped
    lost = [env.step(np.zeros(2, np.float32))[4]["slam_lost"] for _ in range(30)]
    assert not any(lost[:2]) and all(lost[10:])  # a few scans to be sure, then lost while it stays
    env.close()


def test_the_reset_observation_holds_the_scan_taken_at_the_start_pose():
    env = gym.make("ScoutSLAM-v0")
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    scan = base.slam_input
    assert np.array_equal(scan.u, np.zeros(3)) and len(scan.z) > 5
    rows = obs["features"].reshape(-1, 4)[obs["features_mask"].astype(bool)]
    np.testing.assert_allclose(rows, np.c_[scan.z, scan.attrs].astype(np.float32))
    # every true feature in the reset scan is mapped from it, next to where it truly is
    assert base.slam.n_features == (scan.true_ids >= 0).sum()
    mapped = base.slam.ekf.x[3:].reshape(-1, 2)
    truth = base.world.features.positions[scan.true_ids[scan.true_ids >= 0]]
    nearest = np.linalg.norm(mapped[:, None, :] - truth[None, :, :], axis=2).min(axis=1)
    assert nearest.max() < 0.1
    env.close()


def test_turning_towards_an_unmapped_part_of_a_room_is_no_loss_of_track():
    """A recorded episode of a PPO agent (``tests/data/ppo_office_seed1_260.npz``, written by
    ``RecordSLAMTrace``): at step 156, passing a doorway into a room, the scan re-finds 4 of the 9
    features the map expects, which reads as kidnap evidence, while the rest of the scan shows the
    unmapped room. Four jointly compatible pairings say the filter is localised
    (``KidnapConfig.localised_pairings``): no loss of track. Judging by the share alone, it is lost
    and, with the map frozen while lost and too few of the scan's observations mapped for a proof,
    stays lost."""
    from slam_gym.slam_trace import SLAMTrace, replay

    trace = SLAMTrace.load(str(Path(__file__).parent / "data" / "ppo_office_seed1_260.npz"))
    localised = replay(trace)
    assert localised.summary["losses"] == 0 and localised.summary["relocations"] == 0
    assert localised.summary["pose_error_max"] < 0.05
    ratio_only = replay(trace, {**trace.config, "kidnap": {**trace.config["kidnap"], "localised_pairings": None}})
    assert ratio_only.summary["losses"] == 1 and ratio_only.lost[160:].all()
