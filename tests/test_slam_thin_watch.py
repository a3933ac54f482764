"""Kidnaps seen through a narrow camera (``slam.thin_watch``): the scans after a thin scan that
lost every followed feature are proved against the map as it was then, and a proof elsewhere
relocates the filter; against ground truth on the synthetic loop, with a 68-degree view."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from slam_gym.angles import wrap_angle
from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig
from slam_gym.slam.config import KidnapConfig
from slam_gym.slam.relocation_session import distinct_points, merge_scans
from slam_gym.slam.thin_watch import INNER_FOV, ThinScanWatch
from test_slam_synth import SynthWorld, pose_error

FOV = math.radians(68)
KIDNAP = 400


class NarrowWorld(SynthWorld):
    """The synthetic loop seen through a 68-degree camera: two or three features a scan."""

    def scan(self, pose, pd=None, clutter_rate=None):
        z, a, ids = super().scan(pose, pd, clutter_rate)
        keep = np.abs(z[:, 1]) <= FOV / 2
        return z[keep], a[keep], ids[keep]


def _narrow_slam(seed, watch_scans, **kidnap):
    """(world, JCBB filter through the 68-degree view, start pose), the filter reset there;
    ``kidnap``: more ``KidnapConfig`` settings."""
    world = NarrowWorld(np.random.default_rng(seed), n_features=60, clutter_rate=0.0)
    config = FeatureSLAMConfig(sensor=dataclasses.replace(world.sensor_model(), fov=FOV), association="jcbb",
                               kidnap=KidnapConfig(watch_scans=watch_scans, **kidnap))
    slam = FeatureSLAM(config, np.random.default_rng(seed + 1000))
    pose = world.start_pose()
    slam.reset(pose)
    return world, slam, pose


def _run(seed, watch_scans, kidnap, steps, on_step=None, **settings):
    """Drive the loop with JCBB; with ``kidnap``, set the robot down at step KIDNAP on another
    mapped part of the loop, at least 2 m away. ``on_step(t, slam, report)`` after each step;
    ``settings``: more ``KidnapConfig`` settings. Returns per step (true pose, report), the
    filter and the world."""
    world, slam, pose = _narrow_slam(seed, watch_scans, **settings)
    krng = np.random.default_rng(seed + 2000)
    out = []
    for t in range(1, steps + 1):
        u_true = world.loop_increment()
        u, Q = world.odometry(u_true)
        pose = world.move(pose, u_true)
        if kidnap and t == KIDNAP:
            while True:
                a = krng.uniform(-np.pi, np.pi)
                to = np.array([world.radius * np.cos(a), world.radius * np.sin(a), wrap_angle(a + np.pi / 2)])
                if np.hypot(*(to[:2] - pose[:2])) > 2.0:
                    break
            pose = to
        z, attrs, _ = world.scan(pose)
        out.append((pose.copy(), slam.step(u, Q, z, attrs, world.R)))
        if on_step is not None:
            on_step(t, slam, out[-1][1])
    return out, slam, world


def _position_error(true_pose, report):
    e = pose_error(true_pose, report.pose)
    return float(np.hypot(e[0], e[1]))


def test_a_kidnap_through_a_narrow_camera_is_relocated_by_the_watch_and_only_by_it():
    """Six seeds: the scans right after the kidnap pair nothing, the filter maps on from the pose
    it wrongly believes and, without the watch, never notices (no loss, no relocation, metres
    off at the end). With it, at least half are relocated within 150 steps, each to within
    0.5 m of the truth, and none is relocated wrongly."""
    right = 0
    for seed in range(6):
        with_watch, _, _ = _run(seed, 60, True, 560)
        without, _, _ = _run(seed, None, True, 560)
        assert not any(r.relocalized or r.lost for _, r in without)
        assert _position_error(*without[-1]) > 2.0
        relocations = [t for t, (_, r) in enumerate(with_watch, 1) if r.relocalized]
        assert all(t >= KIDNAP for t in relocations)
        for t in relocations:
            assert _position_error(*with_watch[t - 1]) < 0.5, (seed, t)
        right += bool(relocations) and relocations[0] <= KIDNAP + 150
    assert right >= 3


@pytest.mark.parametrize("seed", [0, 3])
def test_the_watch_never_relocates_without_a_kidnap(seed, monkeypatch):
    """Two long laps through the narrow view: many thin scans lose their followed features (a
    feature leaving the view, a missed detection), and the watch runs after each, but no proof
    elsewhere ever wins."""
    starts = []
    start = ThinScanWatch.start
    monkeypatch.setattr(ThinScanWatch, "start", lambda self, *a: (starts.append(a[0]), start(self, *a))[1])
    out, _, _ = _run(seed, 60, False, 900)
    assert len(starts) >= 5  # the watch did run
    assert not any(r.relocalized for _, r in out)
    assert _position_error(*out[-1]) < 0.3


def test_the_watch_proves_only_when_its_scans_hold_more_distinct_points():
    """``ready``: enough distinct points (within the merge radius one point), and more than at the
    last proof; ``expired`` after its length; ``distinct_points`` keeps the first of each cluster."""
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 0.0], [1.05, 0.05], [2.0, 0.0]])
    assert distinct_points(pts, 0.15).tolist() == [0, 2, 4]
    watch = ThinScanWatch(length=5, merge_radius=0.15)
    assert not watch.active
    watch.start(10, index=None)
    R = np.diag([1e-4, 1e-4])
    scan = np.array([[1.0, 0.0], [2.0, 0.0]])
    watch.add(scan, np.zeros((2, 2)), R, np.zeros(3))
    assert not watch.ready(3)
    watch.add(scan + [0.02, 0.0], np.zeros((2, 2)), R, np.zeros(3))  # the same two points again
    assert not watch.ready(3)
    watch.add(np.array([[3.0, 0.0]]), np.zeros((1, 2)), R, np.zeros(3))
    assert watch.ready(3) and not watch.ready(3)  # proved once on these three
    z, _, _ = watch.merged(np.zeros(3))
    assert sorted(np.round(z[:, 0], 2).tolist()) == [1.02, 2.02, 3.0]  # newest first
    assert not watch.expired(14) and watch.expired(15)
    watch.stop()
    assert not watch.active and not watch.scans
    with pytest.raises(ValueError, match="no scans"):
        merge_scans(watch.scans, np.zeros(3), 0.15)


def test_a_thin_miss_on_the_step_a_watch_expires_begins_the_next_watch():
    """The watch that runs out and the thin miss that would start one fall on the same step:
    the new watch begins there (the miss is not lost to the old watch's end)."""
    length = 60
    out, slam, world = _run(5, length, False, 40)
    report = out[-1][1]
    assert report.n_paired >= 1  # features are followed
    slam.watch.start(slam.t + 1 - length, slam.relocation.map_index(slam.ekf, slam.table.bars))
    assert slam.watch.expired(slam.t + 1)
    # Standing still, the camera sees one point where no feature is mapped: a thin scan that
    # pairs none of the features it followed.
    means = slam.ekf.feature_means
    bearings = np.linspace(-FOV / 2, FOV / 2, 41)
    x, y, th = slam.ekf.x[:3]
    points = np.stack([x + 2.0 * np.cos(th + bearings), y + 2.0 * np.sin(th + bearings)], axis=1)
    clear = np.min(np.hypot(*(points[:, None, :] - means[None, :, :]).transpose(2, 0, 1)), axis=1)
    z = np.array([[2.0, bearings[int(np.argmax(clear))]]])
    assert clear.max() > 0.5
    report = slam.step(np.zeros(3), np.diag([1e-8, 1e-8, 1e-8]), z, np.zeros((1, 2)), world.R)
    assert report.n_paired == 0 and not report.relocalized
    assert slam.watch.active and slam.watch.since == slam.t


def test_the_misses_of_the_features_followed_lose_track_after_a_kidnap():
    """The watch's proof made unable to relocate (it asks for more points than the loop holds),
    the misses of the features followed before the kidnap still lose track: within 30 steps on
    at least 3 of 8 seeds, never before the kidnap, and at that step every feature mapped since
    the watch began (placed from the wrong pose) is gone. Not counting the misses, no seed
    loses track."""
    found = 0
    for seed in range(8):
        losses = []

        def check(t, slam, report, losses=losses):
            if report.lost and not losses:
                losses.append(t)
                assert slam.watch.active, "lost, but not at the watch"
                assert (slam.table.born < slam.watch.since).all()

        _run(seed, 60, True, 560, on_step=check, watch_support=1000)
        assert all(t >= KIDNAP for t in losses)
        found += bool(losses) and losses[0] <= KIDNAP + 30
        blind, _, _ = _run(seed, 60, True, 560, watch_support=1000, watch_misses=None)
        assert not any(r.lost for _, r in blind)
    assert found >= 3


@pytest.mark.parametrize("seed", [0, 3])
def test_the_misses_never_lose_track_without_a_kidnap(seed):
    """Two long laps through the narrow view, the watch running after every thin miss: the
    followed features it weighs leave the view or are seen again, and the filter never loses
    track."""
    out, _, _ = _run(seed, 60, False, 900)
    assert not any(r.lost for _, r in out)


def test_a_miss_is_a_followed_feature_well_inside_the_view_unpaired_and_with_nothing_beside_it():
    """``count_misses``: of four followed features, one paired, one with an unpaired observation
    in its new-feature gate, one predicted near the edge of the view (by two SD of its bearing),
    one well inside and alone: one miss. Unfollowed features never count, nor any without the
    gates (``near`` None), nor any through a sensor that sees all around (behind its walls a
    feature is predicted in view wherever it is)."""
    watch = ThinScanWatch(length=60, merge_radius=0.15)
    watch.start(0, index=None, followed=[10, 11, 12, 13])
    handles = np.array([10, 11, 12, 13, 14])
    edge = 0.5 * INNER_FOV * FOV
    zhat = np.array([[1.0, 0.0], [1.0, 0.1], [1.0, edge - 0.05], [1.0, -0.1], [1.0, 0.0]])
    sd = np.full((5, 2), 0.05)
    assoc = np.array([0, -1])  # observation 0 paired with feature 0 (handle 10)
    near = np.zeros((2, 5), bool)
    near[1, 1] = True  # observation 1, unpaired, beside feature 1
    assert watch.count_misses(handles, zhat, sd, assoc, near, 2.0, FOV) == 1
    assert watch.misses == 1
    assert watch.count_misses(handles, zhat, sd, assoc, None, 2.0, FOV) == 0
    assert watch.count_misses(handles, zhat, sd, assoc, near, 2.0, 2.0 * np.pi) == 0
    assert watch.misses == 1
    watch.stop()
    assert watch.misses == 0 and not len(watch.followed)


def test_a_loss_at_the_watch_ended_by_another_proof_ends_the_watch(monkeypatch):
    """The watch's own proof made to fail while lost, a loss at its misses is ended by the
    relocation session's proof instead: the watch ends with the loss, so its scans, placed from
    the doubted pose, are never proved again, and the next scan neither relocates nor loses
    track."""
    prove = FeatureSLAM._prove_watch
    monkeypatch.setattr(FeatureSLAM, "_prove_watch", lambda self: None if self.lost else prove(self))
    ended = []

    def check(t, slam, report):
        if report.relocalized and not ended and t > KIDNAP:
            ended.append(t)
            assert not slam.watch.active and not slam._lost_at_watch
            monkeypatch.setattr(FeatureSLAM, "_prove_watch", prove)
            z = np.array([[1.9, 0.3]])  # standing still, one detection where nothing is mapped
            after = slam.step(np.zeros(3), np.diag([1e-6] * 3), z, np.zeros((1, 2)), np.diag([1e-4, 1e-4]))
            assert not after.relocalized and not after.lost

    out, _, _ = _run(16, 60, True, 560, on_step=check)
    assert ended, "no relocation by the session's proof after a loss at the watch"
