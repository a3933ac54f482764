"""Appearance-based SLAM for the Scout (second paper): place nodes, a KLT place sensor, a pose graph.

Arrays and images in, estimates out; no Gymnasium, no pymunk.

* Every ``node_spacing`` metres of odometric travel (0.3 m, sec. VI) a node stores the ring image
  and the pose estimate. The odometry between consecutive nodes, compounded with its covariance in
  the previous node's frame, is the motion measurement ``y_i`` with covariance ``P_i`` of the
  motion cost (eq. 1, 7-12).
* The virtual place sensor (:mod:`slam_gym.place_recognition`, sec. V) compares the new node's
  image with the stored ones; a revisit of node ``j`` adds the sensor cost (eq. 2, 13-15): the
  position-only edge ``z = 0 = X_pj - X_pi`` with covariance ``N``, the locus of places the KLT
  test calls identical (``place_sigma`` metres, isotropic).
* At each revisit the chosen estimator re-solves the graph (``"batch"``: linearised ML by
  Gauss-Newton, eq. 6; ``"iekf"``; ``"spring"``), seeded with the current estimates. Up to
  ``incremental_from`` nodes that is the whole graph, as in the paper. Beyond, a revisit re-solves
  the last ``window`` nodes with the older ones held at their estimates (the exact optimum of that
  sub-problem: a revisit edge to a held node is the same linear constraint on the window's first,
  fixed node), and the whole graph is re-solved only when it has grown by ``full_solve_growth``
  since the last whole solve. The cost of a step then stays bounded as the episode grows (amortised
  over the whole solves), and after each whole solve the estimate is the full solve's.

The landmarks of this SLAM are the revisited places (sec. IV-A: "landmarks correspond to sensor
readings taken at various positions along the path"): ``landmark_nodes`` lists every node that is
an end of a revisit edge.

What grows with the episode (node poses, revisits, which nodes are landmarks) is kept in
``GrowingRows``, so that reading it whole (the map view after each node, the landmark list)
costs a view rather than a rebuild from lists.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from slam_gym import validation as check
from slam_gym.growing_rows import GrowingRows
from slam_gym.odometry import DeadReckoning, edge_information
from slam_gym.place_recognition import PlaceRecognizer, PlaceRecognizerConfig
from slam_gym.posegraph import PoseGraph, optimize
from slam_gym.slam.config import ESTIMATORS
from slam_gym.slam.inputs import checked_increment, checked_pose



@dataclass(frozen=True)
class AppearanceSLAMConfig:
    """Settings of the appearance SLAM.

    node_spacing: odometric travel (m) between nodes (the paper's 0.3 m).
    estimator: "batch", "iekf" or "spring".
    place_sigma: SD (m) of the place-locus covariance N of a revisit (eq. 15).
    exclude_recent_distance: travel (m) within which earlier nodes are not revisit candidates
        (the previous nodes always look alike).
    recognizer: the KLT place sensor's settings (a ``PlaceRecognizerConfig`` or a dict of its fields).
    incremental_from: nodes from which a revisit re-solves a window instead of the whole graph
        (None: always the whole graph).
    window: nodes a windowed re-solve moves (the most recent).
    full_solve_growth: the whole graph is re-solved once it holds this fraction more nodes than at
        the last whole solve.
    revisit_rel_tol: with the batch estimator, a revisit's re-solve stops once an accepted
        Gauss-Newton step lowers the cost by less than this fraction (None: ``optimize_batch``'s
        1e-10). Seeded with the last estimates, a whole solve after 30,000 steps of the corridor
        loop (2,359 nodes, map error 0.56 m) stops after 3 steps, where a 1e-10 stop takes 12
        that move no node by more than 4.4 mm.
    """

    node_spacing: float = 0.3
    estimator: str = ESTIMATORS[0]
    place_sigma: float = 0.15
    exclude_recent_distance: float = 1.5
    recognizer: PlaceRecognizerConfig = field(default_factory=PlaceRecognizerConfig)
    incremental_from: int | None = 400
    window: int = 200
    full_solve_growth: float = 0.25
    revisit_rel_tol: float | None = 1e-6

    def __post_init__(self) -> None:
        check.number("node_spacing", self.node_spacing, 0.0, 100.0, low_open=True)
        check.choice("estimator", self.estimator, ESTIMATORS)
        # its information 1 / place_sigma^2 must stay a finite number
        check.number("place_sigma", self.place_sigma, 1e-6, 100.0)
        check.number("exclude_recent_distance", self.exclude_recent_distance, 0.0, 1e4)
        object.__setattr__(self, "recognizer", check.component("recognizer", self.recognizer, PlaceRecognizerConfig))
        check.optional_integer("incremental_from", self.incremental_from, 2)
        check.integer("window", self.window, 2)
        check.number("full_solve_growth", self.full_solve_growth, 0.0, 10.0, low_open=True)
        if self.revisit_rel_tol is not None:
            check.number("revisit_rel_tol", self.revisit_rel_tol, 0.0, 1.0)

    @property
    def exclude_recent_nodes(self) -> int:
        """The most recent nodes that are not revisit candidates (``exclude_recent_distance``)."""
        return int(math.ceil(self.exclude_recent_distance / self.node_spacing))


@dataclass
class AppearanceReport:
    """One step's outcome: current pose estimate and covariance, and what the graph gained."""

    pose: np.ndarray
    covariance: np.ndarray
    new_node: int | None = None
    revisit: tuple[int, int] | None = None  # (earlier node, new node)


class AppearanceSLAM:
    def __init__(self, config: AppearanceSLAMConfig | None = None):
        if config is not None and not isinstance(config, AppearanceSLAMConfig):
            raise TypeError(f"config must be an AppearanceSLAMConfig (AppearanceSLAMConfig(**settings) for a dict) "
                            f"or None, got {type(config).__name__}")
        self.config = config if config is not None else AppearanceSLAMConfig()
        self.reset(np.zeros(3))

    def reset(self, pose0: np.ndarray, image: np.ndarray | None = None) -> AppearanceReport:
        """Start a new map at ``pose0`` [x, y, theta]; ``image`` (the ring image there) becomes
        node 0. A ``pose0`` that is not three finite numbers raises ``ValueError``."""
        pose0 = checked_pose("pose0", pose0)
        self.recognizer = PlaceRecognizer(self.config.recognizer)
        self._poses = GrowingRows((3,))
        self.node_covariances: list[np.ndarray] = []
        self.odometry_edges: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self.revisits: list[tuple[int, int]] = []  # (earlier node, new node), in the order found
        self._revisit_rows = GrowingRows((2,), np.intp)  # the same, as an array
        self._landmark = GrowingRows((), bool)  # whether each node is an end of a revisit edge
        self._revisit_new: list[int] = []  # the new node of each revisit (increasing), to find a window's
        self._full_at = 0  # nodes at the last whole solve
        self.solved_nodes = 0  # nodes the last solve moved (the cost of a step that solves)
        self._pose0 = np.asarray(pose0, dtype=float).copy()
        self._since = DeadReckoning(np.zeros(3))  # odometry since the last node, in its frame
        self._travel = 0.0
        report = AppearanceReport(self._pose0.copy(), np.zeros((3, 3)))
        if image is not None:
            report.new_node, _ = self._add_node(image)
        return report

    @property
    def n_nodes(self) -> int:
        return len(self._poses)

    @property
    def node_poses(self) -> np.ndarray:
        """(n, 3) the nodes' pose estimates: a read-only view of this moment's (read it afresh
        after a step, copy it to keep it)."""
        view = self._poses.view
        view.flags.writeable = False
        return view

    @property
    def revisit_edges(self) -> np.ndarray:
        """(K, 2) ``revisits`` as an array (a read-only view)."""
        view = self._revisit_rows.view
        view.flags.writeable = False
        return view

    @property
    def landmark_nodes(self) -> np.ndarray:
        """Nodes at either end of a revisit edge: the revisited places (increasing)."""
        return np.flatnonzero(self._landmark.view)

    def step(self, u: np.ndarray, q: np.ndarray, image: np.ndarray) -> AppearanceReport:
        """Fold in one odometry increment ``u`` (3,) [dx, dy, dtheta] (covariance ``q`` (3, 3));
        maybe add a node and revisit. A ``u`` or ``q`` of another shape, not finite, beyond 1e6,
        or a ``q`` not symmetric positive semi-definite raises ``ValueError`` before the map
        changes."""
        u, q = checked_increment(u, q, ("u", "q"))
        self._since.predict(u, q)
        self._travel += math.hypot(u[0], u[1])
        report = AppearanceReport(*self._current())
        if self._travel >= self.config.node_spacing:
            report.new_node, report.revisit = self._add_node(image)
            report.pose, report.covariance = self._current()
        return report

    def _current(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.n_nodes:
            base, base_cov = self._pose0, np.zeros((3, 3))
        else:
            base, base_cov = self.node_poses[-1], self.node_covariances[-1]
        current = DeadReckoning(base, base_cov)
        current.predict(self._since.pose, self._since.covariance)
        return current.pose, current.covariance

    def _add_node(self, image: np.ndarray) -> tuple[int, tuple[int, int] | None]:
        pose, cov = self._current()
        node = self.n_nodes
        if node > 0:
            # The motion measurement y_i with covariance P_i (eq. 1), in the residual's frame.
            info = edge_information(self._since.pose, self._since.covariance)
            self.odometry_edges.append((node - 1, node, self._since.pose.copy(), info))
        self._poses.append(pose)
        self._landmark.append(False)
        self.node_covariances.append(cov)
        self._since, self._travel = DeadReckoning(np.zeros(3)), 0.0
        match = self.recognizer.query(image, pose, cov, exclude_recent=self.config.exclude_recent_nodes)
        self.recognizer.add(image, pose, cov)
        if match is None:
            return node, None
        self.revisits.append((int(match.node), node))
        self._revisit_rows.append(self.revisits[-1])
        self._landmark.view[[int(match.node), node]] = True
        self._revisit_new.append(node)
        self._solve()
        return node, (int(match.node), node)

    def graph(self) -> PoseGraph:
        """The current pose graph: odometry SE(2) edges and position-only revisit edges."""
        poses = self.node_poses.copy()
        if self.odometry_edges:
            i, j, z, info = (np.array(v) for v in zip(*self.odometry_edges))
        else:
            i = j = np.zeros(0, np.int64)
            z, info = np.zeros((0, 3)), np.zeros((0, 3, 3))
        place_info = np.eye(2) / self.config.place_sigma**2
        pi = self.revisit_edges[:, 0].astype(np.int64)
        pj = self.revisit_edges[:, 1].astype(np.int64)
        return PoseGraph(
            poses,
            i.astype(np.int64),
            j.astype(np.int64),
            z,
            info,
            position_i=pi,
            position_j=pj,
            position_measurements=np.zeros((len(pi), 2)),
            position_information=np.repeat(place_info[None], len(pi), axis=0),
        )

    @property
    def _solve_options(self) -> dict:
        cfg = self.config
        return {"rel_tol": cfg.revisit_rel_tol} if cfg.estimator == "batch" and cfg.revisit_rel_tol is not None else {}

    def _solve(self) -> None:
        cfg, n = self.config, self.n_nodes
        if cfg.incremental_from is None or n < cfg.incremental_from or n >= self._full_at * (1 + cfg.full_solve_growth):
            self.solve_full()
        else:
            self._solve_window(max(0, n - cfg.window))

    def solve_full(self) -> None:
        """Re-solve the whole graph (what every revisit does below ``incremental_from`` nodes)."""
        result = optimize(self.graph(), method=self.config.estimator, **self._solve_options)
        self._poses.view[:] = result.poses
        self._full_at = self.solved_nodes = self.n_nodes

    def _solve_window(self, first: int) -> None:
        """Re-solve nodes ``first`` .. last with the older ones held (module docstring)."""
        n = self.n_nodes
        poses = self.node_poses[first:].copy()
        odometry = self.odometry_edges[len(self.odometry_edges) - (n - 1 - first):]
        i = np.array([e[0] - first for e in odometry], dtype=np.int64)
        j = np.array([e[1] - first for e in odometry], dtype=np.int64)
        z = np.array([e[2] for e in odometry]).reshape(-1, 3)
        info = np.array([e[3] for e in odometry]).reshape(-1, 3, 3)
        pi, pj, pz = [], [], []
        anchor = poses[0, :2]
        for a, b in self.revisits[bisect.bisect_left(self._revisit_new, first + 1):]:
            if a >= first:
                pi.append(a - first)
                pz.append(np.zeros(2))
            else:  # p_b - p_a = 0 with p_a held: p_b - p_first = p_a - p_first
                pi.append(0)
                pz.append(self.node_poses[a][:2] - anchor)
            pj.append(b - first)
        place_info = np.eye(2) / self.config.place_sigma**2
        graph = PoseGraph(poses, i, j, z, info, position_i=np.array(pi, dtype=np.int64),
                          position_j=np.array(pj, dtype=np.int64), position_measurements=np.array(pz).reshape(-1, 2),
                          position_information=np.repeat(place_info[None], len(pi), axis=0))
        result = optimize(graph, method=self.config.estimator, **self._solve_options)
        self._poses.view[first:] = result.poses
        self.solved_nodes = n - first

