"""The ring camera: a 360-degree panoramic image rendered by casting one ray per column.

The Scout's upward fisheye (second paper, Fig. 1) sees the whole horizon at once. Column ``c`` of
an ``(H, W)`` image looks along heading ``theta + 2 pi c / W`` (counter-clockwise), so turning the
robot by 90 degrees circularly shifts the image by W/4 columns. Row ``r`` looks at elevation
``e_r``, from ``elevation_max_deg`` (top row) down to ``elevation_min_deg``. For a ray that hits
a wall at distance ``d`` the pixel shows the wall at height ``z = h + d tan(e)`` when
``0 <= z <= wall_height``, the floor below and the ceiling above, perspective following from the
geometry. Walls carry deterministic per-wall textures (a grid of coloured panels, 0.25 m wide and
wall_height/8 tall, seeded by the wall's coordinates) whose panel junctions give OpenCV's
``goodFeaturesToTrack`` corners; floor and ceiling are tiled; brightness falls with distance.

Everything is one vectorised pass: ``cast_rays`` for the W columns, then one palette gather for
the H x W pixels (each palette entry is a texel or tile colour at one of 64 brightness steps; a
wall column has a single depth and a floor or ceiling row a single plane distance).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from slam_gym import validation as check
from slam_gym.angles import wrap_angle
from slam_gym.world.geometry import cast_rays

PANEL_WIDTH = 0.25
PANEL_ROWS = 8
FLOOR_TILE = 0.5
CEILING_TILE = 0.6
SHADE_LEVELS = 64
_TILE_OFFSET = 2000.0  # m; larger than any plane distance (capped at 1e3 m) plus the building


@dataclass(frozen=True)
class RingCameraConfig:
    """Ring-camera settings.

    shape: (H, W) pixels (``camera_shape``); H >= 36, W a multiple of 4 (a quarter turn shifts
        whole columns).
    camera_height: height (m) of the lens above the floor.
    wall_height: height (m) of the walls (the ceiling above them).
    elevation_min_deg, elevation_max_deg: elevation of the bottom and the top row.
    max_range: rays stop at this distance (m); also the bound of the ``ranges`` observation.
    heading_quantum: headings are rounded to this (rad) before casting, so that theta and
        theta + 2 pi render bit-identical images.
    """

    shape: tuple[int, int] = (40, 256)
    camera_height: float = 0.04
    wall_height: float = 2.5
    elevation_min_deg: float = -20.0
    elevation_max_deg: float = 70.0
    max_range: float = 40.0
    heading_quantum: float = 1e-9

    def __post_init__(self) -> None:
        shape = self.shape
        if (
            not isinstance(shape, (tuple, list))
            or len(shape) != 2
            or not all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in shape)
        ):
            raise ValueError(f"camera_shape={shape!r} must be a pair of integers (H, W)")
        check.integer("camera_shape[0] (H)", shape[0], 36, 512)
        check.integer("camera_shape[1] (W)", shape[1], 16, 4096)
        if shape[1] % 4:
            raise ValueError(f"camera_shape={tuple(shape)!r}: W must be a multiple of 4 (quarter turns shift whole columns)")
        object.__setattr__(self, "shape", (int(shape[0]), int(shape[1])))
        check.number("camera_height", self.camera_height, 0.0, 10.0, low_open=True)
        check.number("wall_height", self.wall_height, 0.0, 100.0, low_open=True)
        if self.camera_height >= self.wall_height:
            raise ValueError(f"camera_height={self.camera_height!r} must be below wall_height={self.wall_height!r} "
                             "(the camera looks at the walls from inside the building)")
        check.number("elevation_min_deg", self.elevation_min_deg, -89.0, 0.0)
        check.number("elevation_max_deg", self.elevation_max_deg, 1.0, 89.0)
        check.number("max_range", self.max_range, 0.1, 1000.0)
        check.number("heading_quantum", self.heading_quantum, 0.0, 1e-3)


class RingCamera:
    """Renders ring images of one building's walls."""

    def __init__(self, config: RingCameraConfig, walls: np.ndarray):
        self.config = config
        self.walls = walls
        h, w = config.shape
        self.column_offsets = 2 * np.pi * np.arange(w) / w
        elevations = np.radians(np.linspace(config.elevation_max_deg, config.elevation_min_deg, h))
        self.tan_e = np.tan(elevations)
        lengths = np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1])
        self.wall_length = lengths
        panels = np.ceil(lengths / PANEL_WIDTH).astype(np.intp) + 1
        self.atlas_offset = np.concatenate([[0], np.cumsum(panels)[:-1]])
        atlas = np.concatenate([_wall_texture(wall, n) for wall, n in zip(walls, panels)])
        self.band_height = config.wall_height / PANEL_ROWS
        # Where each row meets the floor (looking down) or the ceiling (looking up).
        floor = self.tan_e < 0
        plane_distance = np.minimum(
            np.where(
                floor,
                config.camera_height / np.maximum(-self.tan_e, 1e-9),
                (config.wall_height - config.camera_height) / np.maximum(self.tan_e, 1e-9),
            ),
            1e3,
        )
        inv_tile = np.where(floor, 1.0 / FLOOR_TILE, 1.0 / CEILING_TILE)
        self.inv_tile = inv_tile[:, None].astype(np.float32)
        self.row_reach = (plane_distance * inv_tile)[:, None].astype(np.float32)  # in tiles
        plane_colours = np.array(  # [floor, ceiling] x [dark, light tile]
            [[(0.35, 0.32, 0.28), (0.55, 0.50, 0.42)], [(0.75, 0.76, 0.78), (0.92, 0.92, 0.88)]]
        )
        # Every pixel is one lookup in a palette of (colour x brightness) uint8 entries: wall
        # texels (panel * PANEL_ROWS + band) first, then the four floor/ceiling tile colours,
        # each in SHADE_LEVELS brightness steps of 1 / (1 + depth / 6).
        colours = np.concatenate([atlas.reshape(-1, 3), plane_colours.reshape(-1, 3)])
        levels = np.arange(SHADE_LEVELS) / (SHADE_LEVELS - 1)
        self.palette = np.clip(colours[:, None, :] * levels[None, :, None] * 255.0, 0, 255).astype(np.uint8).reshape(-1, 3)
        self.tile_base = len(atlas.reshape(-1, 3))  # palette colour of the first plane tile
        # Per row: the plane's dark-tile colour index and the shade level at its distance.
        row_colour = self.tile_base + np.where(floor, 0, 2)
        self.row_level = _shade_level(plane_distance)
        self.row_entry = (row_colour * SHADE_LEVELS + self.row_level)[:, None].astype(np.int32)

    def ray_angles(self, theta: float) -> np.ndarray:
        q = self.config.heading_quantum
        # Rounding the wrapped heading makes theta and theta + 2 pi render bit-identical images.
        base = wrap_angle(float(theta))
        if q > 0:
            base = round(base / q) * q
        return base + self.column_offsets

    def cast(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-column ``(directions (W, 2), distance, wall_index, s)`` from ``cast_rays``."""
        angles = self.ray_angles(float(pose[2]))
        directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        dist, idx, s = cast_rays(np.asarray(pose[:2], dtype=float), directions, self.walls, self.config.max_range)
        return directions, dist, idx, s

    def render(self, pose: np.ndarray, cast: tuple | None = None) -> np.ndarray:
        """An (H, W, 3) uint8 RGB ring image from ``pose`` (pass ``cast`` to reuse the rays)."""
        cfg = self.config
        directions, dist, idx, s = self.cast(pose) if cast is None else cast
        hit = idx >= 0
        z = cfg.camera_height + self.tan_e[:, None] * dist[None, :]  # (H, W) height on the wall
        on_wall = hit[None, :] & (z >= 0.0) & (z <= cfg.wall_height)
        u = (s * self.wall_length[idx] / PANEL_WIDTH).astype(np.intp)
        column = np.where(hit, self.atlas_offset[idx] + u, 0)  # (W,) panel column in the atlas
        # Only on-wall pixels keep their band, and there 0 <= z <= wall_height: no lower clip needed.
        band = np.minimum((z * (1.0 / self.band_height)).astype(np.int32), PANEL_ROWS - 1)
        # A wall column has one depth, a floor or ceiling row one plane distance: shade per line.
        # (int32 throughout: the palette has fewer than 2^31 entries, and half-width ints halve the traffic.)
        column_entry = (column * PANEL_ROWS * SHADE_LEVELS + _shade_level(dist)).astype(np.int32)
        wall_entry = band * np.int32(SHADE_LEVELS) + column_entry[None, :]
        entry = np.where(on_wall, wall_entry, self._tile_entries(pose, directions))
        # take() along axis 0 gathers whole RGB rows, without fancy indexing's general machinery.
        return np.take(self.palette, entry, axis=0)

    def _tile_entries(self, pose: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Palette entries of the tiled floor and ceiling as if no wall stood in front (H, W).

        Each row meets its plane at one distance, so the tile parity is an outer product of row
        distances and column directions; the light tile is the dark one's next colour.
        """
        # Tile indices are offset to stay positive, so truncation is the floor.
        d = directions.astype(np.float32)
        tx = np.float32(pose[0] + _TILE_OFFSET) * self.inv_tile + self.row_reach * d[None, :, 0]
        ty = np.float32(pose[1] + _TILE_OFFSET) * self.inv_tile + self.row_reach * d[None, :, 1]
        parity = (tx.astype(np.int32) + ty.astype(np.int32)) & 1
        return self.row_entry + parity * SHADE_LEVELS


def _shade_level(depth: np.ndarray) -> np.ndarray:
    """Brightness step of 1 / (1 + depth / 6) on SHADE_LEVELS levels."""
    return np.rint((SHADE_LEVELS - 1) / (1.0 + np.asarray(depth) * (1.0 / 6.0))).astype(np.int32)


def _wall_texture(wall: np.ndarray, panels: int) -> np.ndarray:
    """(panels, PANEL_ROWS, 3) colours in [0, 1], seeded by the wall's own coordinates."""
    seed = zlib.crc32(np.round(wall, 6).astype(np.float64).tobytes())
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.35, 1.0, 3)
    brightness = rng.choice([0.35, 0.6, 0.85, 1.0], size=(panels, PANEL_ROWS))
    tint = rng.uniform(0.8, 1.0, (panels, PANEL_ROWS, 3))
    return np.clip(base[None, None, :] * brightness[..., None] * tint, 0.0, 1.0)
