"""The KLT virtual place sensor (second paper, section V.D) on ring-camera images of the office."""

from __future__ import annotations

import numpy as np
import pytest

from slam_gym.angles import wrap_angle
from slam_gym.place_recognition import Match, PlaceRecognizer, PlaceRecognizerConfig
from slam_gym.sensors.ring_camera import RingCamera, RingCameraConfig
from slam_gym.world import World, WorldConfig

W = RingCameraConfig().shape[1]


@pytest.fixture(scope="module")
def office():
    world = World.build(WorldConfig(), 0, 0.06)
    return world, RingCamera(RingCameraConfig(), world.walls)


def _room_of(world, xy):
    for room in world.layout.rooms:
        if room.x0 <= xy[0] <= room.x1 and room.y0 <= xy[1] <= room.y1:
            return room
    return None


def _near_pose(world, rng, src, radius):
    for _ in range(200):
        r, a = rng.uniform(0.0, radius), rng.uniform(0.0, 2 * np.pi)
        q = np.array([src[0] + r * np.cos(a), src[1] + r * np.sin(a), rng.uniform(-np.pi, np.pi)])
        if world.inside(q[0], q[1]):
            return q
    return np.array([src[0], src[1], rng.uniform(-np.pi, np.pi)])


def test_revisit_found_in_rotated_image_and_shift_equals_rotation(office):
    world, cam = office
    rng = np.random.default_rng(7)
    for _ in range(6):
        pr = PlaceRecognizer()
        p = np.array(world.sample_free_pose(rng))
        assert pr.add(cam.render(p), p, np.eye(3) * 0.01) == 0
        k = int(rng.integers(-W // 2 + 1, W // 2))
        q = p.copy()
        q[2] += 2 * np.pi * k / W + rng.uniform(-0.3, 0.3) * 2 * np.pi / W  # sub-column jitter
        m = pr.query(cam.render(q), q, np.eye(3) * 0.01)
        assert isinstance(m, Match) and m.node == 0
        assert m.degree >= 90
        assert abs(m.shift + k) <= 1  # query rolled by -shift lines up with the stored image
        assert abs(wrap_angle(m.rotation - 2 * np.pi * k / W)) <= 2 * np.pi / W + 1e-9
        # a few centimetres away, any heading
        q2 = _near_pose(world, rng, p, 0.05)
        m2 = pr.query(cam.render(q2), q2, np.eye(3) * 0.01)
        assert m2 is not None and m2.node == 0 and m2.degree >= PlaceRecognizerConfig().min_tracked
        k2 = (q2[2] - p[2]) * W / (2 * np.pi)
        assert abs((m2.shift + k2 + W / 2) % W - W / 2) <= 1.5


def test_different_room_rejected(office):
    world, cam = office
    rng = np.random.default_rng(3)
    pr = PlaceRecognizer()
    stored = []
    while len(stored) < 8:
        p = np.array(world.sample_free_pose(rng))
        room = _room_of(world, p)
        if room is not None and not room.name.startswith("corridor"):
            stored.append(p)
    for p in stored:
        pr.add(cam.render(p), p, None)
    rejected = 0
    for _ in range(20):
        q = np.array(world.sample_free_pose(rng))
        if _room_of(world, q) in [_room_of(world, p) for p in stored]:
            continue
        if np.min(np.hypot(*(np.array(stored)[:, :2] - q[:2]).T)) < 2.0:
            continue
        assert pr.query(cam.render(q), q, None) is None
        rejected += 1
    assert rejected >= 5


def test_pose_gate_and_exclude_recent(office):
    world, cam = office
    p = np.array(world.sample_free_pose(np.random.default_rng(5)))
    image = cam.render(p)
    pr = PlaceRecognizer()
    pr.add(image, p + [5.0, 0.0, 0.0], np.eye(3) * 0.01)  # the same image, stored 5 m away, confident
    assert pr.query(image, p, np.eye(3) * 0.01) is None  # gated out
    m = pr.query(image, p, np.eye(3) * 4.0)  # uncertain enough: the gate lets it through
    assert m is not None and m.mahalanobis2 == pytest.approx(25.0 / 4.01, rel=1e-6)
    assert pr.query(image, p, None) is not None  # unknown covariance never gates
    assert pr.query(image, p, np.eye(3) * 4.0, exclude_recent=1) is None
    assert pr.query(image, exclude_recent=5) is None


def test_config_validation():
    PlaceRecognizerConfig()
    bad = [
        ("max_corners", 0),
        ("quality_level", 0.0),
        ("quality_level", 1.5),
        ("min_distance", -1.0),
        ("lk_window", 10),
        ("lk_window", 1),
        ("lk_levels", 9),
        ("fb_threshold", 0.0),
        ("min_tracked", 0),
        ("min_tracked", 101),
        ("n_candidates", 0),
        ("n_shift_hypotheses", 0),
        ("refine", 1),
        ("pretest_corners", -1),
        ("gate_chi2", 0.0),
        ("gate_chi2", -3.0),
        ("max_descriptor_distance", 0.0),
        ("max_corners", 2.5),
    ]
    for name, value in bad:
        with pytest.raises(ValueError, match=name):
            PlaceRecognizerConfig(**{name: value})
    pr = PlaceRecognizer()
    with pytest.raises(ValueError, match="uint8"):
        pr.add(np.zeros((40, 256, 3), np.float32), (0, 0, 0))
    pr.add(np.zeros((40, 256, 3), np.uint8), (0, 0, 0))  # a blank image: no corners, still stored
    with pytest.raises(ValueError, match="shape"):
        pr.query(np.zeros((40, 128, 3), np.uint8))
    assert pr.query(np.zeros((40, 256, 3), np.uint8)) is None
    with pytest.raises(ValueError, match="covariance"):
        pr.add(np.zeros((40, 256, 3), np.uint8), (0, 0, 0), np.eye(4))


def measure_precision_recall(seeds=(0, 1), n_stored=60, n_queries=40, config=None):
    """Queries near a stored place (< 0.3 m, any heading) should match a place within 0.5 m; queries
    more than 1.5 m from every stored place should not match. No pose gate (appearance only)."""
    tp = fp = positives = far = false_alarms = 0
    for seed in seeds:
        world = World.build(WorldConfig(), seed, 0.06)
        cam = RingCamera(RingCameraConfig(), world.walls)
        rng = np.random.default_rng(1000 + seed)
        pr = PlaceRecognizer(config)
        stored = np.array([world.sample_free_pose(rng) for _ in range(n_stored)])
        for p in stored:
            pr.add(cam.render(p), p, None)
        for _ in range(n_queries):
            q = _near_pose(world, rng, stored[rng.integers(n_stored)], 0.3)
            positives += 1
            m = pr.query(cam.render(q), q, None)
            if m is not None:
                d = np.hypot(*(stored[m.node, :2] - q[:2]))
                tp += d < 0.5
                fp += d > 1.5
            for _ in range(1000):
                f = np.array(world.sample_free_pose(rng))
                if np.min(np.hypot(*(stored[:, :2] - f[:2]).T)) > 1.5:
                    break
            else:
                continue
            far += 1
            if pr.query(cam.render(f), f, None) is not None:
                fp += 1
                false_alarms += 1
    precision = tp / max(1, tp + fp)
    recall = tp / max(1, positives)
    return precision, recall, dict(tp=int(tp), fp=int(fp), positives=positives, far=far, false_alarms=false_alarms)


def test_precision_recall_against_ground_truth_proximity():
    precision, recall, counts = measure_precision_recall()
    print(f"precision={precision:.3f} recall={recall:.3f} {counts}")
    assert precision >= 0.95, counts
    assert recall >= 0.8, counts


def test_descriptor_prefilter_keeps_the_nearest_candidates_ties_in_node_order():
    """Past a few hundred places the candidates are pre-selected by a matrix-vector form of the
    descriptor distance; ranked exactly afterwards, they are the ``n_candidates`` nearest of all
    gated places, equal distances (repeated images) going to the newer node."""
    rng = np.random.default_rng(3)
    rec = PlaceRecognizer(PlaceRecognizerConfig())
    images = [rng.integers(0, 256, (40, 64, 3), dtype=np.uint8) for _ in range(120)]
    for k in range(900):  # every image stored several times: exact ties everywhere
        rec.add(images[k % len(images)] if k % 7 else images[(k * 13) % len(images)], (0.0, 0.0, 0.0))
    k = rec.config.n_candidates
    for q in range(40):
        query = images[q] if q % 2 else rng.integers(0, 256, (40, 64, 3), dtype=np.uint8)
        _, _, desc = rec._prepare(query)
        gated = np.flatnonzero(rng.random(len(rec)) < 0.8)
        exact = np.sum((rec._desc.view[gated] - desc) ** 2, axis=1)
        expected = gated[np.lexsort((-gated, exact))[:k]]
        few = rec._nearest_few(gated, desc, len(rec))
        assert len(few) < len(gated) // 4  # the prefilter ran
        d2 = np.sum((rec._desc.view[few] - desc) ** 2, axis=1)
        assert np.array_equal(few[np.lexsort((-few, d2))[:k]], expected)
