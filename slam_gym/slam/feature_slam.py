"""Feature CML orchestrator (Kahn & Mazor 2002, sections II-IV): EKF prediction and batch update,
data association (JCBB / NN / known ids, Neira & Tardos 2001), kidnap detection and guess-and-proof
relocation, and feature memory with freshness functions and a cap.

Arrays in, arrays out: the environment calls ``FeatureSLAM.step`` once per simulator step with the
odometry increment, its covariance and the scan of feature detections. Nothing here knows the world's
ground truth (``known_ids`` is the explicit, optional baseline and is ignored by the other modes).

Per step: predict (with the bumper's and the slip monitor's extra noise) -> if lost: relocation attempt
(no map change unless it succeeds) -> with a heading too uncertain, the heading split -> associate ->
kidnap evidence (a suspicious scan gets a second look with wider motion noise); a suspicious scan
is held back (no update, no new features) and kept for relocation; after
``KidnapConfig.consecutive`` of them the robot is lost -> the thin-scan watch
(a proof elsewhere relocates) -> otherwise batch update -> bar filters and freshness -> merge
duplicates -> drop unconfirmed features (clutter) -> candidates -> forget (only at the memory
limit) -> initialise new features from observations far from every mapped feature and from
candidates that proved themselves.

Choices the papers leave open, written down here:
- New features: an unpaired observation starts a feature only if it is beyond the
  ``GateConfig.new_feature_confidence`` gate of every mapped feature (with
  ``CandidateConfig.new_sightings`` > 1, or while the sensor's clutter is more than
  ``CandidateConfig.clutter_share`` of its detections, once it has been seen that often). An unpaired
  observation closer than that, but outside every individual gate, is a *candidate*
  (``candidates.py``): re-seen where it cannot be the feature it falls beside it starts a
  feature, explained by the map later it is merged, missed or undecided it is dropped. A
  feature seen once is *tentative* (``StepReport.feature_confirmed`` False) and is removed (not
  "forgotten") when ``ClutterConfig`` says it is stale: that is how clutter leaves the map.
- Chance pairings: a scan whose pairings the sensor's clutter would fit about as well (the
  expected number of spurious detections in their joint gate above ``GateConfig.chance_limit``)
  is left unpaired. With a wide pose uncertainty and a narrow, cluttered scan, JCBB's joint test
  has nothing to hold a lone pairing against, and the update would set the heading from noise.
  Each observation counts by what the previous scan saw (``persistence.py``,
  ``GateConfig.new_detection_odds``): one seen there, where the odometry puts it, is rarely
  clutter; one not seen there is clutter more often than the sensor's clutter rate says.
- A heading too uncertain for one linearisation (a long blind stretch in wall contact, the
  heading SD past ``GateConfig.split_heading_sd``): the scan is first associated at a Gaussian
  sum of the prior along the heading (``heading_split.py``); the dominant hypothesis with two or
  more pairings collapses the prior to its posterior over the components for the ordinary
  association and update; a scan whose most likely hypothesis pairs observations but does not
  dominate (a lone sighting never does) is held back (no update, no new features), and one whose
  most likely hypothesis pairs nothing maps what it sees but pairs nothing (a pairing the
  ordinary association finds at the mean rests on a gate as wide as the heading SD; its
  observations become candidates). A single linearised update there turns a curved posterior
  into a wrong position with a collapsed covariance.
- Duplicates: two close features the scans show to be one landmark (one observation near both,
  their difference consistent with zero) are merged by conditioning the filter on their being
  one point (``duplicates.py``, ``MergeConfig``); one scan pairing both proves them two.
- Kidnap evidence from thin scans: a scan with too few observations or expected features to be
  judged alone adds to a CUSUM of the evidence (``kidnap.KidnapDetector``); features mapped
  while it builds up do not vouch for the pose, and are removed if a relocation then moves it.
- Kidnaps through a narrow camera: a thin scan that pairs nothing though features were followed
  starts a watch (``thin_watch.py``, ``KidnapConfig.watch_scans``): the filter goes on as usual,
  and the scans from then on are proved merged against the map as it was; a proof elsewhere
  with ``KidnapConfig.watch_support`` pairings relocates the filter and removes the features
  mapped since the miss (placed from the wrong pose). The watch also counts the misses of the
  features followed when it began (``KidnapConfig.watch_misses``): a robot carried off keeps
  missing them where it believes it is, and enough misses lose track (the features mapped since
  the miss are removed at once; the watch goes on proving its scans for the relocation, and
  any other proof of this loss needs the watch's support: a few points through a narrow camera
  fit a look-alike place).
- While lost, a second filter with no relocation of its own maps what the robot sees from the pose
  of the loss (``lost_submap.py``, ``RelocationConfig.submap``); when the held scans fail to
  relocate, its twice-seen features are proved as one scan, so that a narrow camera passing one
  or two features a scan is relocated once it has passed enough of them. It restarts where its
  heading SD passes ``GateConfig.split_heading_sd`` (its features' geometry too uncertain for a
  proof) and ends with the loss.
- Memory: see ``memory.py`` (features without a freshness function are permanent; the limit is
  never exceeded, new features are refused when nothing is eligible to forget).
- Relocation with ``association="nn"`` still proves hypotheses with JCBB; with "known" it fits the pose
  to the identified features (the paper's remark that ids make relocation trivial).
- A loss of track is not always a kidnap: at a doorway into a room the map does not hold (never
  mapped, or forgotten), the expected features drop out of view and nothing new pairs. Relocation
  therefore also proves the filter's own dead-reckoned pose, and a proof that lands where the filter
  believed it was ends the loss without a relocation (``StepReport.relocalized`` stays False: nothing
  moved); the filter keeps its pose and correlations.
- Forgotten features are archived for relocation only (``relocation_session.py``): a proof resting
  mostly on them is refused, so that a forgotten look-alike place cannot be mistaken for a
  remembered one.
- Wall contact and wheel slip: neither paper models them, and the simulated Scout slides along
  walls. With the bumper's contact directions (``step(contacts=...)``) a step in contact loses the
  travel into the walls from its mean and gets the noise of the rest of the contact, and a
  turn the walls held (the body wedged, its contact directions unrotated) is taken as none
  (``slip.contact_increment``); with only a bumped flag (``step(bumped=True)``) its travel gets the
  noise of a travel that may not have happened (``slip.bumped_covariance``). Beyond that, the
  motion noise grows with the share of the encoders' travel the scans say did not happen
  (``slip.SlipMonitor``).
- A sensor noise given too small (a real robot's noise calibrated on other runs): the filter
  scales the ``R`` it is given by a factor it learns from its own pairings, never below 1
  (``noise_adaptation.py``, ``NoiseAdaptationConfig``; ``FeatureSLAM.noise.scale``). Told the
  right noise, it keeps that ``R`` but for short spells (a wall contact, a slip the motion model
  misses).
- Encoder outliers: a scan that would count as kidnap evidence is associated once more with this
  step's process noise widened to ``KidnapConfig.recovery_sigma`` SD (``_second_look``). A turn
  reading 4 SD off (for Gaussian noise, one step in 16,000) fails every individual gate; without the
  second look the filter would declare itself lost and hold every scan back until a proof found it
  where it already was. A real kidnap moves the robot far beyond such a widened gate. A thin scan
  (too few observations or expected features for the detector to judge it alone) that is not
  suspicious (with relocation enabled) gets the second look too when it missed at least half of
  the features it followed and an observation fell beside one of them
  (``_missed_second_look``): through a narrow camera the one or two features in view leave their
  gates together, too few to be judged for a kidnap, and would be mapped again from the drifting
  pose.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from slam_gym.angles import wrap_angle, wrap_half

from .association import chi2_threshold
from .candidates import CandidateList
from .config import FeatureSLAMConfig
from .duplicates import DuplicateMerger
from .ekf import FeatureEKF
from .feature_table import FeatureTable
from .geometry import range_bearing
from .kidnap import KidnapDetector
from .inputs import MAX_MAGNITUDE, checked_flag, checked_ids, checked_pose, floats, symmetric_psd3
from .lost_submap import submap_points, submap_scan
from .noise_adaptation import SensorNoiseScale
from . import kidnap_evidence, map_maintenance, persistence
from .relocation import relocate
from .relocation_session import RelocationSession
from .report import StepReport
from .scan_association import ScanAssociation, associate_scan, features_in_view
from .slip import SlipMonitor, bumped_covariance, contact_increment
from .thin_watch import FOLLOWED_SEEN, ThinScanWatch
from .heading_split import MAX_DETECTION, split_heading
from . import sensor_noise

# The log likelihood of a heading-split hypothesis whose innovation covariance fails (finite, so
# that a scan where every component fails still has a most likely one).
_IMPOSSIBLE = -1e12

# A relocation proof within this confidence region of the dead-reckoned pose (both uncertainties)
# moved nothing: the loss of track ends without a relocation.
_FALSE_ALARM_CONFIDENCE = 0.999


class FeatureSLAM:
    """Feature-based EKF CML with JCBB association, relocation and memory decay.

    Parameters
    ----------
    config : ``FeatureSLAMConfig`` (defaults: the environment's).
    rng : drives the freshness draws and the relocation sampling, so a run is reproducible from
        its seed.

    Attributes after ``reset``: ``ekf`` (``FeatureEKF``: pose and feature estimates), ``table``
    (``FeatureTable``: handles, bars and memory of each feature, index-aligned with the EKF's),
    ``relocation`` (``RelocationSession``), ``detector`` (``KidnapDetector``), ``slip``
    (``SlipMonitor`` or None), ``noise`` (``SensorNoiseScale``: the learnt scale of ``R``),
    ``lost`` (the filter believes it lost track), ``t`` (steps).
    """

    def __init__(self, config: FeatureSLAMConfig | None = None, rng: np.random.Generator | None = None):
        if config is not None and not isinstance(config, FeatureSLAMConfig):
            raise TypeError(f"config must be a FeatureSLAMConfig (FeatureSLAMConfig.from_dict for a dict) or None, "
                            f"got {type(config).__name__}")
        self.config = config if config is not None else FeatureSLAMConfig()
        self.rng = _checked_rng(rng) if rng is not None else np.random.default_rng()
        self.sensor = self.config.sensor_model
        self._false_alarm_gate = float(chi2_threshold(_FALSE_ALARM_CONFIDENCE, 3))
        self.reset(np.zeros(3))

    # ------------------------------------------------------------------ lifecycle
    def reset(self, pose0, rng: np.random.Generator | None = None) -> StepReport:
        """Start an empty map at ``pose0`` [x, y, theta] (its SD is ``initial_pose_std``)."""
        pose0 = checked_pose("pose0", pose0)
        if rng is not None:
            self.rng = _checked_rng(rng)
        c = self.config
        self.ekf = FeatureEKF(pose0, np.diag(np.square(c.initial_pose_std)), joseph=c.joseph,
                              first_estimates=c.first_estimate_jacobians and not c.invariant_ekf,
                              invariant=c.invariant_ekf)
        self.table = FeatureTable(c.memory)
        self.detector = KidnapDetector(c.kidnap)
        self.relocation = RelocationSession(c.relocation, self.sensor, identified=c.association == "known")
        self.slip = None if c.slip.gain is None else SlipMonitor(c.slip)
        self.noise = SensorNoiseScale(c.noise, c.gates.individual_confidence)
        # Ground-truth ids settle what these two decide from evidence: not used with "known".
        by_evidence = c.association != "known"
        self.candidates = CandidateList(c.candidates) if by_evidence and c.candidates.sightings is not None else None
        self.merger = (DuplicateMerger(c.merge, c.gates.individual_confidence)
                       if by_evidence and c.merge.scans is not None else None)
        self._pair_gate = float(chi2_threshold(c.gates.individual_confidence, 2))
        self._merged = 0  # duplicates merged this step
        self._r_scale = 1.0  # the noise scale of the step's R (set by step)
        self._suspect_since = None  # ``KidnapDetector.born_before`` when the robot was last lost
        self._lost_at_watch = False  # the loss began at the watch's misses (``_lose_track_at_watch``)
        self._motion = None  # (pose before, pose after) this step's prediction, for the slip monitor
        self._contacts = _NO_CONTACT  # the bumper's contact directions at the end of the last step
        self._previous_scan = None  # (z, R) of the last step's scan (``persistence``)
        self._clutter_shares = None
        self._scan_size = 0.0  # running mean of the detections per scan (``CandidateConfig.clutter_share``)
        self.watch = None
        self._submap = None  # the map built while lost (``_start_submap``)
        self._submap_born = -1  # the step it began
        self._submap_tried = ()
        if c.relocation.enabled and c.kidnap.watch_scans is not None:
            self.watch = ThinScanWatch(c.kidnap.watch_scans, c.relocation.merge_radius)
        self.t = 0
        self.lost = False
        return self._report(np.zeros(0, np.intp), np.zeros(0, bool))

    @property
    def n_features(self) -> int:
        return self.ekf.n_features

    # ------------------------------------------------------------------ step
    def step(self, u, Q, z, attrs, R, known_ids=None, bumped: bool = False, contacts=None) -> StepReport:
        """One step of the filter: predict with the odometry, then associate, update and manage the
        map with the scan (module docstring). Units are metres and radians throughout.

        Parameters
        ----------
        u : (3,) odometry increment [dx, dy, dtheta]: the motion since the last step, in the robot
            frame at the last step (x along the heading, y to its left, theta counter-clockwise).
        Q : (3, 3) its covariance.
        z : (m, 2) the scan: per observation [range (m), bearing (rad, in the robot frame at this
            step, counter-clockwise from the heading)]; m may be 0.
        attrs : (m, 2) per observation its bar [angle relative to the heading (rad, mod pi),
            length (m)], or None for point landmarks (every observation then reads as a bar of
            length 0: no angle, a length that always agrees; ``SensorModel.bar_min_length``).
        R : the sensor noise of [range, bearing]: (2, 2) for every observation, or (m, 2, 2) one
            per observation; symmetric positive definite. The filter uses it times
            ``noise.scale`` (1 unless its pairings show it too small; ``NoiseAdaptationConfig``).
        known_ids : (m,) the observations' true feature ids (-1 clutter) for
            ``association="known"``; ignored otherwise.
        bumped : the bumper was pressed during the step (``SlipConfig.bump_share``).
        contacts : (k, 2) the bumper's contact directions at the end of the step, unit vectors in
            the robot frame pointing into the walls (empty when free); None if the bumper gives no
            directions (then ``bumped`` alone widens the motion noise).

        Returns the ``StepReport``. Wrong shapes, values that are not finite or beyond 1e6, a ``Q``
        that is not symmetric positive semi-definite, ranges more than 5 range SDs below zero and
        a step in contact (bumped, or with contacts) whose widened ``Q`` passes 1e6
        (``SlipConfig.bump_share``; at the default, a step of about 1 km) raise ``ValueError``
        naming the argument (a ``bumped`` that is no bool, 0 or 1: ``TypeError``), before the
        filter changes."""
        c = self.config
        u, Q, z, attrs, R, known_ids = _checked_inputs(u, Q, z, attrs, R, known_ids, c.association)
        contacts = _checked_contacts(contacts)
        bumped = checked_flag("bumped", bumped)
        given = (u, Q, R, bumped, contacts)  # what the map built while lost is given (``_step_submap``)
        widened = None
        if c.slip.bump_share is not None:
            if contacts is not None and (len(contacts) or len(self._contacts)):
                widened = contact_increment(u, Q, self._contacts, contacts, c.slip.bump_share, c.slip.bump_lever,
                                            c.slip.bump_turn_share)
            elif bumped:
                widened = u, bumped_covariance(u, Q, c.slip.bump_share, c.slip.bump_lever, c.slip.bump_turn_share)
        if widened is not None:
            u, Q = widened
            if not np.abs(Q).max() <= MAX_MAGNITUDE:
                # a step so long that the share of it the walls may have stopped is beyond the bound
                raise ValueError(f"u, Q: the bumper model (SlipConfig.bump_share) widens Q beyond "
                                 f"{MAX_MAGNITUDE:g} for this step in contact")
        R = self.noise.scaled(R)
        self._r_scale = self.noise.scale  # the scale of this step's R (the scale may move in _finish)
        self.t += 1
        self._scan_size += (len(z) - self._scan_size) / min(self.t, _SCAN_SIZE_MEMORY)
        self._merged = 0
        self._contacts = contacts if contacts is not None else _NO_CONTACT
        if self.slip is not None:
            Q = self.slip.inflate(u, Q)
            prior = self.ekf.x[:3].copy()
            noise = self.ekf.predict(u, Q)
            self._motion = (prior, self.ekf.x[:3].copy())
        else:
            noise = self.ekf.predict(u, Q)
        self._clutter_shares = self._persistence(u, Q, z, R)
        m = len(z)
        if self.lost:
            self._step_submap(z, attrs, *given)
            return self._try_relocate(z, attrs, R, known_ids)
        verdict = None
        if m and self.n_features and self._heading_too_uncertain():
            verdict = self._split_heading(z, attrs, R, known_ids)
            if verdict == _HOLD:
                # pairings at some heading, none dominant: neither an update nor a feature placed from there
                return self._report(np.full(m, -1, dtype=np.intp), np.zeros(m, bool))
        if m == 0 and self.n_features and c.relocation.enabled and c.kidnap.evidence_threshold is not None:
            # An empty scan while features are followed is thin-scan evidence too.
            empty = ScanAssociation(np.zeros(0, dtype=np.intp), np.zeros(0, bool),
                                    (range_bearing(self.ekf.x[:3], self.ekf.feature_means), None, None), None)
            suspicious, _, _ = self._evidence(empty, 0)
            if self.detector.update(suspicious, self.t):
                self._lose_track()
                return self._report(empty.assoc, np.zeros(0, bool), lost=True)
            if suspicious:
                return self._report(empty.assoc, np.zeros(0, bool), kidnap_suspected=True)
        if m == 0 or self.n_features == 0:
            may_be_new = (known_ids >= 0) if c.association == "known" else np.ones(m, bool)
            return self._finish(z, attrs, R, ScanAssociation(np.full(m, -1, dtype=np.intp), may_be_new, None, None),
                                known_ids)

        scan = self._associate(z, attrs, R, known_ids)
        if verdict == _UNPAIRED:
            scan = _unpaired(scan)
        suspicious, n_exp = False, 0
        # A scan whose pairings were refused as chance fits says nothing of which features it saw.
        if c.relocation.enabled and not scan.refused:
            by_share, n_exp, n_hit = self._evidence(scan, m)
            # Localised by its pairings though few expected features were re-found (a doorway):
            # trusted, but not a sample of the usual re-detection rate.
            exempt = by_share and self._localised(scan)
            suspicious = by_share and not exempt
            if suspicious and c.kidnap.recovery_sigma is not None:
                # (the widened gates make chance pairings likelier: the share alone decides here)
                second = self._second_look(z, attrs, R, known_ids, noise)
                if second is not None:
                    scan, n_exp, n_hit = second
                    suspicious = False
            elif not suspicious and c.kidnap.recovery_sigma is not None and scan.between_gates is not None \
                    and np.count_nonzero(scan.between_gates) and self.detector.thin(m, n_exp):
                # An observation beside a feature it could not pair: with the features followed
                # from the last scan missed, the turn reading may be off by more than the gate.
                # Only on a thin scan: one the detector would judge keeps its own verdict.
                second = self._missed_second_look(scan, z, attrs, R, known_ids, noise)
                if second is not None:
                    scan = second
                    by_share, n_exp, n_hit = self._evidence(scan, m)
                    exempt = by_share and self._localised(scan)
                    suspicious = by_share and not exempt
            if not suspicious and not exempt:
                self.detector.learn(n_exp, n_hit)
            if self.detector.update(suspicious, self.t):
                self._lose_track()
                self._step_submap(z, attrs, *given)
                return self._try_relocate(z, attrs, R, known_ids)
        if suspicious:
            # Hold: a scan that may come from a kidnap must not touch the map.
            self.relocation.hold(z, attrs, R, self.ekf.x[:3])
            return self._report(np.full(m, -1, dtype=np.intp), np.zeros(m, bool), kidnap_suspected=True)
        self.relocation.clear_scans()
        if self.watch is not None:
            found = self._watch(scan, z, attrs, R, n_exp)
            if found is not None:
                return self._relocated(found, z, attrs, R, known_ids, moved=True)
            if self._watch_missed(scan):
                self._lose_track_at_watch()
                return self._report(np.full(m, -1, dtype=np.intp), np.zeros(m, bool), lost=True)
        return self._finish(z, attrs, R, scan, known_ids)

    def _watch(self, scan: ScanAssociation, z, attrs, R, n_exp: int):
        """Place recognition on thin scans (``thin_watch``, ``KidnapConfig.watch_scans``): start
        the watch at a thin scan that pairs nothing though features were followed, keep each
        scan while it runs, and prove the kept scans against the map as it was when it began.
        Returns a relocation proof away from the filter's pose (a kidnap), else None."""
        watch, m = self.watch, len(z)
        paired = scan.assoc[scan.assoc >= 0]
        if watch.active and (self.table.born[paired] < watch.since).any():
            # a feature mapped before the miss, re-found where the pose says: the pose is right
            watch.stop()
            return None
        if watch.expired(self.t):
            watch.stop()  # and this scan may begin the next watch
        if not watch.active:
            if m == 0 or len(paired) or scan.refused or self.n_features < 2 or not self.detector.thin(m, n_exp):
                return None
            followed = self._followed(scan)
            if not followed.any():
                return None
            weighed = followed & (self.table.memory.n_seen >= FOLLOWED_SEEN)
            watch.start(self.t, self.relocation.map_index(self.ekf, self.table.bars), self.table.handles[weighed])
        watch.add(z, attrs, R, self.ekf.x[:3])
        res = self._prove_watch()
        if res is None:
            return None
        since = watch.since
        watch.stop()
        if not self._moved(res):
            return None
        # The features mapped since the miss go with the wrong pose, and so do those mapped since
        # the detector's evidence began, if earlier.
        evidence = self.detector.born_before
        self._suspect_since = since if evidence is None else min(since, evidence)
        return res

    def _prove_watch(self):
        """The watch's kept scans proved merged against the map as it was when it began, once
        they hold ``KidnapConfig.watch_support`` distinct points (and more than at the last
        proof): the proof (``relocation.relocate``) if it has that support and
        ``watch_inlier_fraction`` of the points, else None."""
        watch, need = self.watch, self.config.kidnap.watch_support
        if not watch.ready(need):
            return None
        pose = self.ekf.x[:3].copy()
        z_acc, a_acc, R_acc = watch.merged(pose)
        res = relocate(z_acc, a_acc, R_acc, watch.index, self.sensor, self.config.relocation, self.rng, prior=pose)
        if not res.success or not self._watch_supported(res) \
                or self.relocation.mostly_archived(res.assoc, watch.index.n_joint):
            return None
        return res

    def _watch_supported(self, res) -> bool:
        """Whether a relocation proof has the support a proof of thin scans needs
        (``KidnapConfig.watch_support`` pairings and ``watch_inlier_fraction`` of its points)."""
        c = self.config.kidnap
        return res.support >= max(c.watch_support, c.watch_inlier_fraction * len(res.assoc))

    def _watch_missed(self, scan: ScanAssociation) -> bool:
        """Count this scan's misses of the features followed when the watch began
        (``ThinScanWatch.count_misses``); whether they reach ``KidnapConfig.watch_misses``."""
        limit, watch = self.config.kidnap.watch_misses, self.watch
        if limit is None or not watch.active or not self.n_features or scan.refused:
            return False  # (a scan whose pairings were refused says nothing of what it saw)
        zhat, _, Hf = scan.predicted
        s00, _, s11 = self.ekf.marginal_predicted_covariances(Hf)
        watch.count_misses(self.table.handles, zhat, np.sqrt(np.stack([s00, s11], axis=1)), scan.assoc, scan.near,
                           self.sensor.max_range, self.sensor.fov)
        return watch.misses >= limit

    def _lose_track_at_watch(self) -> None:
        """Lose track on the watch's misses: the features mapped since it began (or since the
        detector's evidence began, if earlier) were placed from the pose now doubted, and go at
        once, so that the scans while lost cannot pair them where the filter believes it is.
        The watch goes on, for the relocation (``_try_relocate``)."""
        evidence = self.detector.born_before
        since = self.watch.since if evidence is None else min(self.watch.since, evidence)
        bad = np.flatnonzero(self.table.born >= since)
        if len(bad):
            self._remove(bad)
        if since < self.watch.since:
            # the watch's map held some of them: prove against the map without them
            self.watch.index = self.relocation.map_index(self.ekf, self.table.bars)
        self._lose_track(keep_watch=True)
        self._suspect_since = None  # removed already
        self._lost_at_watch = True

    def _lose_track(self, keep_watch: bool = False) -> None:
        self._suspect_since = self.detector.born_before
        self._lost_at_watch = False
        self.lost = True
        self.relocation.begin()
        if self.watch is not None and not keep_watch:
            self.watch.stop()
        self._start_submap()

    def _start_submap(self) -> None:
        """Begin the map built while lost (``lost_submap``) at the filter's pose, with the sensor
        noise scale it has learnt (``RelocationConfig.submap``; not with ids known)."""
        c = self.config
        self._submap = None
        if not c.relocation.submap or c.association == "known":
            return
        self._submap = FeatureSLAM(_submap_config(c), self.rng.spawn(1)[0])
        self._restart_submap(self.ekf.x[:3], self.noise.scale, self._contacts)
        # started after this step's prediction: this step's motion is in its pose already
        self._submap_born = self.t

    def _restart_submap(self, pose, noise_scale: float, contacts) -> None:
        """(Re)start the map built while lost at ``pose``, with the sensor noise scale and the
        bumper contacts the robot has."""
        sub = self._submap
        sub.reset(pose)
        sub.noise.scale = noise_scale
        sub._contacts = contacts
        self._submap_tried = ()  # handles of the points of the last proof (``_submap_proof``)

    def _step_submap(self, z, attrs, u, Q, R, bumped, contacts) -> None:
        """Give the map built while lost this step's raw inputs (its own bumper and slip models
        apply them)."""
        sub = self._submap
        if sub is None:
            return
        if self.t == self._submap_born:
            u, Q = np.zeros(3), np.zeros((3, 3))
        sub.step(u, Q, z, attrs, R, bumped=bumped, contacts=contacts)
        limit = self.config.gates.split_heading_sd
        if limit is not None and sub.ekf.P[2, 2] > limit * limit:
            # its features no longer hold their geometry well enough for a proof: start afresh here
            self._restart_submap(sub.ekf.x[:3], sub.noise.scale, sub._contacts)

    def _heading_too_uncertain(self) -> bool:
        limit = self.config.gates.split_heading_sd
        return limit is not None and self.config.association != "known" and self.ekf.P[2, 2] > limit * limit

    def _split_heading(self, z, attrs, R, known_ids):
        """Collapse the prior to the dominant pairing hypothesis of a heading split
        (``heading_split``, ``GateConfig.split_heading_sd``) and return ``_COLLAPSED``;
        ``_HOLD`` when the most likely hypothesis pairs observations but does not dominate;
        ``_UNPAIRED`` when it pairs none."""
        c = self.config
        sensor = self.sensor

        def associate(component):
            return associate_scan(component, self.table.bars, z, attrs, R, c.association, c.gates, sensor,
                                  known_ids, self.table.true_ids, self._clutter_shares).assoc

        def log_likelihood(component, assoc):
            paired = assoc >= 0
            try:
                prepared = component.prepare_update(assoc[paired], z[paired], sensor_noise.rows(R, paired))
            except np.linalg.LinAlgError:
                return _IMPOSSIBLE  # an innovation covariance that is not positive definite
            return prepared.log_density

        # Expected at a component: features seen three times or more (not a once-seen clutter
        # feature) that its pose puts in view, found at the rate the kidnap detector learnt.
        confirmed = self.table.memory.n_seen >= 3
        p_hit = min(self.detector.rate, MAX_DETECTION)

        def log_detection(component, assoc):
            n_exp, n_hit = kidnap_evidence.counted(confirmed & features_in_view(component, sensor), assoc)
            return n_hit * math.log(p_hit) + (n_exp - n_hit) * math.log(1.0 - p_hit)

        split = split_heading(self.ekf, 0.5 * c.gates.split_heading_sd, c.gates.split_dominance,
                              -math.log(sensor.max_range * sensor.fov), associate, log_likelihood, log_detection)
        if split.dominant:
            self.ekf.x, self.ekf.P = split.x, split.P
            return _COLLAPSED
        # Pairings at the most likely heading, but other headings as likely, or a lone sighting
        # (which cannot tell the heading from the position along its arc): hold the scan.
        return _HOLD if (split.assoc >= 0).any() else _UNPAIRED

    def _associate(self, z, attrs, R, known_ids) -> ScanAssociation:
        c = self.config
        return associate_scan(self.ekf, self.table.bars, z, attrs, R, c.association, c.gates, self.sensor,
                              known_ids, self.table.true_ids, self._clutter_shares)

    def _persistence(self, u, Q, z, R):
        """This scan's ``clutter_shares`` for association (``persistence``), and the scan kept as
        the next one's previous scan; None when the chance test does not weigh them."""
        c = self.config
        if (c.gates.new_detection_odds is None or c.gates.chance_limit is None or self.sensor.clutter_rate <= 0.0
                or c.association == "known"):
            return None
        # copies: the caller may reuse its arrays for the next scan
        previous, self._previous_scan = self._previous_scan, (np.array(z), np.array(R))
        if previous is None or not len(z):
            return None
        return self._shares_with(u, Q, previous, z, R)

    def _shares_with(self, u, Q, previous, z, R):
        # a partial, not a closure: the environment (and so the filter) is copied by pickling
        return functools.partial(persistence.log_clutter_shares, u, Q, previous[0], previous[1], z, R, self._pair_gate,
                                 self.config.gates.new_detection_odds)

    def _evidence(self, scan: ScanAssociation, m: int) -> tuple[bool, int, int]:
        """The kidnap detector's verdict on a scan of m observations, with the features expected
        in view and re-found (``kidnap_evidence``)."""
        c, born_before = self.config.kidnap, self.detector.born_before
        zhat = scan.predicted[0]
        expected = kidnap_evidence.expected_features(self.ekf, self.table, self.sensor, zhat, self.t, c.recent_scans,
                                                     born_before)
        n_exp, n_hit = kidnap_evidence.counted(expected, scan.assoc)
        followed = None
        if c.evidence_threshold is not None:
            followed = kidnap_evidence.counted(
                kidnap_evidence.followed_features(self.table, self.sensor, zhat, self.t, expected, born_before),
                scan.assoc)
        return self.detector.suspicious(m, n_exp, n_hit, np.count_nonzero(scan.assoc >= 0), followed), n_exp, n_hit

    def _second_look(self, z, attrs, R, known_ids, noise):
        """Associate a suspicious scan again with this step's process noise ``noise`` (3x3) widened to
        ``recovery_sigma`` standard deviations. Returns (association, n_expected, n_hit) and keeps
        the widened covariance if that scan is not suspicious; else restores the covariance and
        returns None."""
        verdict = []

        def trusted(scan):
            verdict[:] = self._evidence(scan, len(z))
            return not verdict[0]

        second = self._widened_association(z, attrs, R, known_ids, noise, trusted)
        return None if second is None else (second, verdict[1], verdict[2])

    def _missed_second_look(self, scan: ScanAssociation, z, attrs, R, known_ids, noise):
        """The second look (``_second_look``) at a thin scan (``KidnapDetector.thin``) that is not
        suspicious, when it missed at least half of the features followed
        (``kidnap_evidence.followed_features``: paired in the last scan and still in view, or
        expected) and an observation fell between the gates of one of those missed: kept
        (widened covariance and all) if it re-finds more of the followed features, else None. A
        turn reading a few SD off moves a feature seen one step ago just outside its individual
        gate; through a narrow camera the one or two features in view are then lost together,
        and the filter would map them again from the drifting pose."""
        unpaired = np.ones(self.n_features, bool)
        unpaired[scan.assoc[scan.assoc >= 0]] = False
        beside = scan.near[scan.between_gates][:, unpaired].any(axis=0)
        if not beside.any():
            return None
        followed = self._followed(scan)
        missed = np.zeros(self.n_features, bool)
        missed[np.flatnonzero(unpaired)[beside]] = True
        missed &= followed
        hit = int((followed & ~unpaired).sum())
        # One feature in the tail of its gate among many re-found is no sign of a bad turn reading.
        if not missed.any() or 2 * hit > int(followed.sum()):
            return None
        return self._widened_association(
            z, attrs, R, known_ids, noise,
            lambda second: not second.refused and int(followed[second.assoc[second.assoc >= 0]].sum()) > hit)

    def _followed(self, scan: ScanAssociation) -> np.ndarray:
        """(n,) bool: the features followed (``kidnap_evidence``), as the kidnap detector counts them."""
        c, born_before = self.config.kidnap, self.detector.born_before
        zhat = scan.predicted[0]
        expected = kidnap_evidence.expected_features(self.ekf, self.table, self.sensor, zhat, self.t, c.recent_scans,
                                                     born_before)
        return kidnap_evidence.followed_features(self.table, self.sensor, zhat, self.t, expected, born_before)

    def _widened_association(self, z, attrs, R, known_ids, noise, accept) -> ScanAssociation | None:
        """Associate the scan again with this step's process noise ``noise`` (3x3) widened to
        ``recovery_sigma`` standard deviations (added to the pose covariance, as a larger
        prediction noise would be). Returns the association and keeps the widened covariance if
        ``accept(association)``; else restores the covariance and returns None."""
        ekf = self.ekf
        kept, shares = ekf.P[:3, :3].copy(), self._clutter_shares
        sigma2 = self.config.kidnap.recovery_sigma ** 2
        # Symmetrised here, off the per-step path: G Q G^T is symmetric only to rounding.
        ekf.P[:3, :3] += (sigma2 - 1.0) * 0.5 * (noise + noise.T)
        if shares is not None:
            # the turn reading that moved the features moved the last scan's detections too
            u, Q, z_prev, R_prev, z_now, R_now = shares.args[:6]
            self._clutter_shares = self._shares_with(u, sigma2 * Q, (z_prev, R_prev), z_now, R_now)
        try:
            scan = self._associate(z, attrs, R, known_ids)
        finally:
            self._clutter_shares = shares
        if not accept(scan):
            ekf.P[:3, :3] = kept
            return None
        return scan

    # ------------------------------------------------------------------ relocation
    def _try_relocate(self, z, attrs, R, known_ids) -> StepReport:
        m = len(z)
        none = np.full(m, -1, dtype=np.intp)
        if not self.config.relocation.enabled or self.n_features < 2 or m == 0:
            return self._report(none, np.zeros(m, bool), lost=True)
        need = self.config.kidnap.localised_pairings
        pose_sd = np.sqrt(np.diag(self.ekf.P[:3, :3]))
        if need is not None and m >= need and (pose_sd <= self.config.relocation.proof_pose_std).all():
            # Where the filter believes it is, the scan pairs as a localised one does: the loss
            # ends there, nothing moves, and the scan maps what it sees anew. Only while the
            # dead-reckoned pose is no less certain than a relocation proof's: after a long loss
            # its wide gates let a few pairings fit by chance, and only a proof may end it.
            scan = self._associate(z, attrs, R, known_ids)
            if self._localised(scan):
                self._end_loss()
                if self.slip is not None:
                    self.slip.reset()  # the loss's accumulated correction is not this step's slip
                return self._finish(z, attrs, R, scan, known_ids)
        res = self._watch_while_lost(z, attrs, R)
        if res is None:
            res = self.relocation.attempt(z, attrs, R, self.ekf, self.table.bars, self.rng, known_ids,
                                          self.table.true_ids)
            if res is None:
                res = self._submap_proof()
            if res is not None and self._lost_at_watch and not self._watch_supported(res):
                # lost through a narrow camera: its few points fit a look-alike place as well
                res = None
        if res is None:
            return self._report(none, np.zeros(m, bool), lost=True)
        # A proof that lands where the filter already believed it was (within both uncertainties)
        # ends a loss of track that needed no relocation: a false alarm (a map thinned by
        # forgetting), or a walk through a room the map does not hold, found again by dead
        # reckoning. Keep the filter, with its pose-map correlations, and report no relocation:
        # nothing moved. The proof's own uncertainty is that of its least-squares fit
        # (``proof_pose_std``), not the loose covariance the filter restarts with: against that
        # one, a short kidnap (half a metre, a quarter radian) would pass for a false alarm.
        return self._relocated(res, z, attrs, R, known_ids, self._moved(res))

    def _submap_proof(self):
        """Relocation on the map built while lost (``lost_submap``): its features seen twice, as
        a scan from its pose, proved against the map as it was at the loss; the proof, or None.
        Tried once that map holds the points a proof needs, and again only on other points."""
        sub = self._submap
        if sub is None:
            return None
        keep = submap_points(sub.table.memory.n_seen, sub.table.memory.last_seen)
        tried, self._submap_tried = self._submap_tried, tuple(sub.table.handles[keep].tolist())
        if len(keep) < self.config.relocation.min_support or self._submap_tried == tried:
            return None  # too few points, or the same ones as the last proof (it would say the same)
        z, attrs, R = submap_scan(sub.ekf, sub.table.bars, keep)
        return self.relocation.attempt_points(z, attrs, R, self.ekf, self.table.bars, self.rng, sub.ekf.x[:3].copy())

    def _end_loss(self) -> None:
        """The filter is localised again (by a proof, or at its own pose): the relocation's
        index and held scans, the detector's evidence and any watch end with the loss (a watch
        still running would prove its scans, placed from the doubted pose, once more)."""
        self.lost = False
        self._lost_at_watch = False
        self._submap = None
        self.relocation.end()
        self.detector.reset()
        if self.watch is not None:
            self.watch.stop()

    def _watch_while_lost(self, z, attrs, R):
        """A watch that lost track (``_lose_track_at_watch``) keeps this scan and proves its scans
        (``_prove_watch``) until it expires; the proof, or None."""
        watch = self.watch
        if watch is None or not watch.active:
            return None
        if watch.expired(self.t):
            watch.stop()
            return None
        watch.add(z, attrs, R, self.ekf.x[:3])
        res = self._prove_watch()
        if res is not None:
            watch.stop()
        return res

    def _moved(self, res) -> bool:
        """Whether relocation proof ``res`` lies beyond the false-alarm gate of the filter's pose
        (both uncertainties; the proof's is that of its least-squares fit, ``proof_pose_std``)."""
        d = res.pose - self.ekf.x[:3]
        d[2] = wrap_angle(d[2])
        proof_cov = np.diag(np.square(self.config.relocation.proof_pose_std))
        return float(d @ np.linalg.solve(self.ekf.P[:3, :3] + proof_cov, d)) > self._false_alarm_gate

    def _relocated(self, res, z, attrs, R, known_ids, moved: bool) -> StepReport:
        """End the loss of track (or the watch) with relocation proof ``res``: restart at it if it
        ``moved`` (``_moved``), then update with this scan associated afresh."""
        m = len(z)
        if moved:
            self._restart_at(res)
            self._drop_features_born_lost()
        self._end_loss()
        # The proof may have used earlier scans; the update uses this scan only, associated afresh
        # at the relocated pose (so no observation is used twice).
        scan = self._associate(z, attrs, R, known_ids)
        if not moved and int((scan.assoc >= 0).sum()) < self.config.kidnap.min_observations:
            # Dead reckoning after a long loss can sit several SD from the proof and still pass the
            # gate: if the scan cannot be paired from there, start from the proof (still no relocation).
            self._restart_at(res)
            scan = self._associate(z, attrs, R, known_ids)
        assoc, pred = scan.assoc, scan.predicted
        paired = assoc >= 0
        idx = assoc[paired]
        nis = self.ekf.update(idx, z[paired], sensor_noise.rows(R, paired), (pred[0][idx], pred[1][idx], pred[2][idx]),
                              scan.prepared)
        self._after_update(assoc, z, attrs)
        return self._report(assoc, np.zeros(m, bool), relocalized=moved, nis=nis)

    def _localised(self, scan: ScanAssociation) -> bool:
        """Whether a scan's pairings say the filter is localised (``KidnapConfig.localised_pairings``):
        enough of them, and every unpaired observation beyond the new-feature gate of every mapped
        feature. Expected features hidden (a doorway) leave no trace in the scan; a pose gone off
        leaves observations next to the features they fail to pair with."""
        need = self.config.kidnap.localised_pairings
        unpaired = scan.assoc < 0
        return need is not None and int((~unpaired).sum()) >= need and bool(scan.may_be_new[unpaired].all())

    def _drop_features_born_lost(self) -> None:
        """After a relocation that moved the pose: remove the features mapped while the thin
        scans' kidnap evidence built up (``KidnapDetector.born_before``), placed from the pose the
        relocation found wrong."""
        since, self._suspect_since = self._suspect_since, None
        if since is None:
            return
        bad = np.flatnonzero(self.table.born >= since)
        if len(bad):
            self._remove(bad)

    def _restart_at(self, res) -> None:
        """Reset the pose to a relocation proof's (dropping its correlation with the map)."""
        self.ekf.reset_pose(res.pose, res.pose_cov)
        if self.slip is not None:
            self.slip.reset()
        if self.candidates is not None:
            self.candidates.clear()  # placed from the pose the proof replaced

    # ------------------------------------------------------------------ map maintenance
    def _after_update(self, assoc, z, attrs):
        """Bar filters, freshness and misses of the features this scan paired."""
        paired = (assoc >= 0).nonzero()[0]
        if len(paired) == 0:
            return
        idx = assoc[paired]
        self.table.bars.update(idx, *self._world_bars(attrs[paired]))
        self.table.memory.observed(idx, self.t)
        self.table.misses[idx] = 0

    def _world_bars(self, attrs):
        """Observed bars (k, 2) [angle relative to the heading, length] as world observations of
        the bar filters: (angle, its variance, length, its variance). The heading's variance is
        added to the angle's (``bars.py``)."""
        s = self.sensor
        return (wrap_half(attrs[:, 0] + self.ekf.x[2]), s.sigma_bar_angle**2 + self.ekf.P[2, 2], attrs[:, 1],
                s.sigma_bar_length**2)

    def _remove(self, idx):
        """Remove features ``idx`` from the filter and the table; returns (handles, index remap)."""
        self.ekf.remove_features(np.asarray(idx, dtype=np.intp))
        return self.table.remove(idx)

    def _finish(self, z, attrs, R, scan: ScanAssociation, known_ids) -> StepReport:
        """Update with a trusted scan, then merge duplicates, drop clutter, keep or promote
        candidates (``map_maintenance``), forget and add new features."""
        assoc = scan.assoc
        paired = assoc >= 0
        self.noise.observe(scan.pair_d2, scan.pair_noise_share)
        if self.candidates is not None:
            ambiguous, distinct = map_maintenance.ambiguous_observations(scan, self.n_features)
        nis, n_paired = self._update(z, attrs, R, scan)
        if self.merger is not None:
            assoc, self._merged = map_maintenance.merge_duplicates(self.merger, self.ekf, self.table, self.sensor,
                                                                   assoc, scan.near, z, R, self._r_scale)
        assoc, n_rejected = self._drop_clutter(assoc, paired, count_misses=not scan.refused)
        new = ~paired & scan.may_be_new
        if self.candidates is not None:
            new = map_maintenance.sight_candidates(self.candidates, self.config.candidates, self.ekf, self.sensor, z, R,
                                                   assoc, new, ambiguous, distinct, self.t, self._pair_gate,
                                                   self._new_sightings())
        return self._add_new_features(z, attrs, R, assoc, new, known_ids, nis, n_rejected, n_paired)

    def _new_sightings(self) -> int:
        """Sightings a new feature needs: ``CandidateConfig.new_sightings``, or 2 while the
        sensor's clutter is more than ``clutter_share`` of the detections per scan."""
        c = self.config.candidates
        share = c.clutter_share
        if share is not None and c.new_sightings < 2 and self.sensor.clutter_rate > share * self._scan_size:
            return 2
        return c.new_sightings

    def _update(self, z, attrs, R, scan: ScanAssociation) -> tuple[float, int]:
        """The batch update with the scan's pairings, and what the slip monitor learns from it.
        Returns (NIS, pairings)."""
        assoc, pred, prepared = scan.assoc, scan.predicted, scan.prepared
        paired = assoc >= 0
        idx = assoc[paired]
        if prepared is None and len(idx):
            prepared = self.ekf.prepare_update(idx, z[paired], sensor_noise.rows(R, paired),
                                               None if pred is None else (pred[0][idx], pred[1][idx], pred[2][idx]))
        nis = self.ekf.update(idx, z[paired], sensor_noise.rows(R, paired), prepared=prepared)
        self._after_update(assoc, z, attrs)
        n_paired = np.count_nonzero(paired)
        if n_paired >= 2 and self.slip is not None and self._motion is not None:
            prior, predicted = self._motion
            w = predicted[:2] - prior[:2]
            d = math.hypot(w[0], w[1])
            if d >= self.config.slip.min_travel:
                along = prepared.pose_offset_along(w / d)
                if along is not None:
                    self.slip.observe(d, *along)
        return nis, n_paired

    def _drop_clutter(self, assoc, paired, count_misses: bool = True) -> tuple[np.ndarray, int]:
        """Clutter that became a feature is never seen again: drop tentative (once-seen) features
        that were in view but unmatched too often, or not seen again for too long. Marginalising a
        once-seen feature leaves the rest unchanged. ``count_misses`` False: the scan's pairings
        were refused (``ScanAssociation.refused``), so an unmatched feature is no miss. Returns
        (remapped assoc, features dropped)."""
        c = self.config
        table = self.table
        tentative = table.memory.n_seen == 1  # misses only ever decide about these
        if c.association == "known" or not np.count_nonzero(tentative):
            return assoc, 0
        hit = np.zeros(self.n_features, bool)
        hit[assoc[paired]] = True
        if count_misses:
            table.misses[features_in_view(self.ekf, self.sensor) & ~hit & tentative] += 1
        stale = (table.misses >= c.clutter.max_misses) | (self.t - table.memory.last_seen > c.clutter.max_age)
        bad = (tentative & stale).nonzero()[0]
        if len(bad) == 0:
            return assoc, 0
        _, remap = self._remove(bad)
        return np.where(paired, remap[np.maximum(assoc, 0)], -1), len(bad)

    def _add_new_features(self, z, attrs, R, assoc, candidates, known_ids, nis, n_rejected, n_paired) -> StepReport:
        """Initialise features from the ``candidates`` observations, nearest first (best
        conditioned), forgetting (and archiving) stale ones to make room at the memory limit."""
        c = self.config
        m = len(z)
        new_obs = candidates.nonzero()[0]
        new_obs = new_obs[z[new_obs, 0].argsort(kind="stable")]
        forgotten = np.zeros(0, dtype=np.int64)
        new_mask = np.zeros(m, bool)
        created = None
        if len(new_obs):
            forget, n_admit = self.table.memory.admit(len(new_obs), self.t, protect=assoc[assoc >= 0])
            if len(forget):
                self.relocation.archive_features(self.ekf.feature_means[forget], self.ekf.feature_covs(forget),
                                                 self.table.bars.rows(forget))
                forgotten, remap = self._remove(forget)
                assoc = np.where(assoc >= 0, remap[np.maximum(assoc, 0)], -1)
            new_obs = new_obs[:n_admit]
            if len(new_obs):
                bars = self._world_bars(attrs[new_obs])
                created = np.full(m, -1, dtype=np.intp)
                created[new_obs] = self.ekf.add_features(z[new_obs], sensor_noise.rows(R, new_obs))
                # Ground-truth ids are kept only for the known-id baseline, never used otherwise.
                true_ids = known_ids[new_obs] if c.association == "known" else np.full(len(new_obs), -1)
                self.table.add(*bars, true_ids, self.t, self.rng, self._r_scale)
                new_mask[new_obs] = True
        return self._report(assoc, new_mask, nis=nis, forgotten=forgotten, n_rejected=n_rejected, created=created,
                            n_paired=n_paired)

    # ------------------------------------------------------------------ reporting
    def _report(self, assoc, new_mask, relocalized=False, lost=None, kidnap_suspected=False, nis=0.0,
                forgotten=None, n_rejected=0, created=None, n_paired=None) -> StepReport:
        ekf, table = self.ekf, self.table
        handles = table.handles
        assoc = np.asarray(assoc, dtype=np.intp)
        obs_h = np.where(assoc >= 0, handles[np.maximum(assoc, 0)] if len(handles) else -1, -1)
        if created is not None:
            obs_h = np.where(created >= 0, handles[np.maximum(created, 0)], obs_h)
        forgotten = np.zeros(0, dtype=np.int64) if forgotten is None else np.asarray(forgotten, dtype=np.int64)
        return StepReport(
            pose=ekf.pose.copy(), pose_cov=ekf.pose_cov.copy(), feature_means=ekf.feature_means.copy(),
            feature_covs=ekf.feature_covs(), feature_bars=table.bars.as_array(), feature_handles=handles.copy(),
            feature_confirmed=table.memory.n_seen >= 2,
            associations=assoc, new_feature=np.asarray(new_mask, bool), observation_handles=obs_h.astype(np.int64),
            relocalized=bool(relocalized), lost=bool(self.lost if lost is None else lost),
            kidnap_suspected=bool(kidnap_suspected), n_forgotten=len(forgotten), forgotten_handles=forgotten,
            n_rejected=int(n_rejected), nis=float(nis),
            n_paired=int(np.count_nonzero(assoc >= 0) if n_paired is None else n_paired),
            n_candidates=0 if self.candidates is None else len(self.candidates), n_merged=self._merged)


_NO_CONTACT = np.zeros((0, 2))
# Time constant (scans) of the exponential running mean of the scan size; before that many
# scans it is their cumulative mean.
_SCAN_SIZE_MEMORY = 200


# What a heading split (``FeatureSLAM._split_heading``) makes of a scan.
_COLLAPSED, _HOLD, _UNPAIRED = "collapsed", "hold", "unpaired"


def _unpaired(scan: ScanAssociation) -> ScanAssociation:
    """``scan`` with its pairings undone, for a heading too uncertain for one linearisation
    whose split found no pairing likelier than none: a pairing the association finds at the
    prior mean then rests on a gate as wide as the heading SD (a lone sighting fits somewhere
    along its arc), and its linearised update would collapse the heading on it. The observations
    it had paired become candidates (``between_gates``, with ``CandidateConfig`` enabled; else
    they are dropped); those beyond every gate start features as usual. The scan is marked
    ``refused``: it says nothing of which features it saw (no misses, no kidnap evidence)."""
    paired = scan.assoc >= 0
    between = None if scan.between_gates is None else scan.between_gates | paired
    return scan._replace(assoc=np.full(len(paired), -1, dtype=np.intp), prepared=None, between_gates=between,
                         pair_d2=np.zeros(0), pair_noise_share=np.zeros(0), refused=True)


def _checked_contacts(contacts):
    """The bumper's contact directions as a finite (k, 2) array, or None."""
    if contacts is None:
        return None
    contacts = floats("contacts", contacts)
    if contacts.size == 0:
        return _NO_CONTACT
    if contacts.ndim != 2 or contacts.shape[1] != 2 or not np.isfinite(contacts).all():
        raise ValueError(f"contacts must be finite unit vectors of shape (k, 2), got shape {contacts.shape}")
    if np.abs(np.hypot(contacts[:, 0], contacts[:, 1]) - 1.0).max() > 1e-6:
        raise ValueError("contacts must be unit vectors (the directions into the walls)")
    return contacts


def _checked_rng(rng) -> np.random.Generator:
    """``rng`` if it is a ``numpy.random.Generator``, else a ``TypeError``."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), got {type(rng).__name__}")
    return rng


_RANGE_SD_BELOW_ZERO = 5.0


def _checked_inputs(u, Q, z, attrs, R, known_ids, association: str):
    """``FeatureSLAM.step``'s inputs as float arrays of their documented shapes (an empty scan may
    come as any empty array), or a ``ValueError`` naming the one that is wrong: shapes, values
    that are not finite or beyond ``MAX_MAGNITUDE``, a ``Q`` that is not symmetric positive
    semi-definite, ranges more than 5 range SDs below zero."""
    u, Q, z = floats("u", u), floats("Q", Q), floats("z", z)
    if z.size == 0:
        z = z.reshape(0, 2)
    m = len(z) if z.ndim else 0
    # Point landmarks: no bar, which the unary test and the bar filters read as a zero-length bar
    # (no angle, a length that always matches).
    attrs = np.zeros((m, 2)) if attrs is None else floats("attrs", attrs)
    if attrs.size == 0 and m == 0:
        attrs = attrs.reshape(0, 2)
    if u.shape != (3,) or Q.shape != (3, 3) or z.shape != (m, 2) or attrs.shape != (m, 2):
        for name, value, shape in (("u", u, (3,)), ("Q", Q, (3, 3)), ("z", z, (m, 2)), ("attrs", attrs, (m, 2))):
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
    values = np.concatenate((u, Q, z, attrs), axis=None)
    if not np.isfinite(values).all():
        raise ValueError("u, Q, z and attrs must be finite")
    if np.abs(values).max() > MAX_MAGNITUDE:
        raise ValueError(f"u, Q, z and attrs must lie within {MAX_MAGNITUDE:g} (metres, radians)")
    Q = symmetric_psd3("Q", Q)
    R = sensor_noise.checked(R, m)
    # A noisy range near zero may come out below it; one far below is no range at all (it would
    # map the landmark behind the robot).
    if m and (z[:, 0] + _RANGE_SD_BELOW_ZERO * (math.sqrt(R[0, 0]) if R.ndim == 2 else np.sqrt(R[:, 0, 0]))).min() < 0.0:
        raise ValueError(f"z ranges must not lie more than {_RANGE_SD_BELOW_ZERO:g} range SDs of R below zero")
    if known_ids is not None:
        known_ids = checked_ids("known_ids", known_ids, m)
    elif association == "known":
        raise ValueError("association='known' needs known_ids (the simulator's feature ids, -1 for clutter)")
    return u, Q, z, attrs, R, known_ids


def _submap_config(c: FeatureSLAMConfig) -> FeatureSLAMConfig:
    """The configuration of the map built while lost: the filter's, with no relocation (nor kidnap
    detection) of its own."""
    return dataclasses.replace(c, relocation=dataclasses.replace(c.relocation, enabled=False, submap=False))
