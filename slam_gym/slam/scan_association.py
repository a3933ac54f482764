"""Pairing one scan with the filter's map (Kahn & Mazor 2002, section III-A/B): from the EKF state
to the tests of ``association`` and the search of ``jcbb``.

Individual compatibility is computed for all observation x feature pairs in one vectorised pass
(the marginal predicted covariances and closed-form 2x2 inverses); the search then only sees the
observations and features that are individually compatible with something (Neira & Tardos 2001).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from slam_gym.angles import wrap_angle

from .association import (chi2_threshold, drop_ambiguous, is_one_to_one, joint_gates,
                          known_association, log_chance_fits, mahalanobis_2d, nearest_neighbour, unary_test)
from .bars import BarMap
from .config import GateConfig, SensorModel
from .ekf import FeatureEKF, PreparedUpdate
from .jcbb import jcbb, jcbb_few_nulls
from . import sensor_noise


class ScanAssociation(NamedTuple):
    """The pairing of one scan of m observations with the n mapped features."""

    assoc: np.ndarray  # (m,) map index of the paired feature, or -1
    may_be_new: np.ndarray  # (m,) bool: beyond the new-feature gate of every mapped feature
    predicted: tuple  # (zhat (n, 2), Hr (n, 2, 3), Hf (n, 2, 2)) of every feature at the current state
    prepared: PreparedUpdate | None  # the EKF update of ``assoc`` when the joint test factorised it
    # (m,) bool: inside some feature's new-feature gate but outside every individual (and bar)
    # gate: neither pairable nor a new feature yet (``candidates``); None: no such test was made
    between_gates: np.ndarray | None = None
    near: np.ndarray | None = None  # (m, n) bool: observation inside feature's new-feature gate
    pair_d2: np.ndarray | None = None  # (k,) individual distance of each pairing, in observation order
    # (k,) det(R) / det(S) of each pairing: how much of its innovation covariance is sensor noise
    pair_noise_share: np.ndarray | None = None
    # the pairings found were refused as ones the sensor's clutter would fit as well
    # (``GateConfig.chance_limit``): the scan says nothing about which features it saw
    refused: bool = False


def associate_scan(ekf: FeatureEKF, bars: BarMap, z, attrs, R, association: str, gates: GateConfig,
                   sensor: SensorModel, known_ids=None, true_ids=None, clutter_shares=None) -> ScanAssociation:
    """Pair observations ``z`` (m, 2) [range, bearing] with bars ``attrs`` (m, 2) and noise ``R``
    ((2, 2) or (m, 2, 2)) against the map.

    ``association``: "jcbb", "nn" or "known" (then ``known_ids`` (m,) are the observations' true ids
    and ``true_ids`` (n,) the features'; even true ids are gated, since after a kidnap they would
    drive the filter with huge innovations).

    ``clutter_shares``: optional callable, (observation indices (k,), log area of each one's
    pairing gate (k,)) -> (k,) log of the multiple of the sensor's clutter density that could fit
    each (``persistence.log_clutter_shares``), asked only of a hypothesis in a gate wide enough
    for it to matter (and only with ``GateConfig.new_detection_odds``).
    """
    m = len(z)
    pred = ekf.predict_observations()  # linearised at first estimates if the EKF uses them
    zhat, Hr, Hf = pred
    s00, s01, s11 = ekf.marginal_predicted_covariances(Hf)
    r00, r01, r11 = sensor_noise.entries(R)
    b00, b01, b11 = s00 + r00, s01 + r01, s11 + r11
    det = b00 * b11 - b01 * b01
    nu0 = z[:, 0:1] - zhat[:, 0]
    nu1 = wrap_angle(z[:, 1:2] - zhat[:, 1])
    d2 = mahalanobis_2d(nu0, nu1, b00, b01, b11, det)
    det_r = r00 * r11 - r01 * r01  # a float, or (m, 1) with one R per observation
    ic_ok = d2 <= chi2_threshold(gates.individual_confidence, 2)
    # The bar test only where the point test passes (a few features of the map).
    gated = ic_ok.any(axis=0).nonzero()[0]
    compatible = np.zeros_like(ic_ok)
    if len(gated):
        compatible[:, gated] = ic_ok[:, gated] & unary_test(
            attrs, bars.angle[gated] - ekf.x[2], bars.angle_var[gated], bars.length[gated], bars.length_var[gated],
            sensor.sigma_bar_angle, sensor.sigma_bar_length, sensor.bar_min_length, gates.individual_confidence,
            angle_var_extra=ekf.P[2, 2])
    if association == "known":
        ka = known_association(known_ids, true_ids)
        ok = ka >= 0
        ok[ok] = ic_ok[np.flatnonzero(ok), ka[ok]]
        assoc = np.where(ok, ka, -1)
        return ScanAssociation(assoc, (known_ids >= 0) & (ka < 0), pred, None, None, None,
                               *_pairing_statistics(assoc, d2, det, det_r))
    near = d2 <= chi2_threshold(gates.new_feature_confidence, 2)
    may_be_new = ~near.any(axis=1)
    pairable = compatible.any(axis=1)
    between = ~may_be_new & ~pairable
    assoc = np.full(m, -1, dtype=np.intp)
    cand = compatible.any(axis=0).nonzero()[0]
    if len(cand) == 0:
        return ScanAssociation(assoc, may_be_new, pred, None, between, near)
    rows = pairable.nonzero()[0]
    sub = compatible[rows][:, cand]
    if association == "nn":
        a = nearest_neighbour(d2[rows][:, cand], sub)
        if gates.ambiguity_margin is not None and (sub.sum(axis=1).max() > 1 or sub.sum(axis=0).max() > 1):
            S_pred = ekf.predicted_covariance(cand, Hr[cand], Hf[cand])
            a = drop_ambiguous(z[rows], zhat[cand], S_pred, sensor_noise.rows(R, rows), sub, a, gates.ambiguity_margin)
    else:
        if is_one_to_one(sub):
            # One-to-one: JCBB's answer is the full hypothesis if all its prefixes pass the joint
            # test (``jcbb``), and the update's own factorisation of its innovation covariance
            # gives the prefix distances: test it with that, and keep the factorisation.
            feats = cand[sub.argmax(axis=1)]
            try:
                prepared = ekf.prepare_update(feats, z[rows], sensor_noise.rows(R, rows),
                                              (zhat[feats], Hr[feats], Hf[feats]))
            except np.linalg.LinAlgError:
                prepared = None
            if prepared is not None and np.count_nonzero(prepared.prefix_d2 <= joint_gates(gates.joint_confidence, len(rows))) == len(rows):
                if _by_chance(prepared.log_det_S, rows, gates, sensor, clutter_shares,
                              sensor_noise.at_pairings(det, rows, feats)):
                    return ScanAssociation(assoc, may_be_new, pred, None, between, near, refused=True)
                assoc[rows] = feats
                return ScanAssociation(assoc, may_be_new, pred, prepared, between, near,
                                       *_pairing_statistics(assoc, d2, det, det_r))
        S_pred = ekf.predicted_covariance(cand, Hr[cand], Hf[cand])
        # Fewest candidates first: the tree narrows early, so the bound prunes more.
        n_allowed = sub.sum(axis=1)
        order = np.argsort(n_allowed, kind="stable")
        ro = rows[order]
        zo, so, ic, Ro = z[ro], sub[order], d2[ro][:, cand], sensor_noise.rows(R, ro)
        # Most scans are settled by scoring a few whole hypotheses; the tree search gets the rest.
        few = jcbb_few_nulls(zo, zhat[cand], S_pred, Ro, so, gates.joint_confidence, ic)
        if few is None:
            chosen = jcbb(zo, zhat[cand], S_pred, Ro, so, gates.joint_confidence, gates.max_nodes, ic).assoc
            scores = None
        else:
            chosen, scores = few[0].assoc, few[1]
        if gates.ambiguity_margin is not None and (n_allowed.max() > 1 or sub.sum(axis=0).max() > 1):
            chosen = drop_ambiguous(zo, zhat[cand], S_pred, Ro, so, chosen, gates.ambiguity_margin, scores)
        a = np.full(len(rows), -1, dtype=np.intp)
        a[order] = chosen
    paired = a >= 0
    assoc[rows[paired]] = cand[a[paired]]
    obs = rows[paired]
    if len(obs) and _weighs_chance(gates, sensor):
        feats = assoc[obs]
        S = ekf.predicted_covariance(feats, Hr[feats], Hf[feats])
        S += sensor_noise.block_diagonal(sensor_noise.rows(R, obs), len(obs))
        sign, log_det = np.linalg.slogdet(S)
        if sign <= 0 or _by_chance(float(log_det), obs, gates, sensor, clutter_shares,
                                   sensor_noise.at_pairings(det, obs, feats)):
            return ScanAssociation(np.full(m, -1, dtype=np.intp), may_be_new, pred, None, between, near, refused=True)
    return ScanAssociation(assoc, may_be_new, pred, None, between, near,
                           *_pairing_statistics(assoc, d2, det, det_r))


def _weighs_chance(gates: GateConfig, sensor: SensorModel) -> bool:
    """Whether pairings are tested against the sensor's clutter at all (``GateConfig.chance_limit``)."""
    return gates.chance_limit is not None and sensor.clutter_rate > 0.0


def _by_chance(log_det_S: float, obs, gates: GateConfig, sensor: SensorModel, clutter_shares=None,
               pair_det=None) -> bool:
    """Whether spurious detections would fit a hypothesis pairing observations ``obs`` (k,) with
    innovation covariance S about as well (``association.chance_fits`` above
    ``GateConfig.chance_limit``): at the sensor's clutter density, or (``clutter_shares`` given,
    and ``GateConfig.new_detection_odds``) at each observation's multiple of it;
    ``pair_det`` (k,): det of each pairing's individual innovation covariance."""
    if not _weighs_chance(gates, sensor):
        return False
    density = sensor.clutter_rate / (sensor.max_range * sensor.fov)
    limit = math.log(gates.chance_limit)
    log_fits = log_chance_fits(log_det_S, len(obs), density, gates.joint_confidence)
    if clutter_shares is None or gates.new_detection_odds is None:
        return log_fits > limit
    if log_fits + len(obs) * math.log(gates.new_detection_odds) <= limit:
        return False  # chance would not fit it even were none of them seen in the last scan
    log_pair_area = math.log(math.pi * chi2_threshold(gates.individual_confidence, 2)) + 0.5 * np.log(pair_det)
    return log_fits + float(np.sum(clutter_shares(obs, log_pair_area))) > limit


def _pairing_statistics(assoc, d2, det_s, det_r) -> tuple[np.ndarray, np.ndarray]:
    """Per pairing of ``assoc`` (m,): its individual distance (from ``d2`` (m, n)) and
    det(R) / det(S) (``det_s`` (n,) or (m, n), ``det_r`` a float or (m, 1):
    ``sensor_noise.at_pairings``)."""
    obs = (assoc >= 0).nonzero()[0]
    feats = assoc[obs]
    share = sensor_noise.at_pairings(det_r, obs, feats) / sensor_noise.at_pairings(det_s, obs, feats)
    return d2[obs, feats], share


def features_in_view(ekf: FeatureEKF, sensor: SensorModel, zhat=None) -> np.ndarray:
    """(n,) bool: the mapped features the sensor should see from the estimated pose (within 0.9 of
    the range and 0.9 of the field of view, a margin for the pose uncertainty). ``zhat``: the
    predicted observations at the current state, if already computed."""
    if ekf.n_features == 0:
        return np.zeros(0, bool)
    return points_in_view(ekf.x[:3], ekf.feature_means, sensor, zhat)


def points_in_view(pose, points, sensor: SensorModel, zhat=None) -> np.ndarray:
    """(k,) bool: the world ``points`` (k, 2) the sensor should see from ``pose`` (the margins of
    ``features_in_view``); ``zhat`` (k, 2) their predicted [range, bearing], if computed."""
    if len(points) == 0:
        return np.zeros(0, bool)
    if zhat is not None:
        rng, brg = zhat[:, 0], zhat[:, 1]
    else:
        x, y, th = pose[:3]
        dx, dy = points[:, 0] - x, points[:, 1] - y
        rng = np.sqrt(np.maximum(dx * dx + dy * dy, 1e-12))
        brg = None
    ok = rng <= 0.9 * sensor.max_range
    if sensor.fov < 2.0 * math.pi:
        if brg is None:
            brg = wrap_angle(np.arctan2(dy, dx) - th)
        ok &= np.abs(brg) <= 0.45 * sensor.fov
    return ok
