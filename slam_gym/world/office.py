"""The fixed "office" floor: a corridor loop around a central block, rooms on every side.

20 m x 14 m. The corridor ring (1.4 m wide) joins ten outer rooms and the two rooms of the
central block; room-to-room doors (bottom-left to left, bottom row pairs, top centre pair,
bottom-right to right, and the two central rooms) close extra loops, so exploration paths cross
themselves, as both papers' experiments need. Door gaps are 0.9 m.
"""

from __future__ import annotations

import numpy as np

from slam_gym.world.layout import Layout, Room, wall_with_doors

_DOOR = 0.9


def _doors(*centres: float) -> tuple[tuple[float, float], ...]:
    return tuple((c, _DOOR) for c in centres)


def office_layout() -> Layout:
    w: list[list[float]] = []
    # Outer shell.
    w += [[0, 0, 20, 0], [20, 0, 20, 14], [20, 14, 0, 14], [0, 14, 0, 0]]
    # Band walls between outer rooms and the corridor ring (doors measured from x = 0).
    w += wall_with_doors(0, 4, 20, 4, _doors(2.0, 4.7, 7.5, 12.5, 15.5, 18.0))
    w += wall_with_doors(0, 10, 20, 10, _doors(2.0, 4.7, 8.0, 12.5, 15.3))
    # Dividers of the bottom and top rows of rooms (doors measured from y = 0 / y = 10).
    w += wall_with_doors(5, 0, 5, 4, _doors(2.0))
    w += wall_with_doors(10, 0, 10, 4)
    w += wall_with_doors(15, 0, 15, 4, _doors(2.0))
    w += wall_with_doors(5, 10, 5, 14)
    w += wall_with_doors(10, 10, 10, 14, _doors(2.0))
    w += wall_with_doors(15, 10, 15, 14)
    # Left and right rooms open onto the corridor.
    w += wall_with_doors(4, 4, 4, 10, _doors(3.0))
    w += wall_with_doors(16, 4, 16, 10, _doors(3.0))
    # Central block (5.4, 5.4)-(14.6, 8.6), split in two at x = 10.
    w += wall_with_doors(5.4, 5.4, 14.6, 5.4, _doors(1.6))
    w += wall_with_doors(5.4, 8.6, 14.6, 8.6, _doors(7.6))
    w += wall_with_doors(5.4, 5.4, 5.4, 8.6)
    w += wall_with_doors(14.6, 5.4, 14.6, 8.6)
    w += wall_with_doors(10, 5.4, 10, 8.6, _doors(1.6))
    rooms = (
        Room("corridor_south", 4, 4, 16, 5.4),
        Room("corridor_north", 4, 8.6, 16, 10),
        Room("corridor_west", 4, 5.4, 5.4, 8.6),
        Room("corridor_east", 14.6, 5.4, 16, 8.6),
        Room("bottom_1", 0, 0, 5, 4),
        Room("bottom_2", 5, 0, 10, 4),
        Room("bottom_3", 10, 0, 15, 4),
        Room("bottom_4", 15, 0, 20, 4),
        Room("top_1", 0, 10, 5, 14),
        Room("top_2", 5, 10, 10, 14),
        Room("top_3", 10, 10, 15, 14),
        Room("top_4", 15, 10, 20, 14),
        Room("left", 0, 4, 4, 10),
        Room("right", 16, 4, 20, 10),
        Room("centre_west", 5.4, 5.4, 10, 8.6),
        Room("centre_east", 10, 5.4, 14.6, 8.6),
    )
    return Layout(walls=np.array(w, dtype=float), rooms=rooms, start=(6.0, 4.7, 0.0), name="office")
