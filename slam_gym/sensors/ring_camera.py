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

Everything is one vectorised pass: ``cast_rays`` for the W columns, then array gathers for the
H x W pixels.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from slam_gym import validation as check
from slam_gym.world.geometry import cast_rays

PANEL_WIDTH = 0.25
PANEL_ROWS = 8
FLOOR_TILE = 0.5
CEILING_TILE = 0.6


@dataclass(frozen=True)
class RingCameraConfig:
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
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in shape)
        ):
            raise ValueError(f"camera_shape={shape!r} must be a pair of integers (H, W)")
        check.integer("camera_shape[0] (H)", shape[0], 36, 512)
        check.integer("camera_shape[1] (W)", shape[1], 16, 4096)
        if shape[1] % 4:
            raise ValueError(f"camera_shape={tuple(shape)!r}: W must be a multiple of 4 (quarter turns shift whole columns)")
        object.__setattr__(self, "shape", (int(shape[0]), int(shape[1])))
        check.number("camera_height", self.camera_height, 0.0, 10.0, low_open=True)
        check.number("wall_height", self.wall_height, self.camera_height, 100.0, low_open=True)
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
        self.atlas = np.concatenate([_wall_texture(wall, n) for wall, n in zip(walls, panels)])
        # Distances at which floor / ceiling rows meet the floor / ceiling plane.
        with np.errstate(divide="ignore"):
            self.floor_distance = np.where(self.tan_e < 0, config.camera_height / -self.tan_e, np.inf)
            self.ceiling_distance = np.where(
                self.tan_e > 0, (config.wall_height - config.camera_height) / self.tan_e, np.inf
            )
        self.band_height = config.wall_height / PANEL_ROWS

    def ray_angles(self, theta: float) -> np.ndarray:
        q = self.config.heading_quantum
        # Rounding the wrapped heading makes theta and theta + 2 pi render bit-identical images.
        base = (theta + np.pi) % (2 * np.pi) - np.pi
        if q > 0:
            base = round(base / q) * q
        return base + self.column_offsets

    def cast(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-column ``(angles, distance, wall_index, s)`` from ``cast_rays``."""
        angles = self.ray_angles(float(pose[2]))
        dist, idx, s = cast_rays(np.asarray(pose[:2], dtype=float), angles, self.walls, self.config.max_range)
        return angles, dist, idx, s

    def render(self, pose: np.ndarray, cast: tuple | None = None) -> np.ndarray:
        """An (H, W, 3) uint8 RGB ring image from ``pose`` (pass ``cast`` to reuse the rays)."""
        cfg = self.config
        angles, dist, idx, s = self.cast(pose) if cast is None else cast
        hit = idx >= 0
        z = cfg.camera_height + dist[None, :] * self.tan_e[:, None]  # (H, W) height on the wall
        on_wall = hit[None, :] & (z >= 0.0) & (z <= cfg.wall_height)
        u = np.minimum((s * self.wall_length[idx] / PANEL_WIDTH).astype(np.intp), 10**9)
        col_index = np.where(hit, self.atlas_offset[np.maximum(idx, 0)] + u, 0)  # (W,)
        band = np.clip((z / self.band_height).astype(np.intp), 0, PANEL_ROWS - 1)
        image = self.atlas[col_index[None, :], band]  # (H, W, 3) float
        depth = np.where(on_wall, dist[None, :], 0.0)

        below = ~on_wall & (z < 0.0)
        above = ~on_wall & ~below
        cos_a, sin_a = np.cos(angles), np.sin(angles)
        image, depth = _tile(image, depth, below, self.floor_distance, pose, cos_a, sin_a, FLOOR_TILE, (0.55, 0.50, 0.42), (0.35, 0.32, 0.28))
        image, depth = _tile(image, depth, above, self.ceiling_distance, pose, cos_a, sin_a, CEILING_TILE, (0.92, 0.92, 0.88), (0.75, 0.76, 0.78))
        shade = 1.0 / (1.0 + depth / 6.0)
        return np.clip(image * shade[..., None] * 255.0, 0, 255).astype(np.uint8)


def _tile(image, depth, mask, plane_distance, pose, cos_a, sin_a, tile, light, dark):
    """Paint a tiled floor or ceiling where ``mask`` holds, at each row's plane distance."""
    if not mask.any():
        return image, depth
    rows, cols = np.nonzero(mask)
    d = np.minimum(plane_distance[rows], 1e3)
    x = pose[0] + d * cos_a[cols]
    y = pose[1] + d * sin_a[cols]
    parity = (np.floor(x / tile).astype(np.intp) + np.floor(y / tile).astype(np.intp)) & 1
    image[rows, cols] = np.where(parity[:, None] == 1, np.array(light), np.array(dark))
    depth[rows, cols] = d
    return image, depth


def _wall_texture(wall: np.ndarray, panels: int) -> np.ndarray:
    """(panels, PANEL_ROWS, 3) colours in [0, 1], seeded by the wall's own coordinates."""
    seed = zlib.crc32(np.round(wall, 6).astype(np.float64).tobytes())
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.35, 1.0, 3)
    brightness = rng.choice([0.35, 0.6, 0.85, 1.0], size=(panels, PANEL_ROWS))
    tint = rng.uniform(0.8, 1.0, (panels, PANEL_ROWS, 3))
    return np.clip(base[None, None, :] * brightness[..., None] * tint, 0.0, 1.0)
