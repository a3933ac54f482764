"""The learnt scale of the sensor noise (``slam_gym.slam.noise_adaptation``): the truncated
median it inverts, the estimator in closed loop, and the filter told half the sensor noise's SD."""

import math

import numpy as np
import pytest

from slam_gym import metrics
from slam_gym.ground_truth import FeatureTruth
from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig
from slam_gym.slam.association import chi2_threshold
from slam_gym.slam.config import NoiseAdaptationConfig
from slam_gym.slam.noise_adaptation import SensorNoiseScale, _median, innovation_scale, truncated_median

from test_slam_synth import SynthWorld, run_loop

GATE = float(chi2_threshold(0.99, 2))


def test_the_truncated_median_and_its_inverse():
    # a matched filter's pairings inside a 99% gate: the median is F^-1(0.495)
    assert truncated_median(1.0, GATE) == pytest.approx(-2.0 * math.log(1.0 - 0.99 / 2.0))
    rng = np.random.default_rng(0)
    for k in (0.3, 1.0, 4.0, 10.0):
        d2 = k * rng.chisquare(2, 200_000)
        assert truncated_median(k, GATE) == pytest.approx(np.median(d2[d2 <= GATE]), rel=0.02)
        assert innovation_scale(truncated_median(k, GATE), GATE) == pytest.approx(k, rel=1e-6)
    assert innovation_scale(0.6 * GATE, GATE) == 1e3  # beyond any truncated median


def _closed_loop(true_scale, pairings, seed=0, share=1.0):
    """The estimator fed the gated distances of a filter whose noise is ``true_scale`` times the
    noise it is given, each computed with its current scale."""
    rng = np.random.default_rng(seed)
    noise = SensorNoiseScale(NoiseAdaptationConfig(), 0.99)
    scales = []
    for _ in range(pairings // 5):
        d2 = true_scale / noise.scale * rng.chisquare(2, 5)
        d2 = d2[d2 <= GATE]
        noise.observe(d2, np.full(len(d2), share))
        scales.append(noise.scale)
    return np.array(scales)


def test_a_matched_filter_keeps_the_noise_it_is_given():
    for seed in range(5):
        assert (_closed_loop(1.0, 20_000, seed) == 1.0).all()


@pytest.mark.parametrize("true_scale", [4.0, 9.0])
def test_an_underestimated_noise_is_learnt(true_scale):
    scales = _closed_loop(true_scale, 3000)
    assert scales[0] == 1.0
    assert scales[-1] == pytest.approx(true_scale, rel=0.3)
    assert (scales >= 1.0).all() and (scales <= 16.0).all()


def test_pairings_dominated_by_pose_or_map_uncertainty_do_not_count():
    noise = SensorNoiseScale(NoiseAdaptationConfig(), 0.99)
    for _ in range(100):
        noise.observe(np.full(5, 8.0), np.full(5, 0.05))  # distances far too large, but not the sensor's doing
    assert noise.scale == 1.0
    off = SensorNoiseScale(NoiseAdaptationConfig(window=None), 0.99)
    off.observe(np.full(500, 8.0), np.ones(500))
    assert off.scale == 1.0


def _run(world_seed, told_sd, window, noise=None, **world_settings):
    world = SynthWorld(np.random.default_rng(world_seed), clutter_rate=0.0, **world_settings)
    given = world.R * told_sd**2
    slam = FeatureSLAM(FeatureSLAMConfig(sensor=world.sensor_model(), noise={"window": window, **(noise or {})}),
                       np.random.default_rng(1))
    truth = FeatureTruth()
    pose = world.start_pose()
    slam.reset(pose)
    for _ in range(500):
        u_true = world.loop_increment()
        u, Q = world.odometry(u_true)
        pose = world.move(pose, u_true)
        z, a, ids = world.scan(pose)
        report = slam.step(u, Q, z, a, given)
        truth.observe(report, ids)
    view = truth.map_view(report, world.features)
    return slam, report, metrics.n_duplicates(view.true_ids), len(view.true_ids)


def test_a_filter_told_half_the_sensor_noise_learns_it_and_maps_fewer_duplicates():
    """Told 0.5x the sensor's SD (a quarter of its variance), the filter learns a scale near 4 and
    maps each landmark about once; without the adaptation it maps many twice."""
    slam, _, dups, mapped = _run(0, 0.5, 50)
    _, _, dups_fixed, mapped_fixed = _run(0, 0.5, None)
    assert 2.5 <= slam.noise.scale <= 6.0
    assert dups_fixed >= 10 and dups <= dups_fixed / 3, (dups, mapped, dups_fixed, mapped_fixed)


@pytest.mark.parametrize("world_seed", [0, 1])
def test_the_scale_is_learnt_where_the_underestimate_makes_the_pose_dominate_the_innovations(world_seed):
    """A sensor precise against the odometry (1 cm, 0.01 rad): told half its SD, the pairings'
    noise shares det(lambda R) / det(S) fall to 0.1-0.2 (the underestimate itself shrinks them), so
    a cutoff of 0.25 counts too few of them to fill one window and the scale never moves; the
    default cutoff learns it, and told the right noise keeps 1."""
    precise = {"sigma_r": 0.01, "sigma_b": 0.01}
    slam, _, dups, mapped = _run(world_seed, 0.5, 50, **precise)
    blind, _, dups_blind, mapped_blind = _run(world_seed, 0.5, 50, noise={"min_noise_share": 0.25}, **precise)
    assert blind.noise.scale == 1.0 and dups_blind >= 20, (dups_blind, mapped_blind)
    assert 1.5 <= slam.noise.scale <= 6.0
    assert dups <= dups_blind / 4, (dups, mapped, dups_blind, mapped_blind)
    matched, _, _, _ = _run(world_seed, 1.0, 50, **precise)
    assert matched.noise.scale == 1.0


def test_a_relative_cutoff_learns_where_every_share_is_below_the_fixed_one():
    """Noisier odometry (SD 10%, 5% and 10% of the travel and turn): told half the sensor's SD,
    the shares lie below 0.1, so the default learns nothing and maps many duplicates; a cutoff
    set by each window's median share (``relative_share``) learns the scale."""
    world = {"sigma_r": 0.01, "sigma_b": 0.01, "odo_frac": (0.1, 0.05, 0.1)}
    fixed, _, dups_fixed, mapped_fixed = _run(0, 0.5, 50, **world)
    slam, _, dups, mapped = _run(0, 0.5, 50, noise={"relative_share": 0.5}, **world)
    assert fixed.noise.scale == 1.0 and dups_fixed >= 10, (dups_fixed, mapped_fixed)
    assert 2.0 <= slam.noise.scale <= 6.0
    assert dups <= dups_fixed / 4, (dups, mapped, dups_fixed, mapped_fixed)


def test_told_the_right_noise_the_filter_runs_exactly_as_without_adaptation():
    slam, report, _, _ = _run(0, 1.0, 50)
    _, fixed, _, _ = _run(0, 1.0, None)
    assert slam.noise.scale == 1.0
    assert np.array_equal(report.pose, fixed.pose) and np.array_equal(report.feature_means, fixed.feature_means)


def test_bad_noise_settings_are_value_errors():
    for settings, name in (({"window": 2}, "noise.window"), ({"trigger": 1.0}, "noise.trigger"),
                           ({"max_scale": 0.5}, "noise.max_scale"), ({"min_noise_share": 1.0}, "noise.min_noise_share"),
                           ({"relative_share": 0.0}, "noise.relative_share"), ({"relative_share": 1.5}, "noise.relative_share"),
                           ({"windows": 5}, "windows")):
        with pytest.raises(ValueError, match=name):
            FeatureSLAMConfig.from_dict({"noise": settings})


class _AlwaysSolved(SensorNoiseScale):
    """The estimator with k solved for at every estimate (``innovation_scale``), the reference the
    shortcut of ``SensorNoiseScale._side`` (solving only near the trigger) must equal."""

    def _side(self, median):
        k, c = innovation_scale(median, self.gate), self.config
        side = 1 if k >= c.trigger else -1 if (k <= 1.0 / c.trigger and self.scale > 1.0) else 0
        return side, k if side else 1.0


@pytest.mark.parametrize("trigger", [1.2, 1.5, 3.0, 2000.0])
def test_the_scale_equals_the_estimator_that_solves_for_k_every_window(trigger):
    # the distances drift up and back down, so the scale rises, holds and estimates fall below 1 / trigger
    config = NoiseAdaptationConfig(window=20, trigger=trigger)
    fast, reference = SensorNoiseScale(config, 0.99), _AlwaysSolved(config, 0.99)
    rng = np.random.default_rng(1)
    scales = []
    for t in range(4000):
        true_scale = 1.0 + 5.0 * math.sin(math.pi * t / 4000) ** 2
        d2 = true_scale / fast.scale * rng.chisquare(2, 4)
        d2 = d2[d2 <= GATE]
        share = rng.uniform(0.1, 1.0, len(d2))
        fast.observe(d2, share)
        reference.observe(d2, share)
        assert fast.scale == reference.scale and fast._last == reference._last
        scales.append(fast.scale)
    if trigger < 2000.0:
        assert max(scales) > 2.0 and scales[-1] < max(scales)  # it rose and came down again


def test_the_window_median_is_numpys():
    rng = np.random.default_rng(2)
    for n in range(1, 60):
        values = rng.chisquare(2, n)
        assert _median(values.copy()) == np.median(values)
