"""Movement plans through the fixed office floor (``slam_gym.world.office``).

The first paper's vehicle "is given a constant velocity and directions as a function of time";
here plans are waypoint lists for ``agents.policies.PlanFollower``, through the corridor ring and
the doors of the office (20 m x 14 m, corridor centre lines y = 4.7 / 9.3, x = 4.7 / 15.3).
"""

from __future__ import annotations

import numpy as np

# Counter-clockwise corners of the corridor ring.
CORRIDOR_LOOP = np.array([(15.3, 4.7), (15.3, 9.3), (4.7, 9.3), (4.7, 4.7)])

# The loop with detours through doors into twelve rooms (all but the far corners' neighbours):
# about 110 m, and more than 140 features come into view.
OFFICE_TOUR = np.array(
    [
        (7.0, 4.7), (7.0, 7.0), (7.0, 4.7), (7.5, 4.7), (7.5, 2.0), (7.5, 4.7), (12.5, 4.7),
        (12.5, 2.0), (12.5, 4.7), (15.3, 4.7), (15.5, 2.0), (15.3, 4.7), (15.3, 7.0), (18.0, 7.0),
        (15.3, 7.0), (15.3, 9.3), (15.3, 12.0), (15.3, 9.3), (13.0, 9.3), (13.0, 7.0), (13.0, 9.3),
        (12.5, 9.3), (12.5, 12.0), (12.5, 9.3), (8.0, 9.3), (8.0, 12.0), (8.0, 9.3), (4.7, 9.3),
        (4.7, 12.0), (4.7, 9.3), (4.7, 7.0), (2.0, 7.0), (4.7, 7.0), (4.7, 4.7), (4.7, 2.0), (4.7, 4.7),
    ]
)


def corridor_loop_point(rng: np.random.Generator, margin: float = 0.6) -> tuple[np.ndarray, int]:
    """A random point on the corridor ring's centre line (away from corners) and the index in
    ``CORRIDOR_LOOP`` of the corner it heads to counter-clockwise."""
    k = int(rng.integers(len(CORRIDOR_LOOP)))
    a, b = CORRIDOR_LOOP[k - 1], CORRIDOR_LOOP[k]
    length = float(np.hypot(*(b - a)))
    s = rng.uniform(margin, length - margin) / length
    return a + s * (b - a), k
