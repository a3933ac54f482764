"""Adapters between the environment and the SLAM it runs inside ``step()``, one per ``slam`` mode.

Each adapter's SLAM sees only what a robot would (encoder odometry with its covariance, the
bumper, the feature scan, the ring image) plus, for ``association="known"``, the scan's true
identities. The adapter also keeps the bookkeeping the environment needs to judge it against
ground truth (which true feature each mapped feature came from, where each node truly was); that
bookkeeping never flows back into the SLAM.

Every adapter has ``reset(pose, image, true_pose, rows, true_ids) -> SLAMOutput`` (the start pose
and what the robot senses there), ``step(motion, rows, true_ids, image, true_pose) -> SLAMOutput``,
``map() -> MapView`` and ``slam`` (the SLAM object it runs, or None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam_gym.ground_truth import FeatureTruth, MapView
from slam_gym.growing_rows import GrowingRows
from slam_gym.odometry import DeadReckoning


@dataclass
class SLAMOutput:
    """What one SLAM step reports back to the environment."""

    pose: np.ndarray  # (3,) estimated pose
    covariance: np.ndarray  # (3, 3) its covariance
    n_false_associations: int = 0
    relocalized: bool = False
    n_forgotten: int = 0
    lost: bool = False  # the SLAM believes it has lost track


class OracleAdapter:
    """``slam=None``: no SLAM runs; the reported estimate is the true pose, zero covariance."""

    slam = None

    def reset(self, pose, image, true_pose, rows, true_ids) -> SLAMOutput:
        return SLAMOutput(np.asarray(true_pose, float).copy(), np.zeros((3, 3)))

    def step(self, motion, rows, true_ids, image, true_pose) -> SLAMOutput:
        return SLAMOutput(np.asarray(true_pose, float).copy(), np.zeros((3, 3)))

    def map(self) -> MapView:
        return MapView.empty()


class OdometryAdapter:
    """``slam="odometry"``: dead reckoning from the encoders (``DeadReckoning``); no map."""

    slam: DeadReckoning | None = None

    def reset(self, pose, image, true_pose, rows, true_ids) -> SLAMOutput:
        self.slam = DeadReckoning(pose)
        return SLAMOutput(self.slam.pose.copy(), self.slam.covariance.copy())

    def step(self, motion, rows, true_ids, image, true_pose) -> SLAMOutput:
        self.slam.predict(motion.odometry, motion.covariance)
        return SLAMOutput(self.slam.pose.copy(), self.slam.covariance.copy())

    def map(self) -> MapView:
        return MapView.empty()


class FeatureSLAMAdapter:
    """``slam="ekf"``: the first paper's feature CML (``slam_gym.slam.FeatureSLAM``).

    The adapter remembers (``ground_truth.FeatureTruth``), for each feature handle, the true
    identity of the observation that created it (-1 for clutter); a pairing of an observation with
    a feature of another identity is a false association. ``map_error`` runs over confirmed features (seen at least twice) whose
    origin is a true feature; a confirmed clutter-born feature has no true position (NaN row).
    """

    def __init__(self, configs, rng: np.random.Generator):
        from slam_gym.slam import FeatureSLAM

        config = _resolved(configs)
        self._known = config.association == "known"
        self._r = configs.sensor.measurement_covariance
        self.slam = FeatureSLAM(config, rng)
        self._features = None

    def bind(self, true_feature_positions: np.ndarray) -> None:
        """Ground truth for the map view (the world's feature positions)."""
        self._features = true_feature_positions

    def reset(self, pose, image, true_pose, rows, true_ids) -> SLAMOutput:
        """A new map at ``pose``, started from the scan there (the robot does not move: no motion,
        no noise)."""
        self._truth = FeatureTruth(self._features)
        self.slam.reset(pose)
        return self._run(np.zeros(3), np.zeros((3, 3)), rows, true_ids, False, np.zeros((0, 2)))

    def step(self, motion, rows, true_ids, image, true_pose) -> SLAMOutput:
        return self._run(motion.odometry, motion.covariance, rows, true_ids, motion.collided, motion.contact_normals)

    def _run(self, u, Q, rows, true_ids, bumped, contacts) -> SLAMOutput:
        report = self.slam.step(u, Q, rows[:, :2], rows[:, 2:], self._r, known_ids=true_ids if self._known else None,
                                bumped=bumped, contacts=contacts)
        self._report = report
        false = self._truth.observe(report, true_ids)
        return SLAMOutput(
            report.pose.copy(), report.pose_cov.copy(), n_false_associations=int(false),
            relocalized=bool(report.relocalized), n_forgotten=int(report.n_forgotten), lost=bool(report.lost),
        )

    def map(self) -> MapView:
        return self._truth.map_view(self._report, self._features)


class AppearanceSLAMAdapter:
    """``slam="appearance"``: place nodes, the KLT place sensor and a pose-graph estimator.

    The map is the revisited places (second paper, Fig. 6: landmark placement error). A revisit
    whose two nodes were truly more than ``FALSE_REVISIT_DISTANCE`` apart counts as a false
    association.
    """

    FALSE_REVISIT_DISTANCE = 1.0

    def __init__(self, configs):
        from slam_gym.slam.appearance import AppearanceSLAM

        self.slam = AppearanceSLAM(_resolved(configs))
        self._place_var = self.slam.config.place_sigma**2

    def reset(self, pose, image, true_pose, rows, true_ids) -> SLAMOutput:
        report = self.slam.reset(pose, image)
        self._node_truth = GrowingRows((2,))  # each node's true position, for the map error
        self._node_truth.append(np.asarray(true_pose, float)[:2])
        self._view_version = None
        return SLAMOutput(report.pose, report.covariance)

    def step(self, motion, rows, true_ids, image, true_pose) -> SLAMOutput:
        report = self.slam.step(motion.odometry, motion.covariance, image)
        false = 0
        if report.new_node is not None:
            self._node_truth.append(np.asarray(true_pose, float)[:2])
        if report.revisit is not None:
            a, b = report.revisit
            truth = self._node_truth.view
            false = int(math.dist(truth[a], truth[b]) > self.FALSE_REVISIT_DISTANCE)
        return SLAMOutput(report.pose, report.covariance, n_false_associations=false)

    def map(self) -> MapView:
        # Called every step (info["map_error"]); the node poses change only when a node or a
        # revisit (and with it a re-solve) is added, so the view is cached on those counts.
        version = (self.slam.n_nodes, len(self.slam.revisits))
        if getattr(self, "_view_version", None) != version:
            self._view_version, self._view = version, self._build_view()
        return self._view

    def _build_view(self) -> MapView:
        nodes = self.slam.landmark_nodes
        if len(nodes) == 0:
            return MapView.empty()
        poses, revisits = self.slam.node_poses, self.slam.revisit_edges
        # Kept between steps and shared with every caller: read-only, so none can change it.
        return _read_only(MapView(
            poses[nodes, :2],
            np.broadcast_to(np.eye(2) * self._place_var, (len(nodes), 2, 2)),
            self._node_truth.view[nodes],
            np.stack([poses[revisits[:, 0], :2], poses[revisits[:, 1], :2]], axis=1),
            true_ids=nodes,  # each revisited place is its own landmark
        ))


def _read_only(view: MapView) -> MapView:
    for array in (view.positions, view.covariances, view.true_positions, view.links, view.true_ids):
        if array is not None:
            array.flags.writeable = False
    return view


def _resolved(configs):
    """The SLAM configuration that runs: ``make_configs`` resolves it; ``Configs`` built by hand
    are resolved here the same way."""
    if configs.slam.slam_config is not None:
        return configs.slam.slam_config
    from slam_gym.config import resolve_slam

    return resolve_slam(configs.slam, configs.sensor).slam_config


def make_adapter(configs, rng: np.random.Generator):
    """The adapter for ``configs.slam.slam`` (validated by ``SlamConfig``); ``rng`` seeds the SLAM."""
    mode = configs.slam.slam
    if mode is None:
        return OracleAdapter()
    if mode == "odometry":
        return OdometryAdapter()
    if mode == "ekf":
        return FeatureSLAMAdapter(configs, rng)
    return AppearanceSLAMAdapter(configs)
