"""Which observations of a scan the previous scan saw too: the evidence that tells a landmark
from clutter before it is paired.

A spurious detection is drawn anew each scan, uniform over range and bearing
(``SensorModel.clutter_rate``); a landmark in view is detected scan after scan where the
odometry says it should be. The previous scan's observations, moved into this scan's robot
frame with the step's odometry increment ``u`` (covariance ``Q``), predict where a persistent
detection falls:

    zhat_j = h(u, q_j),   q_j = [r_j cos b_j, r_j sin b_j]  (observation j in the previous frame)
    S_ij = H_q G_j R_j G_j^T H_q^T + H_u Q H_u^T + R_i,

the range-bearing model of ``geometry.observe_points`` seen from pose ``u`` of the previous
frame. Observation i is *persistent* when some j has nu^T S_ij^-1 nu within the chi-square gate
(``persistent_gates``).

For the chance test of a pairing (``scan_association``, ``GateConfig.chance_limit``): of the
spurious detections that would fit the pairing's gate (area V_i), those that would also look
persistent fall in the previous gates that hold it (area A_i, the gates' ellipses pi gamma
sqrt(det S_ij)); so for a persistent observation the clutter density that could fit it is the
sensor's times min(1, A_i / V_i). An observation the previous scan did not see is clutter
``GateConfig.new_detection_odds`` times likelier than the sensor's density says: nearly every
spurious detection is such a one, and only the few detections of a landmark that follow a
missed one are (``log_clutter_shares``). A pairing in a wide gate is then still made when its
observation was seen one step earlier where the odometry put it, and refused when it was not:
through a narrow camera in a cluttered room a detection that does not come back is the
commonest wrong pairing, and one in a wide gate sets the heading from noise.

Arrays in, arrays out; no filter state.
"""

from __future__ import annotations

import math

import numpy as np

from slam_gym.angles import wrap_angle

from .association import mahalanobis_2d
from .geometry import observe_points, polar_to_local
from . import sensor_noise


def persistent_gates(u, Q, z_prev, R_prev, z, R, gate: float, obs) -> tuple[np.ndarray, np.ndarray]:
    """For observations ``obs`` (indices into ``z`` (m, 2), noise ``R`` (2, 2) or (m, 2, 2)) given
    the previous scan ``z_prev`` (p, 2), noise ``R_prev``, and the odometry increment ``u`` (3,)
    with covariance ``Q`` between the scans: (k,) bool, persistent (inside the chi-square ``gate``,
    2 dof, of some previous observation's prediction), and (k,) the log of the summed area (m rad)
    of the previous gates that hold it (-inf for none; module docstring)."""
    obs = np.asarray(obs, dtype=np.intp)
    if len(obs) == 0 or len(z_prev) == 0:
        return np.zeros(len(obs), bool), np.full(len(obs), -math.inf)
    q, Gq = polar_to_local(z_prev)
    zhat, Hu, Hq = observe_points(np.asarray(u, float), q)
    A = Hq @ Gq
    S_prev = (A @ sensor_noise.stack(R_prev, len(z_prev)) @ A.transpose(0, 2, 1)
              + Hu @ np.asarray(Q, float) @ Hu.transpose(0, 2, 1))
    S = S_prev[None, :] + sensor_noise.stack(R, len(z))[obs][:, None]  # (k, p, 2, 2)
    nu0 = z[obs, 0:1] - zhat[:, 0]
    nu1 = wrap_angle(z[obs, 1:2] - zhat[:, 1])
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    det = np.maximum(a * c - b * b, 1e-300)
    inside = mahalanobis_2d(nu0, nu1, a, b, c, det) <= gate
    area = np.where(inside, math.pi * gate * np.sqrt(det), 0.0).sum(axis=1)
    persistent = inside.any(axis=1)
    with np.errstate(divide="ignore"):
        return persistent, np.log(area)


def log_clutter_shares(u, Q, z_prev, R_prev, z, R, gate: float, odds: float, obs, log_pair_area) -> np.ndarray:
    """(k,) log of the multiple of the sensor's clutter density that could fit the pairings of
    observations ``obs`` (``persistent_gates``' arguments), whose gates have log areas
    ``log_pair_area`` (k,) (pi gamma sqrt(det S) of each pairing's individual gate, at ``gate``):
    min(0, log A_i - log V_i) for a persistent observation, log ``odds`` for another."""
    persistent, log_area = persistent_gates(u, Q, z_prev, R_prev, z, R, gate, obs)
    out = np.full(len(persistent), math.log(odds))
    out[persistent] = np.minimum(0.0, log_area[persistent] - np.asarray(log_pair_area, float)[persistent])
    return out
