"""Small vectorised geometry helpers shared by the feature-CML modules.

Range-bearing observation model of point features from a planar pose, its Jacobians, the inverse
model used to initialise features, and the two angle wrappings the sensor conventions use
(headings/bearings on (-pi, pi], undirected bar angles on [-pi/2, pi/2)).
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), TWO_PI)


def wrap_angle_scalar(a: float) -> float:
    """``wrap_angle`` of one Python float, without the array machinery (same result: Python's float
    ``%`` and ``np.mod`` both take the sign of the divisor)."""
    return np.pi - (np.pi - a) % TWO_PI


def wrap_half(a):
    """Wrap undirected (mod pi) angles to [-pi/2, pi/2)."""
    return np.mod(np.asarray(a, dtype=float) + 0.5 * np.pi, np.pi) - 0.5 * np.pi


def rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def compose(pose, u):
    """Pose composition p (+) u with u in the frame of p (the simulator's motion model)."""
    x, y, th = pose
    c, s = np.cos(th), np.sin(th)
    return np.array([x + c * u[0] - s * u[1], y + s * u[0] + c * u[1], float(wrap_angle(th + u[2]))])


def observe_points(pose, points):
    """Predicted [range, bearing] of world points from ``pose`` and their Jacobians.

    Returns ``zhat`` (k, 2), ``H_pose`` (k, 2, 3) and ``H_feat`` (k, 2, 2). Points at the robot's
    own position have an undefined bearing; a tiny floor on the squared range keeps the Jacobians finite.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    dx = pts[:, 0] - pose[0]
    dy = pts[:, 1] - pose[1]
    q = np.maximum(dx * dx + dy * dy, 1e-12)
    r = np.sqrt(q)
    zhat = np.empty((len(pts), 2))
    zhat[:, 0] = r
    zhat[:, 1] = wrap_angle(np.arctan2(dy, dx) - pose[2])
    Hf = np.empty((len(pts), 2, 2))
    Hf[:, 0, 0] = dx / r
    Hf[:, 0, 1] = dy / r
    Hf[:, 1, 0] = -dy / q
    Hf[:, 1, 1] = dx / q
    Hr = np.zeros((len(pts), 2, 3))
    Hr[:, :, :2] = -Hf
    Hr[:, 1, 2] = -1.0
    return zhat, Hr, Hf


def polar_to_local(z):
    """Observed [range, bearing] rows to points in the robot frame, with d(point)/d(z) (k, 2, 2)."""
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    c, s = np.cos(z[:, 1]), np.sin(z[:, 1])
    pts = np.stack([z[:, 0] * c, z[:, 0] * s], axis=1)
    J = np.empty((len(z), 2, 2))
    J[:, 0, 0] = c
    J[:, 0, 1] = -z[:, 0] * s
    J[:, 1, 0] = s
    J[:, 1, 1] = z[:, 0] * c
    return pts, J


def rigid_fit(local, world, weights=None):
    """Least-squares 2D rigid transform (Kabsch/Umeyama without scale) mapping local -> world.

    Returns the pose [x, y, theta] such that world ~= R(theta) local + [x, y].
    """
    local = np.asarray(local, float)
    world = np.asarray(world, float)
    w = np.ones(len(local)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    ml = w @ local
    mw = w @ world
    a = local - ml
    b = world - mw
    # The optimal angle maximises sum w (b . R a): closed form in 2D.
    sxx = np.sum(w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    sxy = np.sum(w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    th = np.arctan2(sxy, sxx)
    t = mw - rot(th) @ ml
    return np.array([t[0], t[1], float(wrap_angle(th))])
