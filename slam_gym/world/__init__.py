"""The building: layouts (office, random, files), wall features, pymunk walls and a raster.

``WorldConfig`` is the validated configuration; ``World`` is one built building.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pymunk

from slam_gym import validation as check
from slam_gym.world.features import FeatureSet, make_features
from slam_gym.world.generator import random_layout
from slam_gym.world.layout import Layout, Room, load_layout, save_layout
from slam_gym.world.occupancy import OccupancyGrid
from slam_gym.world.office import office_layout

# Collision categories: walls and the robot, so sensor queries can ignore the robot itself.
WALL_CATEGORY = 0b01
ROBOT_CATEGORY = 0b10

_OFFICE_MARKER_SEED = 20021211  # the office is one fixed floor, markers included


@dataclass(frozen=True)
class WorldConfig:
    """Building settings.

    layout: "office" (the fixed floor), "random" (a seeded random building) or a path to a
        ``.layout`` file (format: ``slam_gym.world.layout``).
    layout_seed: for "random", the building's seed; None draws a new building from each
        ``reset(seed=...)`` (agents then meet unseen maps).
    marker_spacing: mean distance (m) between wall markers along a wall face.
    wall_thickness: thickness (m) of the pymunk wall segments.
    """

    layout: str = "office"
    layout_seed: int | None = None
    marker_spacing: float = 1.5
    wall_thickness: float = 0.05

    def __post_init__(self) -> None:
        if not isinstance(self.layout, (str, os.PathLike)):
            raise ValueError(f"layout={self.layout!r} must be 'office', 'random' or a path to a .layout file")
        if self.layout not in ("office", "random") and not os.path.isfile(self.layout):
            raise ValueError(
                f"layout={self.layout!r} is neither 'office', 'random' nor an existing layout file"
            )
        check.optional_integer("layout_seed", self.layout_seed, 0, any_size=True)
        check.number("marker_spacing", self.marker_spacing, 0.2, 20.0)
        check.number("wall_thickness", self.wall_thickness, 0.005, 0.5)

    @property
    def fixed(self) -> bool:
        """Whether every episode uses the same building."""
        return self.layout != "random" or self.layout_seed is not None


class World:
    """One built building: layout, ground-truth features, pymunk space with static walls, raster,
    and ``start``, the pose episodes start from (the layout's, or one chosen where the robot fits)."""

    def __init__(self, layout: Layout, features: FeatureSet, wall_thickness: float, robot_radius: float):
        self.layout = layout
        self.features = features
        self.wall_radius = wall_thickness / 2
        self.walls = layout.walls
        self.occupancy = _occupancy(layout, self.wall_radius, robot_radius)
        self.start = _start_pose(layout, self.occupancy)
        self.space = pymunk.Space()
        self.space.iterations = 10
        # Chipmunk's default slop (0.1 world units) is 10 cm here: far too deep for a 4 cm robot.
        self.space.collision_slop = 0.0005
        wall_filter = pymunk.ShapeFilter(categories=WALL_CATEGORY)
        for x1, y1, x2, y2 in self.walls:
            seg = pymunk.Segment(self.space.static_body, (x1, y1), (x2, y2), self.wall_radius)
            seg.filter = wall_filter
            seg.friction = 0.6
            self.space.add(seg)

    @classmethod
    def build(cls, config: WorldConfig, episode_seed: int, robot_radius: float) -> "World":
        layout, marker_seed = _layout_for(config, episode_seed)
        features = make_features(
            layout.walls,
            layout.bounds,
            offset=config.wall_thickness / 2 + 0.02,
            marker_spacing=config.marker_spacing,
            rng=np.random.default_rng(marker_seed),
        )
        return cls(layout, features, config.wall_thickness, robot_radius)

    def inside(self, x: float, y: float) -> bool:
        xmin, ymin, xmax, ymax = self.layout.bounds
        if not (xmin < x < xmax and ymin < y < ymax):
            return False
        r, c = self.occupancy.cell_of(np.array([[x, y]]))
        return bool(self.occupancy.reachable[r[0], c[0]] or self.occupancy.free[r[0], c[0]])

    def sample_free_pose(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A uniformly random reachable cell centre (with sub-cell jitter) and heading."""
        rows, cols = np.nonzero(self.occupancy.reachable)
        k = int(rng.integers(len(rows)))
        centre = self.occupancy.cell_centres(rows[k : k + 1], cols[k : k + 1])[0]
        jitter = rng.uniform(-0.25, 0.25, 2) * self.occupancy.resolution
        return float(centre[0] + jitter[0]), float(centre[1] + jitter[1]), float(rng.uniform(-np.pi, np.pi))


def _layout_for(config: WorldConfig, episode_seed: int) -> tuple[Layout, int]:
    if config.layout == "office":
        return office_layout(), _OFFICE_MARKER_SEED
    if config.layout == "random":
        seed = config.layout_seed if config.layout_seed is not None else episode_seed
        return random_layout(seed), seed
    return load_layout(config.layout), _OFFICE_MARKER_SEED


@lru_cache(maxsize=8)
def _occupancy_cached(key: bytes, rooms_start: tuple, wall_radius: float, robot_radius: float, walls_shape):
    walls = np.frombuffer(key).reshape(walls_shape)
    bounds = (walls[:, [0, 2]].min(), walls[:, [1, 3]].min(), walls[:, [0, 2]].max(), walls[:, [1, 3]].max())
    return OccupancyGrid.build(walls, bounds, rooms_start, wall_radius, robot_radius)


def _occupancy(layout: Layout, wall_radius: float, robot_radius: float) -> OccupancyGrid:
    # Rasterising costs tens of ms; an env resets onto the same building many times.
    start = tuple(layout.start[:2]) if layout.start is not None else None
    return _occupancy_cached(layout.walls.tobytes(), start, wall_radius, robot_radius, layout.walls.shape)


def _start_pose(layout: Layout, grid: OccupancyGrid) -> tuple[float, float, float]:
    """The layout's start pose, which must be where the robot fits; without one (no start, no
    room), the reachable cell nearest the building's centre, facing +x."""
    if layout.start is not None:
        r, c = grid.cell_of(np.array([layout.start[:2]]))
        if not grid.reachable[r[0], c[0]]:
            raise ValueError(f"layout {layout.name!r}: start {tuple(round(v, 3) for v in layout.start[:2])} is inside "
                             "a wall, outside the building or somewhere the robot does not fit")
        return layout.start
    xmin, ymin, xmax, ymax = layout.bounds
    try:
        x, y = grid.reachable_point_near((0.5 * (xmin + xmax), 0.5 * (ymin + ymax)))
    except ValueError as exc:
        raise ValueError(f"layout {layout.name!r}: {exc}") from None
    return (x, y, 0.0)


__all__ = [
    "FeatureSet",
    "Layout",
    "OccupancyGrid",
    "Room",
    "World",
    "WorldConfig",
    "load_layout",
    "office_layout",
    "random_layout",
    "save_layout",
]
