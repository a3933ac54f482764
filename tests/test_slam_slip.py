"""Wheel slip: the bumped-step noise, the slip monitor's running share and noise, and the Scout
pushing walls.

With neither, the encoders' full count drives the filter off its map while the Scout presses
against a wall (4.5 m within 300 steps here). The bumper alone keeps it within 4 cm; the slip
monitor alone (a robot without a bumper, or contact the bumper misses) within a metre.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import slam_gym  # noqa: F401
from slam_gym.slam import SlipConfig
from slam_gym.se2 import compose
from slam_gym.slam.slip import SlipMonitor, bumped_covariance, contact_increment, turn_blocked


def test_a_bumped_step_makes_its_travel_and_turn_uncertain_in_every_direction():
    Q = np.diag([1e-6, 2e-6, 3e-6])
    u = np.array([0.03, 0.04, 0.1])  # 5 cm and 0.1 rad
    Qb = bumped_covariance(u, Q, share=1.0, lever=0.06)
    var = (0.05 + 0.06 * 0.1) ** 2
    assert np.allclose(Qb - Q, np.diag([var, var, 0.01]))
    assert np.allclose(bumped_covariance(u, Q, share=0.5, lever=0.06) - Q, 0.25 * (Qb - Q))
    turn = bumped_covariance(np.array([0.0, 0.0, -0.2]), Q, share=1.0, lever=0.05)  # a turn in place
    assert np.allclose(turn - Q, np.diag([0.01**2, 0.01**2, 0.04]))
    assert np.array_equal(Q, np.diag([1e-6, 2e-6, 3e-6]))  # not modified in place


def test_a_wall_touched_through_the_step_takes_the_travel_into_it_and_leaves_the_slide_along_it():
    Q = np.diag([1e-6, 1e-6, 1e-6])
    left = np.array([[0.0, 1.0]])  # a wall on the left
    u, Qc = contact_increment([0.04, 0.03, 0.0], Q, left, left, share=1.0, lever=0.06)
    assert np.allclose(u, [0.04, 0.0, 0.0])  # slides along it
    assert np.allclose(Qc - Q, np.diag([0.03**2, 0.03**2, 0.0]))  # SD = the travel taken away
    # moving away from the wall: nothing taken away, nothing added
    u, Qc = contact_increment([0.04, -0.03, 0.0], Q, left, left, share=1.0, lever=0.06)
    assert np.allclose(u, [0.04, -0.03, 0.0]) and np.allclose(Qc, Q)
    # head on into a wall and a second one on the left (a corner): no travel at all
    corner = np.array([[1.0, 0.0], [0.0, 1.0]])
    u, _ = contact_increment([0.04, 0.03, 0.0], Q, corner, corner, share=1.0, lever=0.06)
    assert np.allclose(u[:2], 0.0)


def test_a_wall_first_touched_during_the_step_takes_half_the_travel_into_it_and_its_uniform_variance():
    Q = np.zeros((3, 3))
    ahead = np.array([[1.0, 0.0]])
    u, Qc = contact_increment([0.05, 0.0, 0.0], Q, np.zeros((0, 2)), ahead, share=0.5, lever=0.06)
    assert np.allclose(u, [0.025, 0.0, 0.0])
    expected = (0.5 * 0.025) ** 2 * np.eye(2) + np.diag([0.05**2 / 12.0, 0.0])
    assert np.allclose(Qc[:2, :2], expected) and Qc[2, 2] == 0.0
    # the end reading is in the end frame: after a quarter turn left, a wall ahead at the end was
    # on the left at the start, across the travel: nothing taken away
    u, _ = contact_increment([0.05, 0.0, np.pi / 2], Q, np.zeros((0, 2)), ahead, share=0.5, lever=0.06)
    assert np.allclose(u[:2], [0.05, 0.0])


def test_a_normal_off_the_body_faces_means_the_body_turns_flush_and_the_heading_is_uncertain():
    Q = np.zeros((3, 3))
    flush = np.array([[1.0, 0.0]])
    tilted = np.array([[np.cos(0.3), np.sin(0.3)]])  # 0.3 rad off the front face
    _, Q_flush = contact_increment([0.0, 0.0, 0.0], Q, flush, flush, share=1.0, lever=0.06)
    _, Q_tilt = contact_increment([0.0, 0.0, 0.0], Q, tilted, tilted, share=1.0, lever=0.06)
    assert Q_flush[2, 2] == 0.0 and Q_tilt[2, 2] > 0.0
    assert np.isclose(Q_tilt[2, 2], 0.3**2)  # SD: the angle to the nearest face


def test_the_heading_share_of_a_contact_is_its_own_setting():
    Q = np.zeros((3, 3))
    tilted = np.array([[np.cos(0.3), np.sin(0.3)]])
    u = [0.0, 0.0, 0.2]
    _, Q_all = contact_increment(u, Q, tilted, tilted, share=1.0, lever=0.06)
    _, Q_turn = contact_increment(u, Q, tilted, tilted, share=1.0, lever=0.06, turn_share=0.1)
    assert np.isclose(Q_all[2, 2], 0.5**2) and np.isclose(Q_turn[2, 2], 0.05**2)
    assert np.array_equal(Q_all[:2, :2], Q_turn[:2, :2])  # the translation keeps the lever of the turn
    Qb = bumped_covariance(np.array([0.0, 0.0, 0.2]), Q, share=1.0, lever=0.06, turn_share=0.1)
    assert np.isclose(Qb[2, 2], 0.02**2)


def test_a_body_wedged_between_walls_whose_directions_do_not_turn_has_not_turned():
    Q = np.zeros((3, 3))
    wedged = np.array([[-0.9, 0.43], [0.99, -0.12]])  # two walls facing each other, off the body's faces
    wedged /= np.linalg.norm(wedged, axis=1, keepdims=True)
    u, Qc = contact_increment([0.0, 0.0, 0.34], Q, wedged, wedged, share=1.0, lever=0.06, turn_share=0.1)
    tilt = np.pi - np.arctan2(wedged[0, 1], wedged[0, 0])  # the larger angle off a face normal
    assert u[2] == 0.0 and np.isclose(Qc[2, 2], (0.1 * tilt) ** 2)  # the misalignment's share, not the turn's
    # The same walls seen turned by -0.34 in the robot frame: the body did turn.
    c, s = np.cos(-0.34), np.sin(-0.34)
    turned = wedged @ np.array([[c, s], [-s, c]])
    assert not turn_blocked(wedged, turned, 0.34)
    assert contact_increment([0.0, 0.0, 0.34], Q, wedged, turned, share=1.0, lever=0.06)[0][2] == 0.34
    # One wall, or walls along the body's faces (a face turns with the body), or a small turn: no evidence.
    assert not turn_blocked(wedged[:1], wedged[:1], 0.34)
    faces = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert not turn_blocked(faces, faces, 0.34)
    assert not turn_blocked(wedged, wedged, 0.05)
    # Wedged at the start, but only a face's direction is left at the end: that face turns with the
    # body, so nothing shows the turn was held. Two directions 3 degrees apart are one wall.
    tilted_and_face = np.array([[np.cos(0.5), np.sin(0.5)], [-1.0, 0.0]])
    assert not turn_blocked(tilted_and_face, tilted_and_face[1:], 0.34)
    assert turn_blocked(tilted_and_face, tilted_and_face[:1], 0.34)
    near = np.array([[np.cos(0.5), np.sin(0.5)], [np.cos(0.55), np.sin(0.55)]])
    assert not turn_blocked(near, near, 0.34)


def test_the_blocked_turn_rule_agrees_with_the_simulator():
    """The simulated Scout wedged between walls drops its turn (``robot._slide``) while its
    encoders count it: over a wall pusher's episode every step the rule calls blocked turned less
    than a third of its odometric turn, within 3 SD of the heading ``contact_increment`` then
    predicts, and the rule finds those steps."""
    from agents.policies import WallPusher

    env = gym.make("ScoutSLAM-v0", fov_deg=68, encoder_noise_deg_s=120, observation_keys=("pose_estimate",),
                   association="known", feature_distinctiveness="normal", max_episode_steps=1500)
    policy = WallPusher(seed=23)
    obs, info = env.reset(seed=23)
    base = env.unwrapped
    before, previous = base.slam_input.true_pose.copy(), np.zeros((0, 2))
    called, stuck, covered = [], [], []
    for _ in range(1500):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        step = base.slam_input
        true_turn = float(np.angle(np.exp(1j * (step.true_pose[2] - before[2]))))
        if turn_blocked(previous, step.contacts, float(step.u[2])):
            called.append(abs(true_turn) / abs(step.u[2]))
            u, Qc = contact_increment(step.u, step.Q, previous, step.contacts, 1.0, 0.06, 0.1)
            covered.append(abs(true_turn - u[2]) <= 3.0 * np.sqrt(Qc[2, 2]))
        if len(previous) >= 2 and abs(step.u[2]) > 0.2 and abs(true_turn) < 0.02:
            stuck.append(turn_blocked(previous, step.contacts, float(step.u[2])))
        before, previous = step.true_pose.copy(), step.contacts
    env.close()
    assert len(called) >= 3 and max(called) < 1 / 3 and all(covered)
    assert len(stuck) >= 3 and np.mean(stuck) >= 0.8


def test_the_simulated_scout_keeps_its_turn_in_wall_contact_within_the_default_heading_noise():
    """The simulated Scout's turn is its commanded one while it touches a wall (the solver backs
    the body off instead of stopping the turn, ``robot._slide``): over the contact steps of the
    wall pusher and the random walk, the heading error of the odometry is about the encoders' own,
    and the default bumper model (``SlipConfig.bump_turn_share``) covers it."""
    from agents.policies import RandomWalk, WallPusher

    cfg = SlipConfig()
    ratios, covered = [], []
    for seed, policy in ((0, WallPusher(seed=0)), (1, WallPusher(seed=1)), (0, RandomWalk(seed=0))):
        env = gym.make("ScoutSLAM-v0", observation_keys=("pose_estimate",), max_episode_steps=1500)
        obs, info = env.reset(seed=seed)
        base = env.unwrapped
        before, previous = base.slam_input.true_pose.copy(), np.zeros((0, 2))
        for _ in range(1500):
            obs, _, _, _, info = env.step(policy.act(obs, info))
            step = base.slam_input
            if len(previous) or len(step.contacts):
                error = np.angle(np.exp(1j * (step.true_pose[2] - before[2] - step.u[2])))
                _, Qc = contact_increment(step.u, step.Q, previous, step.contacts, cfg.bump_share, cfg.bump_lever,
                                          cfg.bump_turn_share)
                ratios.append(error**2 / step.Q[2, 2])
                covered.append(abs(error) <= 3.0 * np.sqrt(Qc[2, 2]))
            before, previous = step.true_pose.copy(), step.contacts
        env.close()
    assert len(ratios) > 200
    assert np.mean(ratios) < 2.0  # about the encoders' noise: contact costs the heading little
    assert np.mean(covered) >= 0.99


@pytest.mark.parametrize("turn_steps", [5, 13, 20])
def test_dead_reckoning_through_wall_contacts_keeps_to_the_true_path_where_the_encoders_do_not(turn_steps):
    """The real Scout driven at walls at three angles (sliding along one, stuck in a corner): the
    bumper's contact directions take out the travel the walls stopped."""
    env = gym.make("ScoutSLAM-v0", max_episode_steps=10_000, observation_keys=("pose_estimate",),
                   encoder_noise_deg_s=1.0)
    env.reset(seed=0)
    base = env.unwrapped
    for _ in range(60):
        env.step(np.array([0.6, 0.6]))
    for _ in range(turn_steps):
        env.step(np.array([-0.6, 0.6]))
    raw = corrected = base.slam_input.true_pose.copy()
    previous, in_contact = np.zeros((0, 2)), 0
    for _ in range(200):
        env.step(np.array([1.0, 1.0]))
        step = base.slam_input
        in_contact += step.bumped
        raw = compose(raw, step.u)
        u, _ = contact_increment(step.u, step.Q, previous, step.contacts, share=0.5, lever=0.06)
        corrected, previous = compose(corrected, u), step.contacts
    env.close()
    raw_error = np.hypot(*(raw[:2] - step.true_pose[:2]))
    corrected_error = np.hypot(*(corrected[:2] - step.true_pose[:2]))
    assert in_contact > 40
    assert raw_error > 0.5 and corrected_error < 0.1 * raw_error


def test_share_is_the_weighted_fit_of_what_the_scans_take_back_with_its_standard_error():
    mon = SlipMonitor(SlipConfig(gain=3.0, smoothing=0.3, min_travel=0.002, dead_zone=0.2))
    assert mon.share == 0.0 and mon.share_se == np.inf and mon.excess() == 0.0
    for k in range(60):  # the scans say 70% of each step's travel did not happen, at varying speeds
        d = 0.022 * (1 + k % 3)
        mon.observe(d, -0.7 * d, 1e-4)  # offset along the travel: 70% of it backwards, SD 1 cm
    assert mon.share == pytest.approx(0.7, abs=1e-9)
    # Standard error of the fading-weight fit: sqrt(sum a^2 d^2 / s^2) / sum a d^2 / s^2, about
    # sqrt(a / (2 - a)) s / d here (d 2.2-6.6 cm, s 1 cm): about 0.09.
    assert 0.05 < mon.share_se < 0.2
    assert mon.excess() == pytest.approx(0.7 - 0.2 - 2 * mon.share_se)
    mon.observe(0.001, 5.0, 1e-4)  # 1 mm: all noise, not counted
    assert mon.share == pytest.approx(0.7, abs=1e-9)
    # A precise scan outweighs an imprecise one: the share follows the precise one.
    mon.reset()
    mon.observe(0.03, -0.03, 1e-6)
    mon.observe(0.03, 0.0, 1e-2)
    assert mon.share > 0.9
    mon.reset()
    assert mon.share == 0.0


def test_noise_is_added_beyond_the_dead_zone_along_and_a_quarter_across_the_travel():
    mon = SlipMonitor(SlipConfig(gain=3.0, smoothing=1.0, min_travel=0.002, dead_zone=0.2))
    Q = np.diag([1e-6, 2e-6, 3e-6])
    u = np.array([0.03, 0.04, 0.1])  # 5 cm, direction (0.6, 0.8) in the robot frame
    assert mon.inflate(u, Q) is Q  # no evidence yet: the encoders as they are
    mon.observe(0.1, -0.015, 1e-8)  # share 0.15 (SD 0.1 mm: a negligible standard error), in the dead zone
    assert mon.share == pytest.approx(0.15) and mon.inflate(u, Q) is Q
    mon.observe(0.1, -0.09, 1e-8)  # share 0.9
    Qs = mon.inflate(u, Q)
    var = (3.0 * mon.excess() * 0.05) ** 2
    assert mon.excess() == pytest.approx(0.9 - 0.2, abs=0.01)
    along, across = np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    extra = Qs[:2, :2] - Q[:2, :2]
    assert along @ extra @ along == pytest.approx(var)
    assert across @ extra @ across == pytest.approx(0.25 * var)
    assert Qs[2, 2] == Q[2, 2] and np.array_equal(Qs[:2, 2], Q[:2, 2])
    assert np.array_equal(Q, np.diag([1e-6, 2e-6, 3e-6]))  # not modified in place
    mon.reset()
    mon.observe(0.1, -0.09, 1e-2)  # SD 10 cm
    assert mon.share == pytest.approx(0.9) and mon.excess() == 0.0  # not significant: no extra noise


def test_pose_offset_is_the_pose_error_the_observations_imply():
    from slam_gym.slam.ekf import FeatureEKF

    rng = np.random.default_rng(2)
    ekf = FeatureEKF(np.array([1.0, 1.0, 0.2]), np.diag([1e-4, 1e-4, 1e-5]))
    ekf.add_features(np.column_stack([rng.uniform(1, 4, 8), rng.uniform(-3, 3, 8)]), np.diag([1e-8, 1e-8]))
    true_pose = ekf.x[:3] + [-0.03, 0.02, 0.0]  # the robot is 3 cm behind and 2 cm left of the estimate
    d = ekf.feature_means - true_pose[:2]
    z = np.column_stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0]) - true_pose[2]])
    prepared = ekf.prepare_update(np.arange(8), z, np.diag([1e-8, 1e-8]))
    for direction, expected in (([1.0, 0.0], -0.03), ([0.0, 1.0], 0.02), ([0.6, 0.8], -0.002)):
        along, var = prepared.pose_offset_along(np.array(direction))
        assert along == pytest.approx(expected, abs=2e-3)
        assert 0.0 < var < 0.02**2
    one = ekf.prepare_update(np.arange(1), z[:1], np.diag([1e-8, 1e-8]))
    assert one.pose_offset_along(np.array([1.0, 0.0])) is None  # one observation cannot fix a pose


def _push_against_a_wall(**slip):
    """Worst pose error from the end of 60 steps along the corridor on, steps in collision and
    steps lost over the 300 steps pushing a wall that follow, and (error at the previous step,
    error after) of each relocation among them."""
    env = gym.make("ScoutSLAM-v0", max_episode_steps=10_000, observation_keys=("pose_estimate",),
                   slam_config={"slip": slip})
    obs, info = env.reset(seed=0)
    slam = env.unwrapped.slam
    for _ in range(60):  # along the corridor
        obs, _, _, _, info = env.step(np.array([0.6, 0.6]))
    errors, collided, lost, relocated = [info["pose_error"]], 0, 0, []
    for i in range(300):  # turn to the wall, then full speed into it (sliding, then stuck in a corner)
        obs, _, _, _, info = env.step(np.array([-0.6, 0.6]) if i <= 12 else np.array([1.0, 1.0]))
        if info["relocalized"]:
            relocated.append((errors[-1], info["pose_error"]))
        errors.append(info["pose_error"])
        collided += info["collision"]
        lost += slam.lost
    env.close()
    return max(errors), collided, lost, relocated


@pytest.mark.parametrize("changes", [{}, {"gain": None}])
def test_with_the_bumper_pushing_a_wall_keeps_the_pose_on_the_map(changes):
    worst, collided, lost, relocated = _push_against_a_wall(**changes)
    assert collided > 200  # it really pressed against the wall
    assert worst < 0.05 and lost == 0 and not relocated


def test_the_slip_monitor_alone_bounds_the_push():
    worst, collided, lost, relocated = _push_against_a_wall(bump_share=None)
    assert collided > 200
    # Where the slide ends in a corner the filter has fallen behind (0.9 m) and may lose track
    # for a few scans; each relocation at least halves the error (0.64 m to 0.30 and 0.24 m:
    # the slide goes on).
    assert worst < 1.25 and lost <= 10
    assert all(after < 0.5 * before for before, after in relocated)


def test_trusting_the_encoders_the_filter_drives_off_its_map():
    worst, collided, _, _ = _push_against_a_wall(bump_share=None, gain=None)
    assert collided > 200 and worst > 2.0


class _Pusher:
    """A stubborn policy (an untrained agent's habit): drive on; after a bump keep pushing at full
    speed for ``hold`` steps, then back off and turn by a random angle."""

    def __init__(self, hold: int, seed: int):
        self.hold, self.rng, self.plan, self.pushing = hold, np.random.default_rng(seed), [], 0

    def act(self, info) -> np.ndarray:
        if self.plan:
            return self.plan.pop(0)
        if info["collision"] or self.pushing:
            self.pushing += 1
            if self.pushing > self.hold:
                self.pushing = 0
                turn = self.rng.choice([-1.0, 1.0])
                self.plan = [np.array([-0.6, -0.6])] * 3 + [np.array([-turn, turn])] * int(self.rng.integers(4, 16))
            return np.array([1.0, 1.0])
        wobble = self.rng.normal(0.0, 0.15)
        return np.clip(np.array([0.9 - wobble, 0.9 + wobble]), -1.0, 1.0)


def _push_around(seed: int, steps: int = 1000, hold: int = 40, **slip):
    env = gym.make("ScoutSLAM-v0", max_episode_steps=steps, observation_keys=("pose_estimate",),
                   slam_config={"slip": slip})
    _, info = env.reset(seed=seed)
    slam = env.unwrapped.slam
    policy = _Pusher(hold, seed)
    worst, collided, lost, relocated = 0.0, 0, 0, 0
    for _ in range(steps):
        _, _, _, _, info = env.step(policy.act(info))
        worst = max(worst, info["pose_error"])
        collided += info["collision"]
        lost += slam.lost
        relocated += info["relocalized"]
    env.close()
    return worst, collided, lost, relocated


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_policy_that_keeps_pushing_walls_never_loses_the_scout(seed):
    worst, collided, lost, relocated = _push_around(seed)
    assert collided > 200
    assert worst < 0.5 and lost == 0 and relocated == 0


def test_trusting_the_encoders_a_pushing_policy_loses_the_scout():
    worst, collided, lost, relocated = _push_around(0, bump_share=None, gain=None)
    assert collided > 200 and (worst > 1.0 or relocated > 0)


def _wall_pusher_episode(fov: float, noise: float, layout: str, seed: int, steps: int = 2000):
    from agents.policies import WallPusher

    env = gym.make("ScoutSLAM-v0", fov_deg=fov, encoder_noise_deg_s=noise, layout=layout, association="known",
                   feature_distinctiveness="normal", observation_keys=("pose_estimate",), max_episode_steps=steps)
    policy = WallPusher(seed=seed)
    obs, info = env.reset(seed=seed)
    nees, worst, collided = [], 0.0, 0
    for _ in range(steps):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        nees.append(info["nees"])
        worst = max(worst, info["pose_error"])
        collided += info["collision"]
    env.close()
    return np.array(nees), worst, collided


@pytest.mark.parametrize("fov, noise, layout, seed", [
    (68, 30, "office", 0), (68, 30, "office", 1), (68, 30, "office", 2),  # the narrow camera of a real robot
    (68, 120, "random", 1), (360, 120, "random", 2), (360, 30, "office", 3),
])
def test_a_driver_that_never_backs_off_walls_gets_consistent_estimates(fov, noise, layout, seed):
    """With ids known the filter is consistent while the driver presses walls: median pose NEES in
    the 3-dof 95% band, at most 10% of the steps above it, the pose within 0.5 m."""
    nees, worst, collided = _wall_pusher_episode(fov, noise, layout, seed)
    assert collided > 50
    assert 0.22 <= np.median(nees) <= 9.35
    assert np.mean(nees > 9.35) <= 0.10
    assert worst < 0.5


def test_trusting_the_encoders_the_same_driver_gets_inconsistent_estimates():
    """The control for the test above: with the bumper model and the slip monitor switched off
    (the encoders trusted, the blocked travel carried as if it happened) the filter is overconfident."""
    from agents.policies import WallPusher

    env = gym.make("ScoutSLAM-v0", fov_deg=68, encoder_noise_deg_s=30, association="known",
                   feature_distinctiveness="normal", observation_keys=("pose_estimate",), max_episode_steps=2000,
                   slam_config={"slip": {"bump_share": None, "gain": None}})
    policy = WallPusher(seed=1)
    obs, info = env.reset(seed=1)
    nees = []
    for _ in range(2000):
        obs, _, _, _, info = env.step(policy.act(obs, info))
        nees.append(info["nees"])
    env.close()
    assert np.median(nees) > 9.35 or np.mean(np.array(nees) > 9.35) > 0.10


def test_an_acute_corner_stops_the_travel_and_contacts_must_be_unit_vectors():
    from slam_gym.slam import FeatureSLAM

    corner = np.array([[1.0, 0.0], [-0.5, np.sqrt(3) / 2]])  # walls meeting at 60 degrees
    u, _ = contact_increment([0.04, 0.04, 0.0], np.zeros((3, 3)), corner, corner, share=1.0, lever=0.06)
    assert np.allclose(u[:2], 0.0)
    slam = FeatureSLAM()
    slam.reset(np.zeros(3))
    with pytest.raises(ValueError, match="unit vectors"):
        slam.step(np.zeros(3), np.eye(3) * 1e-6, np.zeros((0, 2)), np.zeros((0, 2)), np.eye(2) * 1e-4,
                  contacts=np.array([[2.0, 0.0]]))
