"""Configuration of the feature CML filter: one frozen, validated dataclass per concern (and the
choice tuples of the SLAM modes).

``FeatureSLAMConfig`` groups them: the sensor the filter assumes (``SensorModel``), the
association gates (``GateConfig``), clutter removal (``ClutterConfig``), delayed initialisation
(``CandidateConfig``), duplicate merging (``MergeConfig``), feature memory
(``MemoryConfig``, first paper sec. IV), kidnap detection (``KidnapConfig``), guess-and-proof
relocation (``RelocationConfig``, sec. III-C), wheel slip (``SlipConfig``) and the learnt scale
of the sensor noise (``NoiseAdaptationConfig``). Every group can be
given as an instance or as a dict of its fields; a bad value raises ``ValueError`` naming the
field and what is allowed.

The defaults are the values the environment runs with (``ScoutSLAM-v0``'s defaults) and the
values the experiments in ``docs/results.md`` were measured with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from slam_gym.validation import choice, component, flag, integer, number, optional_integer, std_triple

ASSOCIATIONS = ("jcbb", "nn", "known")
# The pose-graph estimators of the appearance SLAM (second paper): ``slam_gym.posegraph.optimize``'s
# methods (its ``METHODS`` table holds the same names; ``tests/test_package_structure.py`` checks it).
ESTIMATORS = ("batch", "iekf", "spring")


@dataclass(frozen=True)
class SensorModel:
    """The feature sensor the filter assumes (first paper sec. II: range, bearing and a bar).

    The defaults are those of the simulated sensor's defaults (``FeatureSensorConfig()`` with
    distinct features); the environment derives the model from its own sensor unless a
    ``FeatureSLAMConfig.sensor`` is given.

    Parameters
    ----------
    sigma_bar_angle : SD (rad) of the observed bar angle.
    sigma_bar_length : SD (m) of the observed bar length. Both lie in [1e-9, 1e6]: squared, a
        smaller one underflows the unary test to 0 / 0 and a far larger one overflows.
    bar_min_length : bars shorter than this (m) carry no usable angle (corners): the unary test
        then uses the length alone.
    max_range : sensor range (m); the filter expects to see mapped features within 0.9 of it.
    fov : field of view (rad), centred on the heading.
    clutter_rate : expected spurious detections per scan, spread uniformly over range and bearing
        (the simulated sensor's model); it decides which pairings chance explains as well
        (``GateConfig.chance_limit``) and when new features wait for a second sighting
        (``CandidateConfig.clutter_share``).
    """

    sigma_bar_angle: float = math.radians(3.0)
    sigma_bar_length: float = 0.02
    bar_min_length: float = 0.05
    max_range: float = 3.0
    fov: float = 2.0 * math.pi
    clutter_rate: float = 0.1

    def __post_init__(self) -> None:
        number("sensor.clutter_rate", self.clutter_rate, 0.0)
        number("sensor.sigma_bar_angle", self.sigma_bar_angle, 1e-9, 1e6)
        number("sensor.sigma_bar_length", self.sigma_bar_length, 1e-9, 1e6)
        number("sensor.bar_min_length", self.bar_min_length, 0.0)
        number("sensor.max_range", self.max_range, 0.0, low_open=True)
        number("sensor.fov", self.fov, 0.0, 2.0 * math.pi, low_open=True)


@dataclass(frozen=True)
class GateConfig:
    """Chi-square gates of data association (Neira & Tardos 2001).

    Parameters
    ----------
    individual_confidence : confidence of the unary (bar) and individual-compatibility gates.
    joint_confidence : confidence of the joint-compatibility gate of JCBB.
    new_feature_confidence : an unpaired observation starts a feature only beyond this
        individual gate of every mapped feature; between the two gates it is ambiguous, which
        keeps the tail of the individual gate from duplicating features: it is kept as a
        candidate (``CandidateConfig``) if no individual gate holds it, else dropped.
    ambiguity_margin : a pairing that another mapped feature, another unpaired observation, or
        an exchange with another pairing explains within this chi-square distance is left out
        (``association.drop_ambiguous``: twin corners of a door jamb, a spurious detection beside
        a landmark), with JCBB and with nearest neighbour. None keeps every pairing.
    max_nodes : JCBB search nodes per scan; bounds the worst case, the result is then the best
        hypothesis found.
    chance_limit : a scan's pairings are refused (all of them left unpaired) when the sensor's
        clutter (``SensorModel.clutter_rate``, spread uniformly over range and bearing) would put
        more than this many detections inside their joint gate (``association.chance_fits``).
        That is a lone pairing in the wide gate of an uncertain pose: through a narrow camera a
        chance detection would fit it as well, and pairing it would set the heading from noise.
        Two or more jointly compatible pairings rarely come by chance. The density is the clutter
        rate over max_range x fov; the gate is not clipped to the field of view and the bar test is
        left out, both of which count more chance fits than there are. A refused scan is no
        evidence of a kidnap (it says nothing of which features it saw). Known ids
        (``association="known"``) are never refused. None: never refused.
    new_detection_odds : the chance test weighs each observation by whether the previous scan
        saw it where the odometry puts it (``persistence``): a detection seen then is clutter only
        if a spurious one fell into that small gate, one not seen then is taken as this many
        times likelier clutter than the sensor's density says (of a landmark's detections, about
        one in this many follows a scan that missed it: it entered the view, or was not
        detected). None: every observation gets the sensor's density.
    split_heading_sd : a heading SD (rad) beyond which a scan is associated at a split of the
        prior into components along the heading, each with half this SD (``heading_split``: one
        or two sightings under a heading that uncertain have a curved posterior that one
        linearisation gets wrong); the dominant pairing hypothesis (``split_dominance`` of the
        posterior weight, with at least two pairings) collapses the prior to its posterior over
        all the components for the ordinary association; a scan whose most likely hypothesis
        pairs observations but does not dominate neither updates nor maps (a lone sighting cannot tell the heading
        from the position along its arc, so a sensor that never sees two mapped features in one
        scan dead-reckons while its heading SD is past this), and one whose most likely
        hypothesis pairs nothing maps what it sees but pairs nothing (its observations that the
        ordinary association would pair become candidates). Not with ``association="known"`` (ids need no
        search). From 0.05 (a scan costs one association per component, up to
        2 pi / ``split_heading_sd`` of them) to pi; None: never.
    split_dominance : that share, in (0.5, 1).
    """

    individual_confidence: float = 0.99
    joint_confidence: float = 0.95
    new_feature_confidence: float = 0.99999
    ambiguity_margin: float | None = 4.0
    max_nodes: int = 5_000
    chance_limit: float | None = 0.02
    new_detection_odds: float | None = 10.0
    split_heading_sd: float | None = 0.25
    split_dominance: float = 0.9

    def __post_init__(self) -> None:
        for name in ("individual_confidence", "joint_confidence", "new_feature_confidence"):
            number(f"gates.{name}", getattr(self, name), 0.0, 1.0, low_open=True, high_open=True)
        if self.ambiguity_margin is not None:
            number("gates.ambiguity_margin", self.ambiguity_margin, 0.0, low_open=True)
        integer("gates.max_nodes", self.max_nodes, 1)
        if self.chance_limit is not None:
            number("gates.chance_limit", self.chance_limit, 0.0, low_open=True)
        if self.new_detection_odds is not None:
            number("gates.new_detection_odds", self.new_detection_odds, 1.0)
        if self.split_heading_sd is not None:
            # at least 0.05: one association per component, up to 2 pi / split_heading_sd of them
            number("gates.split_heading_sd", self.split_heading_sd, 0.05, math.pi)
        number("gates.split_dominance", self.split_dominance, 0.5, 1.0, low_open=True, high_open=True)


@dataclass(frozen=True)
class ClutterConfig:
    """Removal of features born from clutter: a feature seen once is *tentative* and is removed
    (not "forgotten") when it misses ``max_misses`` scans that should have seen it, or is not seen
    again within ``max_age`` steps. Not applied with ``association="known"``."""

    max_misses: int = 3
    max_age: int = 30

    def __post_init__(self) -> None:
        integer("clutter.max_misses", self.max_misses, 1)
        integer("clutter.max_age", self.max_age, 1)


@dataclass(frozen=True)
class CandidateConfig:
    """Delayed initialisation of the observations that can be neither paired nor initialised
    (``candidates.CandidateList``): an observation outside every individual gate but inside the
    new-feature gate of some mapped feature (``GateConfig``) cannot be paired, and starting a
    feature from it may duplicate that neighbour. It is kept as a candidate, a world point, and
    decided by later scans: re-seen at one place in ``sightings`` scans that each paired every
    mapped feature it falls beside with another observation (so it is not that feature) it
    starts a feature (a landmark the map lacks beside one it holds); explained by a mapped
    feature (one the scan paired now holds it within its individual gate) it is merged into it;
    missed in ``max_misses`` scans that should have seen it (clutter), or undecided ``max_age``
    steps after its first sighting, it is dropped.

    A candidate the scans never tell from its neighbour is most likely that neighbour, seen
    where a drifted estimate does not expect it; starting a feature from it anyway
    (``persistent_sightings``) duplicates the neighbour, and through a narrow sensor one such
    feature can tear the map apart (``benchmarks/cml_stress.py --variant
    persistent='{"candidates": {"persistent_sightings": 10}}'``), so it is off by default.
    Delaying every new feature (``new_sightings`` 2) keeps clutter out of the map and lowers
    wrong pairings, but leaves more maps worse than better (``docs/results.md``, the ``delayed``
    variant of ``benchmarks/cml_stress.py``: 34 of its 48 JCBB cells end with a map error more
    than 10% larger, 11 smaller, most of them at fov 360), so it is done only while the sensor's
    clutter is a fair share of its detections (``clutter_share``): a narrow camera with one
    spurious detection a scan.

    Parameters
    ----------
    sightings : sightings telling a candidate from its neighbours (the first included, at least
        2) that start a feature; None: no candidates (such observations are dropped).
    persistent_sightings : sightings of any kind that start a feature; None: only telling ones.
    new_sightings : sightings an observation beyond every new-feature gate needs before it
        starts a feature (1: at once, as in the first paper; 2 or more: delayed initialisation
        of every new feature, which keeps clutter that does not come back out of the map).
    clutter_share : while the sensor's clutter (``SensorModel.clutter_rate``) is more than this
        share of the detections a scan brings (their running mean), every new feature is
        delayed as with ``new_sightings`` 2 (with candidates; ``sightings`` None keeps none): a narrow, cluttered scan (one spurious detection
        beside two landmarks) would otherwise start a feature from every clutter detection,
        which then pairs by chance with the next. None: only ``new_sightings`` decides.
    max_age : steps from its first sighting a candidate has to become a feature.
    max_misses : scans that should have seen a candidate (in view from the estimated pose) and
        did not, before it is dropped.
    capacity : most candidates kept (the oldest go first).
    """

    sightings: int | None = 3
    persistent_sightings: int | None = None
    new_sightings: int = 1
    clutter_share: float | None = 0.2
    max_age: int = 30
    max_misses: int = 3
    capacity: int = 200

    def __post_init__(self) -> None:
        optional_integer("candidates.sightings", self.sightings, 2)
        optional_integer("candidates.persistent_sightings", self.persistent_sightings, 2)
        integer("candidates.new_sightings", self.new_sightings, 1)
        if self.sightings is None and self.new_sightings > 1:
            raise ValueError("candidates.new_sightings > 1 needs candidates (candidates.sightings is None)")
        if self.clutter_share is not None:
            number("candidates.clutter_share", self.clutter_share, 0.0, low_open=True)
        integer("candidates.max_age", self.max_age, 1)
        integer("candidates.max_misses", self.max_misses, 1)
        integer("candidates.capacity", self.capacity, 1)


@dataclass(frozen=True)
class MergeConfig:
    """Merging of duplicate features (``duplicates.DuplicateMerger``): two mapped features that
    are one landmark seen twice (re-initialised after the pose drifted beyond the new-feature
    gate). The evidence is the scans: a scan in which a single observation falls near both of
    two close features (inside their new-feature gates; the association pairs it with one or
    leaves it out as ambiguous), while both are in view and the filter's joint estimate of their
    difference is consistent with zero, says they may be one; ``scans`` such scans merge them
    (the estimate is conditioned on their difference being zero and the less often seen one
    removed; the other keeps its bar). One scan pairing both with two different observations
    proves them distinct: never merged. A pair with a feature born under a learnt sensor-noise
    scale (``NoiseAdaptationConfig``) less than 1 / ``noise_growth`` of the present one is
    tested against their joint covariance plus the scan observation's scatter at the pairing
    gate (``GateConfig.individual_confidence``), since the scans of one landmark split between
    such a duplicate and its twin and hold them apart (``duplicates`` module).

    Parameters
    ----------
    scans : scans of evidence that merge two features; None: no merging.
    radius : only features closer than this (m) are compared.
    confidence : chi-square confidence (2 dof) of the test that their difference is zero.
    noise_growth : its pairs are tested at the scan's scatter once the noise scale has grown
        more than this many times since a feature's birth (>= 1; None: never). At 2, a
        sighting just beyond the new-feature gate at birth (chi-square 23.0 at 99.999%) lies
        at 11.5 under the present noise, and such births come about once in 300 sightings of a
        landmark (once in 10^5 as the gate intends); a smaller rise, such as a few windows of
        wrong pairings under ``association="nn"``, leaves the map's test as it is.
    """

    scans: int | None = 3
    radius: float = 0.3
    confidence: float = 0.95
    noise_growth: float | None = 2.0

    def __post_init__(self) -> None:
        optional_integer("merge.scans", self.scans, 1)
        number("merge.radius", self.radius, 0.0, low_open=True)
        number("merge.confidence", self.confidence, 0.0, 1.0, low_open=True, high_open=True)
        if self.noise_growth is not None:
            number("merge.noise_growth", self.noise_growth, 1.0)


@dataclass(frozen=True)
class MemoryConfig:
    """Feature memory with freshness functions and a cap (first paper sec. IV; ``memory.py``).

    Parameters
    ----------
    limit : most features the map holds (None: unlimited); never exceeded.
    freshness_probability : chance that a new feature gets a freshness function (the paper's p);
        the others are permanent.
    tau : decay time constant (steps) of a feature seen on one visit.
    reinforcement : growth of the time constant per further visit:
        tau * (1 + reinforcement * (visits - 1)).
    threshold : freshness below which a feature may be forgotten (only at the limit).
    visit_gap : scans unseen before a re-observation counts as a new visit.
    """

    limit: int | None = None
    freshness_probability: float = 0.5
    tau: float = 200.0
    reinforcement: float = 0.5
    threshold: float = 0.2
    visit_gap: int = 20

    def __post_init__(self) -> None:
        optional_integer("memory.limit", self.limit, 1)
        number("memory.freshness_probability", self.freshness_probability, 0.0, 1.0)
        number("memory.tau", self.tau, 0.0, low_open=True)
        number("memory.reinforcement", self.reinforcement, 0.0)
        number("memory.threshold", self.threshold, 0.0, 1.0)
        integer("memory.visit_gap", self.visit_gap, 1)


@dataclass(frozen=True)
class KidnapConfig:
    """Kidnap detection from the filter's own evidence (``kidnap.KidnapDetector``).

    Parameters
    ----------
    min_observations, min_expected : a scan is judged only with at least this many observations
        and this many confirmed features expected in view.
    max_hit_ratio : a scan pairing more than this share of the features it expects is localised,
        however improbable its misses (at a doorway the corridor's features drop out of view).
    consecutive : suspicious scans in a row that make the robot lost.
    recent_scans : a feature is expected only if it was seen within this many scans.
    alpha : binomial tail probability of so few re-detections that makes a scan suspicious.
    recovery_sigma : a suspicious scan is associated once more with this step's motion noise
        scaled to this many SD, so that one encoder reading several SD off is not taken for a
        kidnap; so is a scan that is not suspicious but missed at least half of the features it
        followed (``kidnap_evidence.followed_features``) with an observation beside one of them
        (a thin scan through a narrow camera), kept if it re-finds more of them. Both need
        ``relocation.enabled``. None: no second look.
    localised_pairings : a scan that pairs at least this many observations at the filter's own
        covariance (jointly compatible with JCBB; individually gated with "nn" and "known"), and
        whose other observations are all beyond the new-feature gate of every mapped feature, is
        localised however many expected features it misses (walking through a door hides most
        of them at once, and shows only what is new); such a scan is not counted in the learned
        re-detection rate. While
        lost, and while the pose SD is within ``RelocationConfig.proof_pose_std``, such a scan
        at the dead-reckoned pose ends the loss without relocation and maps what it sees (a
        part of a room the frozen map does not hold leaves too few pairings for a relocation
        proof's inlier share). None: the share ``max_hit_ratio`` alone decides.
    evidence_threshold : scans with fewer than ``min_observations`` observations or
        ``min_expected`` expected features accumulate their evidence (a CUSUM of the
        log-likelihood ratio of ``lost_rate`` against the learned re-detection rate,
        ``kidnap.KidnapDetector``); a scan is suspicious while it is at least this. None (the
        default): such scans are never suspicious. Through a 68-degree camera this evidence
        does not yet tell a kidnap from a filter drifting on its own: at 9 it finds 4 of the 12
        kidnaps of ``benchmarks/cml_stress.py`` within 30 steps (the defaults 8) and
        declares 45 losses, with 7 relocations, in its 144 episodes without a kidnap
        (``docs/results.md``, the ``thin_evidence`` variant).
    lost_rate : the share of expected features a lost robot re-finds by chance (below 0.2, the
        floor of the learned re-detection rate).
    watch_scans : after a thin scan (as above) that pairs none of its observations though
        features were followed, the scans of the next this many steps are proved merged against
        the map as it was then, while the filter goes on as usual; a proof away from the
        filter's pose relocates it (``thin_watch``). Needs ``relocation.enabled``. None: no watch.
    watch_support, watch_inlier_fraction : the jointly compatible pairings such a proof needs
        (the watch proves the scans once they hold this many distinct points), and their share
        of the points; the proof also meets ``relocation.min_support`` and
        ``min_inlier_fraction``, so these bind only above them (the defaults are). A few
        points through a narrow camera fit a look-alike place of a regular building as well, and
        a wide scan in a place the map has forgotten fits one with part of its points; a robot
        set down in a mapped place sees mostly mapped features.
    watch_misses : misses, in one watch, of the features followed when it began (seen at least
        ``thin_watch.FOLLOWED_SEEN`` times; a miss: predicted well inside the view, unpaired, and no
        unpaired observation inside its new-feature gate; ``thin_watch``) that lose track: the
        features mapped since the watch began are removed (placed from the wrong pose), the map
        is frozen, and the watch goes on proving its scans for the relocation. None: the
        misses are not counted. At 10, 9 of the 12 kidnaps of ``benchmarks/cml_stress.py``
        (68-degree camera) are found within 30 steps, against 2 without the misses, with no
        loss in its 144 episodes without a kidnap under JCBB (under NN one, of a filter gone
        0.8 m and 0.8 rad off, relocated) (``docs/results.md``, the ``no_misses`` variant). No
        effect with ``association="known"`` (which has no new-feature gates to tell a miss by),
        nor through a sensor that sees all around (``ThinScanWatch.count_misses``).
    """

    min_observations: int = 3
    min_expected: int = 3
    max_hit_ratio: float = 0.45
    consecutive: int = 3
    recent_scans: int = 5
    alpha: float = 0.01
    recovery_sigma: float | None = 4.0
    localised_pairings: int | None = 4
    evidence_threshold: float | None = None
    lost_rate: float = 0.1
    watch_scans: int | None = 60
    watch_support: int = 6
    watch_inlier_fraction: float = 0.8
    watch_misses: int | None = 10

    def __post_init__(self) -> None:
        integer("kidnap.min_observations", self.min_observations, 1)
        integer("kidnap.min_expected", self.min_expected, 1)
        number("kidnap.max_hit_ratio", self.max_hit_ratio, 0.0, 1.0)
        integer("kidnap.consecutive", self.consecutive, 1)
        integer("kidnap.recent_scans", self.recent_scans, 1)
        number("kidnap.alpha", self.alpha, 0.0, 1.0, low_open=True, high_open=True)
        if self.recovery_sigma is not None:
            number("kidnap.recovery_sigma", self.recovery_sigma, 1.0, low_open=True)
        if self.localised_pairings is not None:
            integer("kidnap.localised_pairings", self.localised_pairings, 2)
        if self.evidence_threshold is not None:
            number("kidnap.evidence_threshold", self.evidence_threshold, 0.0, low_open=True)
        # below the floor of the learned re-detection rate (``KidnapDetector.rate``), so that a
        # miss is always evidence of a kidnap
        number("kidnap.lost_rate", self.lost_rate, 0.0, 0.2, low_open=True, high_open=True)
        if self.watch_scans is not None:
            integer("kidnap.watch_scans", self.watch_scans, 1)
        integer("kidnap.watch_support", self.watch_support, 2)
        number("kidnap.watch_inlier_fraction", self.watch_inlier_fraction, 0.0, 1.0)
        if self.watch_misses is not None:
            integer("kidnap.watch_misses", self.watch_misses, 1)


@dataclass(frozen=True)
class RelocationConfig:
    """Guess-and-proof relocation (first paper sec. III-C; ``relocation.relocate``).

    Parameters
    ----------
    enabled : kidnap detection and relocation (False: the filter never declares itself lost and
        pairs every scan it can).
    sample_size : p, observations in the guess subset.
    max_pairs : observation pairs turned into hypotheses per attempt.
    max_hypotheses : hypotheses scored at most per attempt (a random subset beyond).
    min_pair_distance : closer observation pairs (m) give a badly conditioned heading.
    min_support, min_inlier_fraction : a proof needs this many jointly compatible pairings and
        this share of the observations.
    ambiguity_margin : pairings the best proof needs beyond the best one elsewhere.
    n_refine : best cheaply scored hypotheses refitted and re-scored.
    n_proofs : best distinct refined hypotheses proved by JCBB.
    pose_std : SD (x, y, theta) of the pose the filter restarts with after a relocation.
    proof_pose_std : SD of a hypothesis under proof (a least-squares fit to several pairings).
    confidence : confidence of the gates of the guess and the proof.
    max_nodes : JCBB search nodes per proof.
    scans : relocation proves hypotheses on the last few held-back scans merged by odometry (1:
        the current scan only, as in the paper): a small robot's scan holds few features.
    merge_radius : points of different scans closer than this (m) are one feature.
    archive : forgotten features kept (positions, marginal covariances, bars; not in the
        filter's state) for relocation only, so that a forgotten look-alike place is refused
        instead of matched; None or 0: the live map alone.
    archive_std : SD (m) added to each archived position: forgotten estimates stop being
        corrected while the live map still is.
    submap : while lost, a second filter maps what the robot sees from the pose of the loss,
        and its features seen twice (the ``lost_submap.MAX_POINTS`` last seen) are proved as one
        scan when the held scans fail (``lost_submap``: a narrow camera passes one or two
        features a scan, too few for a proof however long it drives); not with
        ``association="known"``. False: the held scans only.
    """

    enabled: bool = True
    sample_size: int = 6
    max_pairs: int = 10
    max_hypotheses: int = 3000
    min_pair_distance: float = 0.3
    min_support: int = 5
    min_inlier_fraction: float = 0.6
    ambiguity_margin: int = 3
    n_refine: int = 48
    n_proofs: int = 6
    pose_std: tuple = (0.3, 0.3, 0.15)
    proof_pose_std: tuple = (0.1, 0.1, 0.05)
    confidence: float = 0.95
    max_nodes: int = 5_000
    scans: int = 5
    merge_radius: float = 0.15
    archive: int | None = 500
    archive_std: float = 0.1
    submap: bool = True

    def __post_init__(self) -> None:
        flag("relocation.enabled", self.enabled)
        integer("relocation.sample_size", self.sample_size, 2)
        integer("relocation.max_pairs", self.max_pairs, 1)
        integer("relocation.max_hypotheses", self.max_hypotheses, 1)
        number("relocation.min_pair_distance", self.min_pair_distance, 0.0)
        integer("relocation.min_support", self.min_support, 2)
        number("relocation.min_inlier_fraction", self.min_inlier_fraction, 0.0, 1.0)
        integer("relocation.ambiguity_margin", self.ambiguity_margin, 1)
        integer("relocation.n_refine", self.n_refine, 1)
        integer("relocation.n_proofs", self.n_proofs, 1)
        object.__setattr__(self, "pose_std", std_triple("relocation.pose_std", self.pose_std, positive=True))
        object.__setattr__(self, "proof_pose_std", std_triple("relocation.proof_pose_std", self.proof_pose_std, positive=True))
        number("relocation.confidence", self.confidence, 0.0, 1.0, low_open=True, high_open=True)
        integer("relocation.max_nodes", self.max_nodes, 1)
        integer("relocation.scans", self.scans, 1)
        number("relocation.merge_radius", self.merge_radius, 0.0)
        if self.archive is not None:
            integer("relocation.archive", self.archive, 0)
        number("relocation.archive_std", self.archive_std, 0.0)
        flag("relocation.submap", self.submap)


@dataclass(frozen=True)
class SlipConfig:
    """Wheel slip, which neither paper models (``slip.py``).

    Parameters
    ----------
    gain : the slip monitor's along-track noise SD is gain * excess share * travel; None: no
        monitor (the encoders are trusted as they are).
    smoothing : weight of the newest step in the monitor's running sums.
    min_travel : steps shorter than this (m) say too little about slip to be counted.
    dead_zone : share (beyond two standard errors) below which the encoders are trusted.
    bump_share : the bumper model. With the bumper's contact directions (``FeatureSLAM.step``
        ``contacts``) a step in contact loses its travel into the walls and gets noise
        bump_share * (travel removed + bump_lever * (|turn| + misalignment)) in translation and
        bump_turn_share * (|turn| + misalignment) in heading (``slip.contact_increment``); with
        only the ``bumped`` flag, translation SD bump_share * (travel + bump_lever * |turn|) and
        heading SD bump_turn_share * |turn| (``slip.bumped_covariance``). None: the bumper is
        ignored.
    bump_lever : lever (m, the footprint's radius) of a turn against a wall. The two shares and
        the lever are at most 10 (an SD ten times the step is no model of a wall).
    bump_turn_share : the heading's share of the bumper model; None: ``bump_share``. The default
        0.1 fits the simulated Scout, whose solver backs the body off a wall rather than stop its
        turn: in contact its odometry's heading error is about the encoders' own (mean squared
        error over the encoder variance 0.98 on the 427 contact steps of
        ``tests/test_slam_slip.py::test_the_simulated_scout_keeps_its_turn_in_wall_contact_within_the_default_heading_noise``,
        which requires below 2; at most 0.057 rad over the 1534 contact steps of the stress
        benchmark's office wall-pusher episodes), and 0.1 of a step's turn and misalignment is
        several times that. A wider heading noise is
        no safer: every step in contact would widen the gates, and in a narrow, cluttered scan
        chance detections then fit them. 1.0 treats the turn of a step in contact as unknown (a
        robot that does turn flush with walls).
    """

    gain: float | None = 3.0
    smoothing: float = 0.3
    min_travel: float = 0.002
    dead_zone: float = 0.2
    bump_share: float | None = 1.0
    bump_lever: float = 0.06
    bump_turn_share: float | None = 0.1

    def __post_init__(self) -> None:
        if self.gain is not None:
            number("slip.gain", self.gain, 0.0, low_open=True)
        number("slip.smoothing", self.smoothing, 0.0, 1.0, low_open=True)
        number("slip.min_travel", self.min_travel, 0.0, low_open=True)
        number("slip.dead_zone", self.dead_zone, 0.0, 1.0, high_open=True)
        if self.bump_share is not None:
            number("slip.bump_share", self.bump_share, 0.0, 10.0, low_open=True)
        number("slip.bump_lever", self.bump_lever, 0.0, 10.0)
        if self.bump_turn_share is not None:
            number("slip.bump_turn_share", self.bump_turn_share, 0.0, 10.0)


@dataclass(frozen=True)
class NoiseAdaptationConfig:
    """Learning the scale of the sensor noise the filter is given (``noise_adaptation.py``).

    A filter told a sensor noise smaller than the real one fails its gates on good pairings and
    maps the same landmark again and again; told a larger one, it only gates loosely. The
    filter therefore scales the given ``R`` by a factor it estimates from its own pairings
    (covariance matching on the median normalised innovation), never below 1.

    Parameters
    ----------
    window : pairings per estimate (counted ones; with ``relative_share`` every pairing, of which
        those at or above the window's cutoff, at least half, are used); None: ``R`` is used as
        given.
    trigger : the factor changes only when two estimates in a row say the innovation covariance
        is off by at least this ratio up or down: a matched filter keeps the ``R`` it is given
        but for short spells (a wall contact, a slip the motion model misses).
    max_scale : the largest factor (in variance).
    min_noise_share : only pairings whose innovation covariance holds enough sensor noise
        (det(lambda R) / det(S) at least this) are counted: where the pose or the feature is
        uncertain (after a bump, a new feature), the distances say little about ``R``. The share
        falls with the very error being learnt: told half the sensor's SD, in the first 400 steps
        of a wall-pusher episode in the office (fov 360, 30 deg/s) 80% of the pairings have
        shares of 0.15-0.24 (0.48-0.55 told the right noise) and none reaches 0.25, and with a
        cutoff of 0.25 the scale stays 1 for the whole episode. Where the shares stay below the
        cutoff (a sensor far more precise than the odometry, or told a quarter of its SD), the
        scale does not move; see ``relative_share``.
    relative_share : None (the default): the cutoff is ``min_noise_share``. A number in (0, 1]:
        every ``window`` pairings, whatever their share, set their own cutoff, ``min(min_noise_share,
        relative_share x their median share)``, so that only the pairings far more
        pose-dominated than the window's typical one are left out, whatever the typical share:
        for a sensor far more precise than the odometry, whose shares stay under
        ``min_noise_share`` even told the right noise. The price: innovations the pose model
        under-predicts (a wall contact, a linearisation under a wide heading) weigh on the scale
        too. In the synthetic loop of ``tests/test_slam_noise_adaptation.py`` with the noisier
        odometry, told the right noise, at 0.5, world seeds 0 and 1 keep a scale of 1 and seed 2
        ends at 2.0.
    """

    window: int | None = 50
    trigger: float = 1.5
    max_scale: float = 16.0
    min_noise_share: float = 0.1
    relative_share: float | None = None

    def __post_init__(self) -> None:
        optional_integer("noise.window", self.window, 5)
        number("noise.min_noise_share", self.min_noise_share, 0.0, 1.0, high_open=True)
        number("noise.trigger", self.trigger, 1.0, low_open=True)
        number("noise.max_scale", self.max_scale, 1.0)
        if self.relative_share is not None:
            number("noise.relative_share", self.relative_share, 0.0, 1.0, low_open=True)


def overlay_settings(base: dict, changes: dict) -> dict:
    """``base`` settings (a ``FeatureSLAMConfig.from_dict`` dict) with ``changes`` laid over them
    group by group: ``{"sensor": {"max_range": 4}}`` changes that one field of ``base``'s sensor
    model and keeps the others."""
    out = dict(base)
    for key, value in changes.items():
        inner = out.get(key)
        out[key] = overlay_settings(inner, value) if isinstance(value, dict) and isinstance(inner, dict) else value
    return out


_GROUPS = {
    "sensor": SensorModel,
    "gates": GateConfig,
    "clutter": ClutterConfig,
    "candidates": CandidateConfig,
    "merge": MergeConfig,
    "memory": MemoryConfig,
    "kidnap": KidnapConfig,
    "relocation": RelocationConfig,
    "slip": SlipConfig,
    "noise": NoiseAdaptationConfig,
}


@dataclass(frozen=True)
class FeatureSLAMConfig:
    """Configuration of the feature CML filter (``FeatureSLAM``).

    Parameters
    ----------
    association : "jcbb" (joint compatibility branch and bound), "nn" (nearest neighbour, each
        observation individually; both leave out the pairings ``gates.ambiguity_margin`` finds
        ambiguous) or "known" (simulator identities, the first paper's baseline).
    sensor : the sensor model the filter assumes; None: the default ``SensorModel()`` standalone,
        and in the environment the model of the simulated feature sensor.
    gates, clutter, candidates, merge, memory, kidnap, relocation, slip, noise : the groups above
        (instances or dicts).
    initial_pose_std : SD (x, y, theta) of the start pose; zeros define the map frame by it.
    first_estimate_jacobians : with ``invariant_ekf=False``, linearise at first estimates
        (FEJ-EKF, ``FeatureEKF``), which keeps the filter consistent with poor odometry; False:
        the standard EKF's latest estimates.
    joseph : Joseph-form covariance update (slower, tolerant of a suboptimal gain).
    invariant_ekf : the right-invariant EKF (``FeatureEKF``, Barrau and Bonnabel 2015; default):
        corrections applied on the group SE_{1+n}(2) and the covariance re-expressed at the
        corrected estimate, Jacobians at the latest estimates (``first_estimate_jacobians`` then
        does not apply). No linearisation point makes a rotation of the whole map look observable,
        and updates after long blind stretches stay consistent where FEJ's do not: with the wall
        pusher at ``fov_deg=68`` and 120 deg/s of encoder noise, 6 of 60 episodes miss issue 12's
        consistency target against 14 with FEJ, and the office's mean NEES over 30 episodes stays
        in its 95% band to step 2000, where FEJ's reaches 17 (``docs/results.md``, the
        ``wall_pusher_consistency`` section).

    ``FeatureSLAMConfig.from_dict`` builds one from nested dicts, rejecting unknown keys.

    For a robot other than the simulated Scout: the sensor the filter assumes is ``sensor``
    (``SensorModel``: ``fov`` and ``max_range`` decide which mapped features it expects to see,
    the bar noise the unary test, ``clutter_rate`` which pairings chance would fit and when new
    features wait for a second sighting; a ``sensor`` given in ``slam_config`` replaces the
    environment's model whole, clutter rate included); the mechanisms that serve the Scout,
    each on by default, are switched off by ``slip.bump_share=None`` (the bumper model; a robot
    that turns flush with walls wants ``slip.bump_turn_share=1.0``), ``slip.gain=None`` (the
    wheel-slip monitor), ``kidnap.recovery_sigma=None`` (the second look at a suspicious scan) and
    ``relocation.enabled=False`` (kidnap detection and relocation); ``noise.window=None`` makes
    the filter use the sensor noise exactly as given, ``gates.chance_limit=None`` takes every
    jointly compatible pairing, ``candidates.clutter_share=None`` starts new features at once.
    """

    association: str = "jcbb"
    sensor: SensorModel | None = None
    gates: GateConfig = field(default_factory=GateConfig)
    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    kidnap: KidnapConfig = field(default_factory=KidnapConfig)
    relocation: RelocationConfig = field(default_factory=RelocationConfig)
    slip: SlipConfig = field(default_factory=SlipConfig)
    noise: NoiseAdaptationConfig = field(default_factory=NoiseAdaptationConfig)
    initial_pose_std: tuple = (0.0, 0.0, 0.0)
    first_estimate_jacobians: bool = True
    joseph: bool = False
    invariant_ekf: bool = True

    def __post_init__(self) -> None:
        choice("association", self.association, ASSOCIATIONS)
        for name, cls in _GROUPS.items():
            value = getattr(self, name)
            if value is not None or name != "sensor":
                object.__setattr__(self, name, component(name, value, cls))
        object.__setattr__(self, "initial_pose_std", std_triple("initial_pose_std", self.initial_pose_std))
        flag("first_estimate_jacobians", self.first_estimate_jacobians)
        flag("joseph", self.joseph)
        flag("invariant_ekf", self.invariant_ekf)

    @classmethod
    def from_dict(cls, settings: dict) -> "FeatureSLAMConfig":
        """A configuration from a (nested) dict of fields, e.g. ``{"association": "nn",
        "memory": {"limit": 80}}``; unknown keys raise ``ValueError``."""
        return component("slam_config", settings, cls)

    @property
    def sensor_model(self) -> SensorModel:
        """``sensor``, or the default model when it is None."""
        return self.sensor if self.sensor is not None else SensorModel()
