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
frame. Observation i is *persistent* when some j has nu^T S_ij^-1 nu within the chi-square gate.

For the chance test of a pairing (``scan_association``, ``GateConfig.chance_limit``) a persistent
observation is clutter only if a spurious detection happened to land in one of those gates: the
clutter density that could fit it is the sensor's times that chance, the gates' area over the
sensor's range x field of view. An observation the previous scan did not see is clutter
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

from .geometry import observe_points, polar_to_local
from . import sensor_noise


def log_clutter_shares(u, Q, z_prev, R_prev, z, R, gate: float, sensor_area: float, odds: float, obs) -> np.ndarray:
    """(k,) log of the multiple of the sensor's clutter density that could fit observations
    ``obs`` (indices into ``z`` (m, 2), noise ``R``) given the previous scan ``z_prev`` (p, 2),
    noise ``R_prev``, and the odometry increment ``u`` (3,) with covariance ``Q`` between the
    scans: log ``odds`` for an observation outside every previous observation's ``gate``
    (chi-square, 2 dof), else the log of the area of those gates (pi gate sqrt(det S)) over
    ``sensor_area`` (m rad), at most 0 (module docstring)."""
    obs = np.asarray(obs, dtype=np.intp)
    out = np.full(len(obs), math.log(odds))
    if len(obs) == 0 or len(z_prev) == 0:
        return out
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
    d2 = (c * nu0 * nu0 - 2.0 * b * nu0 * nu1 + a * nu1 * nu1) / det
    persistent = (d2 <= gate).any(axis=1)
    area = (math.pi * gate * np.sqrt(det)).sum(axis=1)
    out[persistent] = np.log(np.minimum(area[persistent] / sensor_area, 1.0))
    return out
