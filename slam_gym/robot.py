"""The Scout: an 11 cm x 4 cm differential-drive cylinder with noisy wheel encoders.

The Minnesota Scout (second paper, Fig. 1) is a cylinder 11 cm long and 4 cm in diameter rolling
on two wheels of 2 cm radius at its ends, so it drives perpendicular to its long axis. Here it is
a dynamic pymunk box (4 cm along the heading, 11 cm across) that collides with the walls. The
wheel motors are speed-controlled: each physics substep sets the body's velocity to the exact arc
the commanded wheel speeds give, and pymunk's solver stops it at walls. The wheels keep turning
when the body is blocked, so the encoders (which count wheel rotation) then disagree with the
true motion, as real odometry does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymunk

from slam_gym import validation as check
from slam_gym.angles import wrap_angle
from slam_gym.odometry import increment_covariance, wheel_increment

ROBOT_COLLISION_TYPE = 1


@dataclass(frozen=True)
class RobotConfig:
    """Scout geometry, motors and encoders.

    length, diameter: the body (m): 11 cm across the heading, 4 cm along it (the Scout drives
        perpendicular to its long axis).
    wheel_radius, wheel_base: the wheels (m) and the distance between them.
    mass: kg (the pymunk body's).
    encoder_noise_deg_s: standard deviation of each wheel's rate reading (deg/s), as the second
        paper's sweep (10..120 deg/s).
    max_wheel_speed: wheel rate (rad/s) that the action value 1.0 commands (0.02 m wheels:
        12.5 rad/s is 0.25 m/s).
    dt: seconds of simulated time per environment step; substeps: pymunk steps per env step
        (at least; ``Robot`` adds more when a substep's travel could carry the body through a
        wall, so no accepted speed and time step tunnels).
    """

    length: float = 0.11
    diameter: float = 0.04
    wheel_radius: float = 0.02
    wheel_base: float = 0.10
    mass: float = 0.2
    max_wheel_speed: float = 12.5
    encoder_noise_deg_s: float = 30.0
    dt: float = 0.1
    substeps: int = 4

    def __post_init__(self) -> None:
        check.number("length", self.length, 0.0, 2.0, low_open=True)
        check.number("diameter", self.diameter, 0.0, 2.0, low_open=True)
        check.number("wheel_radius", self.wheel_radius, 0.0, 1.0, low_open=True)
        check.number("wheel_base", self.wheel_base, 0.0, 2.0, low_open=True)
        check.number("mass", self.mass, 0.0, 100.0, low_open=True)
        check.number("max_wheel_speed", self.max_wheel_speed, 0.0, 200.0, low_open=True)
        check.number("encoder_noise_deg_s", self.encoder_noise_deg_s, 0.0, 1000.0)
        check.number("dt", self.dt, 0.0, 1.0, low_open=True)
        check.integer("substeps", self.substeps, 1, 100)

    @property
    def radius(self) -> float:
        """Circumscribed radius of the footprint: the clearance the robot needs to turn."""
        return math.hypot(self.diameter / 2, self.length / 2)

    @property
    def sigma_phi(self) -> float:
        """Standard deviation (rad) of one wheel's integrated rotation over one step."""
        return math.radians(self.encoder_noise_deg_s) * self.dt


@dataclass(frozen=True)
class StepMotion:
    """What one env step did: encoder-derived increment and covariance, and the bumper.

    ``collided``: the body touched a wall during the step. ``contact_normals`` (k, 2): the bumper's
    reading at the end of the step, the directions (unit vectors in the robot frame, x along the
    heading) in which a wall is touching the body, one per wall; empty when free.
    """

    odometry: np.ndarray  # [dx, dy, dtheta] from the noisy encoders, previous-pose frame
    covariance: np.ndarray  # 3x3, the same model's linearised covariance
    encoder: np.ndarray  # measured wheel rotations [left, right] (rad)
    true_wheel: np.ndarray  # commanded (true) wheel rotations [left, right] (rad)
    collided: bool
    contact_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


class Robot:
    """The Scout body in a pymunk space, driven by wheel-speed actions.

    ``wall_radius`` (half the walls' thickness) sets how far one physics substep may carry any
    point of the body: half of the body's thinner half-width plus the wall radius, the overlap the
    contact solver still resolves outward. ``substeps`` is ``config.substeps`` or more, to keep
    the fastest commanded travel (straight, or the footprint's corner in a spin) below that.
    """

    def __init__(self, config: RobotConfig, space: pymunk.Space, pose: tuple[float, float, float],
                 wall_radius: float = 0.025):
        self.config = config
        self.space = space
        half_x, half_y = config.diameter / 2, config.length / 2
        safe = 0.5 * (min(half_x, half_y) + wall_radius)
        speed = config.max_wheel_speed * config.wheel_radius  # m/s of a wheel at full command
        spin = 2.0 * speed / config.wheel_base * config.radius  # m/s of the corner turning on the spot
        self.substeps = max(config.substeps, math.ceil(max(speed, spin) * config.dt / safe))
        moment = pymunk.moment_for_box(config.mass, (config.diameter, config.length))
        self.body = pymunk.Body(config.mass, moment)
        self.shape = pymunk.Poly.create_box(self.body, (2 * half_x, 2 * half_y))
        self.shape.friction = 0.6
        self.shape.collision_type = ROBOT_COLLISION_TYPE
        from slam_gym.world import ROBOT_CATEGORY

        self.shape.filter = pymunk.ShapeFilter(categories=ROBOT_CATEGORY)
        space.add(self.body, self.shape)
        self.set_pose(*pose)

    @property
    def pose(self) -> np.ndarray:
        x, y = self.body.position
        return np.array([x, y, wrap_angle(float(self.body.angle))])

    def set_pose(self, x: float, y: float, theta: float) -> None:
        # A zero-length position update clears Chipmunk's penetration-bias velocity, which would
        # otherwise push the body on its next step after a wall contact at the old pose.
        pymunk.Body.update_position(self.body, 0.0)
        self.body.position = (x, y)
        self.body.angle = theta
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(self.body)
        # Contacts Chipmunk kept from before the move belong to the old pose.
        self._stale_contacts = True

    def step(self, action: np.ndarray, rng: np.random.Generator) -> StepMotion:
        """Drive one control step with normalised wheel speeds ``action`` in [-1, 1]^2."""
        cfg = self.config
        rates = np.asarray(action, dtype=float) * cfg.max_wheel_speed  # [left, right] rad/s
        v = cfg.wheel_radius * 0.5 * (rates[0] + rates[1])
        omega = cfg.wheel_radius * (rates[1] - rates[0]) / cfg.wheel_base
        h = cfg.dt / self.substeps
        half = 0.5 * omega * h
        chord_speed = v * (math.sin(half) / half if abs(half) > 1e-9 else 1.0)
        collided = False
        # Contacts of the last substep (last env step's), unless the robot was placed since.
        contacts = [] if self._stale_contacts else _contacts(self.body)
        self._stale_contacts = False
        for _ in range(self.substeps):
            heading = self.body.angle + half  # chord direction of this substep's arc
            vx, vy, w = chord_speed * math.cos(heading), chord_speed * math.sin(heading), omega
            if contacts:
                vel, w = _slide(np.array([vx, vy]), omega, np.array(self.body.position), contacts)
                vx, vy = float(vel[0]), float(vel[1])
            self.body.velocity = (vx, vy)
            self.body.angular_velocity = w
            self.space.step(h)
            contacts = _contacts(self.body)
            collided = collided or bool(contacts)
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        true_wheel = rates * cfg.dt
        encoder = true_wheel + rng.normal(0.0, cfg.sigma_phi, 2)
        u, jac = wheel_increment(encoder[0], encoder[1], cfg.wheel_radius, cfg.wheel_base)
        q = increment_covariance(jac, cfg.sigma_phi)
        # Keep Q invertible when the noise is zero or the wheels stand still.
        q = q + _Q_FLOOR
        return StepMotion(u, q, encoder, true_wheel, collided, _bumper(contacts, self.body.angle))


_Q_FLOOR = np.diag([1e-12, 1e-12, 1e-12])


def _contacts(body: pymunk.Body) -> list[tuple[np.ndarray, np.ndarray]]:
    """Contact points and normals (pointing from the robot into the wall) on ``body`` now."""
    found: list[tuple[np.ndarray, np.ndarray]] = []

    def collect(arbiter: pymunk.Arbiter) -> None:
        points = arbiter.contact_point_set
        sign = 1.0 if arbiter.shapes[0].body is body else -1.0
        normal = sign * np.array(points.normal)
        for point in points.points:
            found.append((np.array(point.point_a), normal))

    body.each_arbiter(collect)
    return found


def _bumper(contacts: list[tuple[np.ndarray, np.ndarray]], heading: float) -> np.ndarray:
    """The bumper's reading: the distinct contact normals (world frame, into the walls) turned
    into the robot frame, (k, 2)."""
    if not contacts:
        return np.zeros((0, 2))
    c, s = math.cos(heading), math.sin(heading)
    normals = []
    for _, (nx, ny) in contacts:
        local = np.array([c * nx + s * ny, -s * nx + c * ny])
        if all(float(local @ seen) < 0.999 for seen in normals):
            normals.append(local)
    return np.array(normals)


def _slide(
    vel: np.ndarray, omega: float, centre: np.ndarray, contacts: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, float]:
    """Remove the commanded motion that drives a contact point into its wall (turns back off).

    The velocity is set before ``space.step`` so that free motion is the exact commanded arc
    (Chipmunk integrates positions before it solves contacts); the solver's own correction would
    be overwritten, so contacts found on the previous substep are honoured here instead, and the
    solver's positional bias pushes out any residual overlap. The robot slides along walls.
    """
    for point, normal in contacts:
        if float(vel @ normal) > 0.0:
            vel = vel - float(vel @ normal) * normal
    slid = vel
    # A turn that would drive a contact point into its wall backs the body off along that wall's
    # normal instead, as the wall's push would. Refusing the turn pins a robot that meets a wall
    # nose-first: it can then never turn away. Only if that still penetrates somewhere (a corner) is
    # the turn dropped.
    spins = [omega * np.array([-(point - centre)[1], (point - centre)[0]]) for point, _ in contacts]
    for spin, (_, normal) in zip(spins, contacts):
        push = float((vel + spin) @ normal)
        if push > 0.0:
            vel = vel - push * normal
    if any(float((vel + spin) @ normal) > 1e-9 for spin, (_, normal) in zip(spins, contacts)):
        return slid, 0.0
    return vel, omega
