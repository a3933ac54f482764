"""Feature CML orchestrator (Kahn & Mazor 2002, sections II-IV): EKF prediction and batch update,
data association (JCBB / NN / known ids, Neira & Tardos 2001), kidnap detection and guess-and-proof
relocation, and feature memory with freshness functions and a cap.

Arrays in, arrays out: the environment calls ``FeatureSLAM.step`` once per simulator step with the
odometry increment, its covariance and the scan of feature detections. Nothing here knows the world's
ground truth (``known_ids`` is the explicit, optional baseline and is ignored by the other modes).

Per step: predict (with the bumper's and the slip monitor's extra noise) -> if lost: relocation attempt
(no map change unless it succeeds) -> associate -> kidnap evidence (a suspicious scan gets a second
look with wider motion noise); a suspicious scan is held back (no update, no new features) and kept for relocation;
after ``kidnap_consecutive`` of them the robot is lost -> otherwise batch update -> bar filters and
freshness -> drop unconfirmed features (clutter) -> forget (only at the memory limit) -> initialise
new features from observations far from every mapped feature.

Choices the papers leave open, written down here:
- New features: an unpaired observation starts a feature only if it is beyond the
  ``new_feature_confidence`` gate of every mapped feature; closer unpaired observations are
  ambiguous and dropped. A feature seen once is *tentative* (``StepReport.feature_confirmed`` False)
  and is removed (not "forgotten") if it misses ``tentative_max_misses`` scans that should have seen
  it or is not seen again within ``tentative_max_age`` steps: that is how clutter leaves the map.
- Memory: see ``memory.py`` (features without a freshness function are permanent; the limit is
  never exceeded, new features are refused when nothing is eligible to forget).
- Relocation with ``association="nn"`` still proves hypotheses with JCBB; with "known" it fits the pose
  to the identified features (the paper's remark that ids make relocation trivial).
- A loss of track is not always a kidnap: at a doorway into a room the map does not hold (never
  mapped, or forgotten), the expected features drop out of view and nothing new pairs. Relocation
  therefore also proves the filter's own dead-reckoned pose, and a proof that lands where the filter
  believed it was ends the loss without a relocation (``StepReport.relocalized`` stays False: nothing
  moved); the filter keeps its pose and correlations.
- Forgotten features are archived for relocation only (``relocation_archive``): a proof resting
  mostly on them is refused, so that a forgotten look-alike place cannot be mistaken for a
  remembered one (``_relocation_index``).
- Wheel slip: neither paper models it, and the simulated Scout slips against walls. A step with the
  bumper pressed (``step(bumped=True)``) gets the noise of a travel that may not have happened
  (``slip.bumped_covariance``); beyond that, the motion noise grows with the share of the encoders'
  travel the scans say did not happen (``slip.SlipMonitor``).
- Encoder outliers: a scan that would count as kidnap evidence is associated once more with this
  step's process noise widened to ``recovery_sigma`` SD (``_second_look``). A turn reading 4 SD off
  (for Gaussian noise, one step in 16,000) fails every individual gate; without the second look
  the filter would declare itself lost and hold every scan back for tens of steps, until a proof
  found it where it already was. A real kidnap moves the robot far beyond such a widened gate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..validation import choice, flag, integer, number, optional_integer
from .association import (chi2_threshold, drop_ambiguous, is_one_to_one, jcbb, jcbb_few_nulls,
                          joint_gates, known_association, nearest_neighbour, unary_test)
from .bars import BarMap
from .ekf import FeatureEKF
from .geometry import observe_points, wrap_angle, wrap_half
from .memory import FeatureMemory
from .slip import SlipMonitor, bumped_covariance
from .relocation import (KidnapDetector, MapIndex, RelocationParams, SensorModel, relocate,
                         relocate_known)

ASSOCIATIONS = ("jcbb", "nn", "known")


def _std_triple(name, value, low_open=False):
    if not isinstance(value, (tuple, list)) or len(value) != 3:
        raise ValueError(f"{name}={value!r} must be a tuple of 3 standard deviations (x, y, theta)")
    return tuple(number(f"{name}[{i}]", v, 0.0, low_open=low_open) for i, v in enumerate(value))


@dataclass(frozen=True)
class FeatureSLAMConfig:
    """Configuration of the feature CML filter. Every field is validated at construction."""

    association: str = "jcbb"  # "jcbb", "nn" or "known"
    chi2_confidence: float = 0.99  # unary and individual-compatibility gates
    joint_confidence: float = 0.95  # joint-compatibility gate (JCBB, relocation proof)
    # An unpaired observation starts a new feature only if it is this far (chi-square confidence of
    # the individual test) from every mapped feature; in between it is ambiguous and dropped, which
    # is what keeps the tail of the individual gate from duplicating features.
    new_feature_confidence: float = 0.99999
    # Sensor model the filter assumes (the simulator's feature sensor).
    sigma_bar_angle: float = 0.05  # rad
    sigma_bar_length: float = 0.02  # m
    bar_min_length: float = 0.05  # m: below this the bar angle is treated as uninformative (corners)
    max_range: float = 5.0  # m
    fov: float = 2.0 * math.pi  # rad, centred on the heading
    initial_pose_std: tuple = (0.0, 0.0, 0.0)
    joseph: bool = False  # Joseph-form covariance update (slower, tolerant of suboptimal gains)
    jcbb_max_nodes: int = 5_000  # bounds the worst case (~tens of ms); the result is then the best found
    # A pairing that another mapped feature explains within this joint chi-square distance is left
    # out (``association.drop_ambiguous``); None keeps every JCBB pairing.
    ambiguity_margin: float | None = 4.0
    # Clutter: a feature seen once is dropped after this many scans that should have seen it again.
    tentative_max_misses: int = 3
    tentative_max_age: int = 30  # steps: a once-seen feature not seen again by then is dropped
    # Memory (section IV).
    memory_limit: int | None = None
    freshness_probability: float = 1.0
    freshness_tau: float = 200.0  # steps
    freshness_reinforcement: float = 0.5
    freshness_threshold: float = 0.2
    freshness_visit_gap: int = 20  # scans unseen before a re-observation counts as a new visit
    # Kidnap detection and relocation (section III-C).
    relocation: bool = True
    kidnap_min_observations: int = 3
    kidnap_min_expected: int = 3
    # A scan pairing more than this share of the features it expects is localised, however improbable
    # its misses: at a doorway the corridor's features drop out of view (3 of 6 re-found at one on a
    # limit-40 tour, which at 0.5 read as a kidnap).
    kidnap_max_hit_ratio: float = 0.45
    kidnap_consecutive: int = 3
    kidnap_recent_scans: int = 5
    kidnap_alpha: float = 0.01  # binomial tail probability of so few re-detections that counts as suspicious
    relocation_sample_size: int = 6
    relocation_max_pairs: int = 10
    relocation_max_hypotheses: int = 3000
    relocation_min_support: int = 5
    relocation_min_inlier_fraction: float = 0.6
    relocation_ambiguity_margin: int = 3  # ``RelocationParams.ambiguity_margin``
    relocation_pose_std: tuple = (0.3, 0.3, 0.15)
    # Relocation proves hypotheses on the last few held-back scans merged by odometry (1 = the current
    # scan only, as in the paper): a small robot's scan holds few features, and more of them make a
    # coincidental match in a large map far less likely.
    relocation_scans: int = 5
    relocation_merge_radius: float = 0.15  # m: points of different scans closer than this are one feature
    # Forgotten features kept (positions, marginal covariances, bars; not in the filter's state) for
    # relocation only: without them a place whose features were forgotten can only be matched to a
    # look-alike place still in the map; with them that match is refused. None or 0: the live map alone.
    # (While lost, relocation indexes the distances of every live and archived feature pair once per
    # loss of track: with 140 live and 500 archived features that is ~25 ms and ~35 MB at its peak.)
    relocation_archive: int | None = 500
    # m: SD added to each archived feature's position in relocation. Forgotten estimates stop being
    # corrected while the live map still is; without the slack a half-forgotten true place proved
    # fewer pairings than a live look-alike and lost to it (limit 80: 1 wrong in 120 kidnaps, 0 with 0.1).
    relocation_archive_std: float = 0.1
    # Wheel slip (see ``SlipMonitor``): running share of the odometric travel that the updates have
    # been taking back; the motion noise grows with it. None: trust the encoders as they are.
    slip_gain: float | None = 3.0  # along-track noise SD = slip_gain * excess share * travel
    slip_smoothing: float = 0.3  # weight of the newest step in the running sums
    slip_min_travel: float = 0.002  # m: shorter steps say too little about slip to be counted
    slip_dead_zone: float = 0.2  # share (beyond two standard errors) below which the encoders are trusted
    # A step with the bumper pressed (``step(bumped=True)``; ``slip.bumped_covariance``): SD of its
    # travel as a share of it, and the lever (m, the footprint's radius) of a turn against a wall.
    # None: a bumped step's encoders are trusted as any other's.
    bump_slip: float | None = 1.0
    bump_lever: float = 0.06
    # A scan that would be suspicious is associated once more with this step's process noise scaled
    # to this many standard deviations; if that pairing is not suspicious the scan is used with the
    # widened pose covariance. An encoder reading several SD off turns the estimate enough to fail
    # every individual gate, which would otherwise read as a kidnap. None: no second look.
    recovery_sigma: float | None = 4.0

    def __post_init__(self):
        choice("association", self.association, ASSOCIATIONS)
        number("chi2_confidence", self.chi2_confidence, 0.0, 1.0, low_open=True, high_open=True)
        number("joint_confidence", self.joint_confidence, 0.0, 1.0, low_open=True, high_open=True)
        number("new_feature_confidence", self.new_feature_confidence, 0.0, 1.0, low_open=True, high_open=True)
        number("sigma_bar_angle", self.sigma_bar_angle, 0.0, low_open=True)
        number("sigma_bar_length", self.sigma_bar_length, 0.0, low_open=True)
        number("bar_min_length", self.bar_min_length, 0.0)
        number("max_range", self.max_range, 0.0, low_open=True)
        number("fov", self.fov, 0.0, 2.0 * math.pi, low_open=True)
        object.__setattr__(self, "initial_pose_std", _std_triple("initial_pose_std", self.initial_pose_std))
        flag("joseph", self.joseph)
        integer("jcbb_max_nodes", self.jcbb_max_nodes, 1)
        if self.ambiguity_margin is not None:
            number("ambiguity_margin", self.ambiguity_margin, 0.0, low_open=True)
        integer("tentative_max_misses", self.tentative_max_misses, 1)
        integer("tentative_max_age", self.tentative_max_age, 1)
        optional_integer("memory_limit", self.memory_limit, 1)
        number("freshness_probability", self.freshness_probability, 0.0, 1.0)
        number("freshness_tau", self.freshness_tau, 0.0, low_open=True)
        number("freshness_reinforcement", self.freshness_reinforcement, 0.0)
        number("freshness_threshold", self.freshness_threshold, 0.0, 1.0)
        integer("freshness_visit_gap", self.freshness_visit_gap, 1)
        flag("relocation", self.relocation)
        integer("kidnap_min_observations", self.kidnap_min_observations, 1)
        integer("kidnap_min_expected", self.kidnap_min_expected, 1)
        number("kidnap_max_hit_ratio", self.kidnap_max_hit_ratio, 0.0, 1.0)
        integer("kidnap_consecutive", self.kidnap_consecutive, 1)
        integer("kidnap_recent_scans", self.kidnap_recent_scans, 1)
        number("kidnap_alpha", self.kidnap_alpha, 0.0, 1.0, low_open=True, high_open=True)
        integer("relocation_sample_size", self.relocation_sample_size, 2)
        integer("relocation_max_pairs", self.relocation_max_pairs, 1)
        integer("relocation_max_hypotheses", self.relocation_max_hypotheses, 1)
        integer("relocation_min_support", self.relocation_min_support, 2)
        number("relocation_min_inlier_fraction", self.relocation_min_inlier_fraction, 0.0, 1.0)
        integer("relocation_ambiguity_margin", self.relocation_ambiguity_margin, 1)
        integer("relocation_scans", self.relocation_scans, 1)
        number("relocation_merge_radius", self.relocation_merge_radius, 0.0)
        if self.relocation_archive is not None:
            integer("relocation_archive", self.relocation_archive, 0)
        number("relocation_archive_std", self.relocation_archive_std, 0.0)
        if self.slip_gain is not None:
            number("slip_gain", self.slip_gain, 0.0, low_open=True)
        number("slip_smoothing", self.slip_smoothing, 0.0, 1.0, low_open=True)
        number("slip_min_travel", self.slip_min_travel, 0.0, low_open=True)
        number("slip_dead_zone", self.slip_dead_zone, 0.0, 1.0, high_open=True)
        if self.bump_slip is not None:
            number("bump_slip", self.bump_slip, 0.0, low_open=True)
        number("bump_lever", self.bump_lever, 0.0)
        if self.recovery_sigma is not None:
            number("recovery_sigma", self.recovery_sigma, 1.0, low_open=True)
        object.__setattr__(self, "relocation_pose_std",
                           _std_triple("relocation_pose_std", self.relocation_pose_std, low_open=True))


@dataclass  # not frozen: one is built every step, and a frozen dataclass's __init__ is slow
class StepReport:
    """What one ``FeatureSLAM.step`` (or ``reset``) produced. Map arrays describe the map *after* the step.

    - ``associations`` (m,): for each observation of this scan, the index (into this report's map
      arrays) of the existing feature it was paired with, or -1 (spurious, ambiguous, new, or lost).
    - ``new_feature`` (m,): True where the observation initialised a new feature.
    - ``observation_handles`` (m,): handle of the feature the observation was paired with or created, -1 otherwise.
    - ``feature_handles`` (n,): stable integer handle of each mapped feature (never reused), so a
      caller can follow features across steps and compare them with its ground truth.
    """

    pose: np.ndarray
    pose_cov: np.ndarray
    feature_means: np.ndarray
    feature_covs: np.ndarray
    feature_bars: np.ndarray  # (n, 2): world bar angle (mod pi), length
    feature_handles: np.ndarray
    feature_confirmed: np.ndarray  # (n,) seen at least twice; a once-seen feature may be clutter
    associations: np.ndarray
    new_feature: np.ndarray
    observation_handles: np.ndarray
    relocalized: bool = False
    lost: bool = False
    kidnap_suspected: bool = False
    n_forgotten: int = 0
    forgotten_handles: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    n_rejected: int = 0  # unconfirmed (clutter) features removed this step; not "forgotten"
    nis: float = 0.0  # normalised innovation squared of this step's batch update
    n_paired: int = 0

    @property
    def n_features(self) -> int:
        return len(self.feature_handles)


class FeatureSLAM:
    """Feature-based EKF CML with JCBB association, relocation and memory decay.

    ``rng`` (np.random.Generator) drives the freshness draws and the relocation sampling, so a run is
    reproducible from its seed.
    """

    def __init__(self, config: FeatureSLAMConfig | None = None, rng: np.random.Generator | None = None):
        self.config = config if config is not None else FeatureSLAMConfig()
        self.rng = rng if rng is not None else np.random.default_rng()
        c = self.config
        self.sensor = SensorModel(c.sigma_bar_angle, c.sigma_bar_length, c.bar_min_length, c.max_range)
        self.reloc_params = RelocationParams(
            sample_size=c.relocation_sample_size, max_pairs=c.relocation_max_pairs,
            max_hypotheses=c.relocation_max_hypotheses, min_support=c.relocation_min_support,
            min_inlier_fraction=c.relocation_min_inlier_fraction, ambiguity_margin=c.relocation_ambiguity_margin,
            pose_std=c.relocation_pose_std, confidence=c.joint_confidence)
        self._false_alarm_gate = float(chi2_threshold(0.999, 3))
        self.reset(np.zeros(3))

    # ------------------------------------------------------------------ lifecycle
    def reset(self, pose0, rng: np.random.Generator | None = None) -> StepReport:
        if rng is not None:
            self.rng = rng
        c = self.config
        self.ekf = FeatureEKF(pose0, np.diag(np.square(c.initial_pose_std)), joseph=c.joseph)
        self.bars = BarMap()
        self.memory = FeatureMemory(c.memory_limit, c.freshness_probability, c.freshness_tau,
                                    c.freshness_reinforcement, c.freshness_threshold, c.freshness_visit_gap)
        self.detector = KidnapDetector(c.kidnap_min_observations, c.kidnap_min_expected, c.kidnap_max_hit_ratio,
                                       c.kidnap_consecutive, c.kidnap_alpha)
        self.handles = np.zeros(0, dtype=np.int64)
        self.true_ids = np.zeros(0, dtype=np.int64)  # only filled with association="known"
        self.misses = np.zeros(0, dtype=np.int64)
        self.next_handle = 0
        self.t = 0
        self.lost = False
        self._index: MapIndex | None = None
        self._scans: list = []  # scans held back while suspicious or lost, for multi-scan relocation
        # Archive of forgotten features: means (g, 2), covs (g, 2, 2), bars (g, 4) angle, var, length, var.
        self._archive = (np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 4)))
        self.slip = None if c.slip_gain is None else SlipMonitor(c.slip_gain, c.slip_smoothing, c.slip_min_travel,
                                                                   c.slip_dead_zone)
        self._motion = None  # (pose before, pose after) this step's prediction, for the slip monitor
        return self._report(np.zeros(0, np.intp), np.zeros(0, bool))

    @property
    def n_features(self) -> int:
        return self.ekf.n_features

    # ------------------------------------------------------------------ step
    def step(self, u, Q, z, attrs, R, known_ids=None, bumped: bool = False) -> StepReport:
        c = self.config
        self.t += 1
        if bumped and c.bump_slip is not None:
            Q = bumped_covariance(np.asarray(u, float).reshape(3), Q, c.bump_slip, c.bump_lever)
        if self.slip is not None:
            prior = self.ekf.x[:3].copy()
            noise = self.ekf.predict(u, self.slip.inflate(np.asarray(u, float).reshape(3), Q))
            self._motion = (prior, self.ekf.x[:3].copy())
        else:
            noise = self.ekf.predict(u, Q)
        z = np.asarray(z, float).reshape(-1, 2)
        attrs = np.asarray(attrs, float).reshape(-1, 2)
        R = np.asarray(R, float).reshape(2, 2)
        m = len(z)
        if known_ids is not None:
            known_ids = np.asarray(known_ids, dtype=np.int64).reshape(-1)
        elif c.association == "known":
            raise ValueError("association='known' needs known_ids (the simulator's feature ids, -1 for clutter)")
        if self.lost:
            return self._try_relocate(z, attrs, R, known_ids)
        if m == 0 or self.n_features == 0:
            may_be_new = (known_ids >= 0) if c.association == "known" else np.ones(m, bool)
            return self._finish(z, attrs, R, np.full(m, -1, dtype=np.intp), may_be_new, known_ids)

        assoc, may_be_new, pred, prepared = self._associate(z, attrs, R, known_ids)
        suspicious = False
        if c.relocation:
            n_exp, n_hit = self._hits(assoc, pred)
            suspicious = self.detector.suspicious(m, n_exp, n_hit, int((assoc >= 0).sum()))
            if suspicious and c.recovery_sigma is not None:
                second = self._second_look(z, attrs, R, known_ids, noise)
                if second is not None:
                    (assoc, may_be_new, pred, prepared), n_exp, n_hit = second
                    suspicious = False
            if not suspicious:
                self.detector.learn(n_exp, n_hit)
            if self.detector.update(suspicious):
                self.lost = True
                self._index = None
                return self._try_relocate(z, attrs, R, known_ids)
        if suspicious:
            # Hold: a scan that may come from a kidnap must not touch the map.
            self._buffer_scan(z, attrs)
            return self._report(np.full(m, -1, dtype=np.intp), np.zeros(m, bool), kidnap_suspected=True)
        self._scans = []
        return self._finish(z, attrs, R, assoc, may_be_new, known_ids, pred, prepared)

    def _hits(self, assoc, pred) -> tuple[int, int]:
        """(features expected in view, how many of them ``assoc`` re-found), the kidnap evidence."""
        expected = self._expected(pred[0])
        hit = np.zeros(self.n_features, bool)
        hit[assoc[assoc >= 0]] = True
        return int(expected.sum()), int((expected & hit).sum())

    def _second_look(self, z, attrs, R, known_ids, noise):
        """Associate a suspicious scan again with this step's process noise ``noise`` (3x3) widened to
        ``recovery_sigma`` standard deviations (added to the pose covariance, as a larger prediction
        noise would be). Returns (association, n_expected, n_hit) and keeps the widened covariance
        if that scan is not suspicious; else restores the covariance and returns None."""
        ekf = self.ekf
        kept = ekf.P[:3, :3].copy()
        # Symmetrised here, off the per-step path: G Q G^T is symmetric only to rounding.
        ekf.P[:3, :3] += (self.config.recovery_sigma ** 2 - 1.0) * 0.5 * (noise + noise.T)
        out = self._associate(z, attrs, R, known_ids)
        n_exp, n_hit = self._hits(out[0], out[2])
        if self.detector.suspicious(len(z), n_exp, n_hit, int((out[0] >= 0).sum())):
            ekf.P[:3, :3] = kept
            return None
        return out, n_exp, n_hit

    # ------------------------------------------------------------------ association
    def _associate(self, z, attrs, R, known_ids):
        """Returns (assoc (m,) map index or -1, may_be_new (m,) bool: far from every mapped feature,
        predicted (zhat, Hr, Hf) of every mapped feature at the current state, and the EKF's
        ``PreparedUpdate`` of ``assoc`` when the joint test already factorised it, else None).

        Individual compatibility is computed for all observation x feature pairs in one vectorised
        pass (closed-form 2x2 inverses); JCBB then only sees the observations and features that are
        individually compatible with something (Neira & Tardos 2001).
        """
        c = self.config
        ekf = self.ekf
        n = ekf.n_features
        m = len(z)
        pred = observe_points(ekf.x[:3], ekf.x[3:].reshape(-1, 2))
        zhat, Hr, Hf = pred
        s00, s01, s11 = self._marginal_pred_covs(Hf)
        b00, b01, b11 = s00 + R[0, 0], s01 + 0.5 * (R[0, 1] + R[1, 0]), s11 + R[1, 1]
        det = b00 * b11 - b01 * b01
        nu0 = z[:, 0:1] - zhat[:, 0]
        nu1 = wrap_angle(z[:, 1:2] - zhat[:, 1])
        d2 = (b11 * nu0 * nu0 - 2.0 * b01 * nu0 * nu1 + b00 * nu1 * nu1) / det
        ic_ok = d2 <= chi2_threshold(c.chi2_confidence, 2)
        un = unary_test(attrs, self.bars.angle - ekf.x[2], self.bars.angle_var, self.bars.length,
                        self.bars.length_var, c.sigma_bar_angle, c.sigma_bar_length, c.bar_min_length,
                        c.chi2_confidence, angle_var_extra=ekf.P[2, 2])
        compatible = ic_ok & un
        if c.association == "known":
            ka = known_association(known_ids, self.true_ids)
            ok = ka >= 0
            # Even true ids are gated: after a kidnap they would drive the filter with huge innovations.
            ok[ok] = ic_ok[np.flatnonzero(ok), ka[ok]]
            assoc = np.where(ok, ka, -1)
            may_be_new = (known_ids >= 0) & (ka < 0)
            return assoc, may_be_new, pred, None
        may_be_new = (d2 > chi2_threshold(c.new_feature_confidence, 2)).all(axis=1)
        assoc = np.full(m, -1, dtype=np.intp)
        cand = np.flatnonzero(compatible.any(axis=0))
        if len(cand) == 0:
            return assoc, may_be_new, pred, None
        rows = np.flatnonzero(compatible.any(axis=1))
        sub = compatible[rows][:, cand]
        if c.association == "nn":
            a = nearest_neighbour(d2[rows][:, cand], sub)
        else:
            if is_one_to_one(sub):
                # One-to-one: JCBB's answer is the full hypothesis if all its prefixes pass the joint
                # test (``jcbb``), and the update's own factorisation of its innovation covariance
                # gives the prefix distances: test it with that, and keep the factorisation.
                feats = cand[sub.argmax(axis=1)]
                try:
                    prepared = ekf.prepare_update(feats, z[rows], R, (zhat[feats], Hr[feats], Hf[feats]))
                except np.linalg.LinAlgError:
                    prepared = None
                if prepared is not None and (prepared.prefix_d2 <= joint_gates(c.joint_confidence, len(rows))).all():
                    assoc[rows] = feats
                    return assoc, may_be_new, pred, prepared
            S_pred = ekf.predicted_covariance(cand, Hr[cand], Hf[cand])
            # Fewest candidates first: the tree narrows early, so the bound prunes more.
            n_allowed = sub.sum(axis=1)
            order = np.argsort(n_allowed, kind="stable")
            ro = rows[order]
            zo, so, ic = z[ro], sub[order], d2[ro][:, cand]
            # Most scans are settled by scoring a few whole hypotheses; the tree search gets the rest.
            few = jcbb_few_nulls(zo, zhat[cand], S_pred, R, so, c.joint_confidence, ic)
            if few is None:
                chosen, scores = jcbb(zo, zhat[cand], S_pred, R, so, c.joint_confidence, c.jcbb_max_nodes, ic).assoc, None
            else:
                chosen, scores = few[0].assoc, few[1]
            if c.ambiguity_margin is not None and n_allowed.max() > 1:
                chosen = drop_ambiguous(zo, zhat[cand], S_pred, R, so, chosen, c.ambiguity_margin, scores)
            a = np.full(len(rows), -1, dtype=np.intp)
            a[order] = chosen
        paired = a >= 0
        assoc[rows[paired]] = cand[a[paired]]
        return assoc, may_be_new, pred, None

    def _marginal_pred_covs(self, Hf):
        """Marginal H P H^T of each feature's predicted observation, O(n), as its three distinct
        entries (s00, s01, s11), each (n,).

        The prediction depends on the pose only through d = f - p (with Jacobian Hf) and the heading
        (bearing row -1), so H P H^T = Hf Sd Hf^T - Hf c e2^T - e2 c^T Hf^T + P_tt e2 e2^T with
        Sd = cov(d) and c = cov(d, theta): a few batched 2x2 products instead of 5x5 ones.
        """
        P = self.ekf.P
        n = self.ekf.n_features
        Pff = self.ekf.feature_covs()
        Pfp = P[3:, :2].reshape(n, 2, 2)  # cov(f_j, p_xy)
        Sd = Pff - Pfp - Pfp.transpose(0, 2, 1) + P[:2, :2]
        c = P[3:, 2].reshape(n, 2) - P[:2, 2]
        S = Hf @ Sd @ Hf.transpose(0, 2, 1)
        hc = (Hf @ c[:, :, None])[:, :, 0]
        return S[:, 0, 0], S[:, 0, 1] - hc[:, 0], S[:, 1, 1] - 2.0 * hc[:, 1] + P[2, 2]

    def _in_view(self, zhat=None):
        """Features the map says the sensor should see now (inside range and field of view).
        ``zhat``: predicted observations at the current state, if already computed."""
        n = self.ekf.n_features
        if n == 0:
            return np.zeros(0, bool)
        cfg = self.config
        f = self.ekf.x[3:].reshape(-1, 2)
        if zhat is not None:
            rng, brg = zhat[:, 0], zhat[:, 1]
        else:
            x, y, th = self.ekf.x[:3]
            dx, dy = f[:, 0] - x, f[:, 1] - y
            rng = np.sqrt(np.maximum(dx * dx + dy * dy, 1e-12))
            brg = None
        ok = rng <= 0.9 * cfg.max_range
        if cfg.fov < 2.0 * math.pi:
            if brg is None:
                brg = wrap_angle(np.arctan2(dy, dx) - th)
            ok &= np.abs(brg) <= 0.45 * cfg.fov
        return ok

    def _expected(self, zhat=None) -> np.ndarray:
        """Confirmed features seen in the last few scans that the map says are in view now."""
        recent = (self.t - self.memory.last_seen) <= self.config.kidnap_recent_scans
        return recent & self._in_view(zhat) & (self.memory.n_seen >= 2)

    # ------------------------------------------------------------------ relocation
    def _buffer_scan(self, z, attrs) -> None:
        """Keep a scan that was not used for mapping (suspicious or lost) for multi-scan relocation.

        Points are stored in the dead-reckoned frame (the filter keeps predicting from odometry while
        lost), which is wrong in absolute terms but right relative to the other buffered scans.
        """
        if len(z) == 0:
            return
        x, y, th = self.ekf.x[:3]
        a = th + z[:, 1]
        pts = np.stack([x + z[:, 0] * np.cos(a), y + z[:, 0] * np.sin(a)], axis=1)
        self._scans.append((pts, wrap_half(attrs[:, 0] + th), attrs[:, 1].copy()))
        del self._scans[:-self.config.relocation_scans]

    def _accumulated_scan(self):
        """The buffered scans, newest first, merged (one point per feature) and expressed as
        [range, bearing] + bar attributes in the current robot frame."""
        pts = np.vstack([s[0] for s in reversed(self._scans)])
        ang = np.concatenate([s[1] for s in reversed(self._scans)])
        length = np.concatenate([s[2] for s in reversed(self._scans)])
        keep = []
        for i in range(len(pts)):
            if all(np.hypot(*(pts[i] - pts[j])) > self.config.relocation_merge_radius for j in keep):
                keep.append(i)
        keep = np.asarray(keep, dtype=np.intp)
        x, y, th = self.ekf.x[:3]
        d = pts[keep] - [x, y]
        z = np.stack([np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - th)], axis=1)
        attrs = np.stack([wrap_half(ang[keep] - th), length[keep]], axis=1)
        return z, attrs

    def _try_relocate(self, z, attrs, R, known_ids) -> StepReport:
        m = len(z)
        none = np.full(m, -1, dtype=np.intp)
        if not self.config.relocation or self.n_features < 2 or m == 0:
            return self._report(none, np.zeros(m, bool), lost=True)
        if self._index is None:
            self._index = self._relocation_index()
        if self.config.association == "known":
            res = relocate_known(z, known_association(known_ids, self.true_ids), self._index, self.reloc_params)
        else:
            self._buffer_scan(z, attrs)
            z_acc, a_acc = self._accumulated_scan()
            res = relocate(z_acc, a_acc, R, self._index, self.sensor, self.reloc_params, self.rng,
                           prior=self.ekf.x[:3].copy())
        if not res.success or self._mostly_archived(res.assoc):
            return self._report(none, np.zeros(m, bool), lost=True)
        # A proof that lands where the filter already believed it was (within both uncertainties)
        # ends a loss of track that needed no relocation: a false alarm (a map thinned by
        # forgetting), or a walk through a room the map does not hold, found again by dead
        # reckoning. Keep the filter, with its pose-map correlations, and report no relocation:
        # nothing moved. The proof's own uncertainty is that of its least-squares fit (``proof_pose_std``), not
        # the loose covariance the filter restarts with: against that one, a short kidnap (half a
        # metre, a quarter radian) passed for a false alarm and the filter kept the wrong pose.
        prior, prior_cov = self.ekf.x[:3].copy(), self.ekf.P[:3, :3]
        d = res.pose - prior
        d[2] = wrap_angle(d[2])
        proof_cov = np.diag(np.square(self.reloc_params.proof_pose_std))
        moved = float(d @ np.linalg.solve(prior_cov + proof_cov, d)) > self._false_alarm_gate
        if moved:
            self.ekf.reset_pose(res.pose, res.pose_cov)
            if self.slip is not None:
                self.slip.reset()
        self.lost = False
        self._index = None
        self._scans = []
        self.detector.reset()
        # The proof may have used earlier scans; the update uses this scan only, associated afresh
        # at the relocated pose (so no observation is used twice).
        assoc, _, pred, prepared = self._associate(z, attrs, R, known_ids)
        if not moved and int((assoc >= 0).sum()) < self.config.kidnap_min_observations:
            # Dead reckoning after a long loss can sit several SD from the proof and still pass the
            # gate: if the scan cannot be paired from there, start from the proof (still no relocation).
            self.ekf.reset_pose(res.pose, res.pose_cov)
            if self.slip is not None:
                self.slip.reset()
            assoc, _, pred, prepared = self._associate(z, attrs, R, known_ids)
        paired = assoc >= 0
        idx = assoc[paired]
        nis = self.ekf.update(idx, z[paired], R, (pred[0][idx], pred[1][idx], pred[2][idx]), prepared)
        self._after_update(assoc, z, attrs)
        return self._report(assoc, np.zeros(m, bool), relocalized=moved, nis=nis)

    def _archive_features(self, idx) -> None:
        """Keep the last estimates of features about to be forgotten (newest ``relocation_archive``)."""
        keep = self.config.relocation_archive
        if not keep:
            return
        idx = np.asarray(idx, dtype=np.intp)
        b = self.bars
        bars = np.stack([b.angle[idx], b.angle_var[idx], b.length[idx], b.length_var[idx]], axis=1)
        means, covs, old_bars = self._archive
        self._archive = (np.concatenate([means, self.ekf.feature_means[idx]])[-keep:],
                         np.concatenate([covs, self.ekf.feature_covs(idx)])[-keep:],
                         np.concatenate([old_bars, bars])[-keep:])

    def _mostly_archived(self, assoc) -> bool:
        """Whether a relocation proof rests more on archived (forgotten) features than on live ones.
        Such a place is refused and the search goes on: the archive only stops a look-alike from
        winning. (Accepting them was tried: on a thin map, limit 40, stale archived estimates gave a
        kidnap-free tour a relocation 12 m off.)"""
        assoc = np.asarray(assoc)
        paired = assoc[assoc >= 0]
        return bool(len(paired)) and int((paired >= self.ekf.n_features).sum()) * 2 > len(paired)

    def _relocation_index(self) -> MapIndex:
        """The map relocation searches: the filter's features with their joint covariance, then the
        archived forgotten features not within ``relocation_merge_radius`` of a live one, each with
        its own marginal covariance and no correlation (they left the state).

        Relocation is then judged against every place the robot has mapped: a look-alike place that
        was forgotten makes the proof ambiguous, or wins it and is refused (``_mostly_archived``),
        instead of letting the one still in memory win. Either way the search goes on, on later
        scans, until the robot sees a place that is still in its map."""
        ekf, b = self.ekf, self.bars
        means, covs, bars = self._archive
        if self.config.association != "known" and len(means) and ekf.n_features:
            d, _ = cKDTree(ekf.feature_means).query(means, k=1)
            far = d > self.config.relocation_merge_radius
            means, covs, bars = means[far], covs[far], bars[far]
        elif self.config.association == "known":  # relocation fits the identified live features only
            means, covs, bars = means[:0], covs[:0], bars[:0]
        return MapIndex(np.concatenate([ekf.feature_means, means]), ekf.P[3:, 3:].copy(),
                        np.concatenate([b.angle, bars[:, 0]]), np.concatenate([b.angle_var, bars[:, 1]]),
                        np.concatenate([b.length, bars[:, 2]]), np.concatenate([b.length_var, bars[:, 3]]),
                        extra_covs=covs + self.config.relocation_archive_std**2 * np.eye(2))

    # ------------------------------------------------------------------ map maintenance
    def _after_update(self, assoc, z, attrs):
        paired = np.flatnonzero(assoc >= 0)
        if len(paired) == 0:
            return
        idx = assoc[paired]
        c = self.config
        self.bars.update(idx, wrap_half(attrs[paired, 0] + self.ekf.x[2]), c.sigma_bar_angle**2 + self.ekf.P[2, 2],
                         attrs[paired, 1], c.sigma_bar_length**2)
        self.memory.observed(idx, self.t)
        self.misses[idx] = 0

    def _remove(self, idx):
        idx = np.asarray(idx, dtype=np.intp)
        self.ekf.remove_features(idx)
        self.bars.remove(idx)
        self.memory.remove(idx)
        keep = np.ones(len(self.handles), bool)
        keep[idx] = False
        removed = self.handles[~keep]
        self.handles = self.handles[keep]
        self.true_ids = self.true_ids[keep]
        self.misses = self.misses[keep]
        remap = np.cumsum(keep) - 1
        remap[~keep] = -1
        return removed, remap

    def _finish(self, z, attrs, R, assoc, may_be_new, known_ids, pred=None, prepared=None) -> StepReport:
        """``pred``: (zhat, Hr, Hf) of every mapped feature at the current state, from ``_associate``;
        ``prepared``: its factorised update of ``assoc``, if it made one."""
        c = self.config
        m = len(z)
        paired = assoc >= 0
        idx = assoc[paired]
        if prepared is None and len(idx):
            prepared = self.ekf.prepare_update(idx, z[paired], R,
                                               None if pred is None else (pred[0][idx], pred[1][idx], pred[2][idx]))
        nis = self.ekf.update(idx, z[paired], R, prepared=prepared)
        self._after_update(assoc, z, attrs)
        n_paired = int(paired.sum())
        if n_paired >= 2 and self.slip is not None and self._motion is not None:
            prior, predicted = self._motion
            w = predicted[:2] - prior[:2]
            d = math.hypot(w[0], w[1])
            if d >= self.slip.min_travel:
                along = prepared.pose_offset_along(w / d)
                if along is not None:
                    self.slip.observe(d, *along)

        # Clutter that became a feature is never seen again: drop unconfirmed features that were in
        # view but unmatched too often. Marginalising a once-seen feature leaves the rest unchanged.
        n_rejected = 0
        tentative = self.memory.n_seen == 1  # misses only ever decide about these
        if c.association != "known" and tentative.any():
            hit = np.zeros(self.n_features, bool)
            hit[assoc[paired]] = True
            self.misses[self._in_view() & ~hit & tentative] += 1
            stale = (self.misses >= c.tentative_max_misses) | (self.t - self.memory.last_seen > c.tentative_max_age)
            bad = np.flatnonzero(tentative & stale)
            if len(bad):
                _, remap = self._remove(bad)
                assoc = np.where(paired, remap[np.maximum(assoc, 0)], -1)
                n_rejected = len(bad)

        # New features, nearest first (best conditioned), within the memory limit.
        new_obs = np.flatnonzero(~paired & may_be_new)
        new_obs = new_obs[np.argsort(z[new_obs, 0], kind="stable")]
        forgotten = np.zeros(0, dtype=np.int64)
        new_mask = np.zeros(m, bool)
        if len(new_obs):
            forget, n_admit = self.memory.admit(len(new_obs), self.t, protect=assoc[assoc >= 0])
            if len(forget):
                self._archive_features(forget)
                forgotten, remap = self._remove(forget)
                assoc = np.where(assoc >= 0, remap[np.maximum(assoc, 0)], -1)
            new_obs = new_obs[:n_admit]
            if len(new_obs):
                self.bars.add(wrap_half(attrs[new_obs, 0] + self.ekf.x[2]), c.sigma_bar_angle**2 + self.ekf.P[2, 2],
                              attrs[new_obs, 1], c.sigma_bar_length**2)
                new_idx = self.ekf.add_features(z[new_obs], R)
                self.memory.add(len(new_obs), self.t, self.rng)
                k = len(new_obs)
                self.handles = np.concatenate([self.handles, np.arange(self.next_handle, self.next_handle + k)])
                self.next_handle += k
                # Ground-truth ids are kept only for the known-id baseline, never used otherwise.
                tid = known_ids[new_obs] if c.association == "known" else np.full(k, -1)
                self.true_ids = np.concatenate([self.true_ids, tid.astype(np.int64)])
                self.misses = np.concatenate([self.misses, np.zeros(k, dtype=np.int64)])
                new_mask[new_obs] = True
                assoc_new = np.full(m, -1, dtype=np.intp)
                assoc_new[new_obs] = new_idx
                return self._report(assoc, new_mask, nis=nis, forgotten=forgotten, n_rejected=n_rejected,
                                    created=assoc_new, n_paired=n_paired)
        return self._report(assoc, new_mask, nis=nis, forgotten=forgotten, n_rejected=n_rejected, n_paired=n_paired)

    # ------------------------------------------------------------------ reporting
    def _report(self, assoc, new_mask, relocalized=False, lost=None, kidnap_suspected=False, nis=0.0,
                forgotten=None, n_rejected=0, created=None, n_paired=None) -> StepReport:
        ekf = self.ekf
        assoc = np.asarray(assoc, dtype=np.intp)
        obs_h = np.where(assoc >= 0, self.handles[np.maximum(assoc, 0)] if len(self.handles) else -1, -1)
        if created is not None:
            obs_h = np.where(created >= 0, self.handles[np.maximum(created, 0)], obs_h)
        forgotten = np.zeros(0, dtype=np.int64) if forgotten is None else np.asarray(forgotten, dtype=np.int64)
        return StepReport(
            pose=ekf.pose.copy(), pose_cov=ekf.pose_cov.copy(), feature_means=ekf.feature_means.copy(),
            feature_covs=ekf.feature_covs(), feature_bars=self.bars.as_array(), feature_handles=self.handles.copy(),
            feature_confirmed=self.memory.n_seen >= 2,
            associations=assoc, new_feature=np.asarray(new_mask, bool), observation_handles=obs_h.astype(np.int64),
            relocalized=bool(relocalized), lost=bool(self.lost if lost is None else lost),
            kidnap_suspected=bool(kidnap_suspected), n_forgotten=len(forgotten), forgotten_handles=forgotten,
            n_rejected=int(n_rejected), nis=float(nis),
            n_paired=int((assoc >= 0).sum() if n_paired is None else n_paired))
