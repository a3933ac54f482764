"""Top-down pictures of an episode, with the ring image beneath, for "rgb_array" and "human".

Drawn with OpenCV on a uint8 canvas (no display needed): the seen floor in pale blue, walls in
black, true features as grey dots, estimated features in blue with their 2-sigma ellipses (and
revisit links in the appearance mode), the true path in green and the estimated path in red,
kidnaps as magenta crosses and relocations as cyan rings, the robot as its footprint with a
heading tick. "human" shows the same frame in a pygame window (extra ``viz``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

MAP_WIDTH_PX = 720
_MARGIN_PX = 12


def render_frame(world, trace, seen: np.ndarray, view, pose, robot_config, ring: np.ndarray) -> np.ndarray:
    """An RGB frame (uint8) of ``world`` (``slam_gym.world.World``) with the episode ``trace``
    (``slam_gym.envs.trace.EpisodeTrace``), the ``seen`` cells of its occupancy grid, the
    estimated map ``view`` (``slam_gym.ground_truth.MapView``), the robot at its true
    ``pose`` (``robot_config``: its footprint), and the ``ring`` image beneath, scaled to the
    frame's width."""
    xmin, ymin, xmax, ymax = world.layout.bounds
    scale = (MAP_WIDTH_PX - 2 * _MARGIN_PX) / (xmax - xmin)
    height = int(round((ymax - ymin) * scale)) + 2 * _MARGIN_PX
    canvas = np.full((height, MAP_WIDTH_PX, 3), 255, dtype=np.uint8)

    def px(points: np.ndarray) -> np.ndarray:
        points = np.atleast_2d(points)
        u = _MARGIN_PX + (points[:, 0] - xmin) * scale
        v = height - _MARGIN_PX - (points[:, 1] - ymin) * scale
        return np.round(np.stack([u, v], axis=1)).astype(np.int32)

    if seen.any():
        r, c = np.nonzero(seen)
        centres = world.occupancy.cell_centres(r, c)
        pts = px(centres)
        half = max(int(world.occupancy.resolution * scale / 2), 1)
        for (u, v) in pts[:: max(1, len(pts) // 20000)]:
            canvas[max(v - half, 0) : v + half, max(u - half, 0) : u + half] = (236, 242, 255)
    thickness = max(2, int(round(world.wall_radius * 2 * scale)))
    for wall in world.walls:
        a, b = px(wall[:2])[0], px(wall[2:])[0]
        cv2.line(canvas, tuple(map(int, a)), tuple(map(int, b)), (20, 20, 20), thickness)
    for u, v in px(world.features.positions):
        cv2.circle(canvas, (int(u), int(v)), 2, (170, 170, 170), -1)
    if view.links is not None:
        for a, b in view.links:
            cv2.line(canvas, tuple(map(int, px(a)[0])), tuple(map(int, px(b)[0])), (240, 150, 0), 1, cv2.LINE_AA)
    for mean, cov in zip(view.positions, view.covariances):
        centre = tuple(map(int, px(mean)[0]))
        vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
        axes = 2.0 * np.sqrt(np.maximum(vals, 0.0)) * scale  # 2-sigma
        angle = -math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        ax = (max(int(axes[1]), 1), max(int(axes[0]), 1))
        cv2.ellipse(canvas, centre, ax, angle, 0, 360, (40, 90, 220), 1, cv2.LINE_AA)
        cv2.circle(canvas, centre, 2, (40, 90, 220), -1)
    for path, colour in ((trace.true_path, (30, 160, 40)), (trace.estimated_path, (220, 40, 40))):
        if len(path) > 1:
            cv2.polylines(canvas, [px(np.array(path))], False, colour, 1, cv2.LINE_AA)
    for mark in trace.kidnaps:
        u, v = px(mark)[0]
        cv2.drawMarker(canvas, (int(u), int(v)), (200, 0, 200), cv2.MARKER_TILTED_CROSS, 14, 2)
    for mark in trace.relocations:
        u, v = px(mark)[0]
        cv2.circle(canvas, (int(u), int(v)), 8, (0, 180, 200), 2)
    _draw_robot(canvas, pose, robot_config, px, scale)
    strip_h = int(round(ring.shape[0] * MAP_WIDTH_PX / ring.shape[1]))
    strip = cv2.resize(ring, (MAP_WIDTH_PX, strip_h), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(np.vstack([canvas, strip]))


def _draw_robot(canvas, pose, robot_config, px, scale) -> None:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    hx, hy = robot_config.diameter / 2, robot_config.length / 2
    corners = np.array([[x + c * dx - s * dy, y + s * dx + c * dy] for dx, dy in ((hx, hy), (hx, -hy), (-hx, -hy), (-hx, hy))])
    cv2.fillPoly(canvas, [px(corners)], (30, 160, 40))
    tip = px(np.array([x + c * 0.3, y + s * 0.3]))[0]
    cv2.line(canvas, tuple(map(int, px(np.array([x, y]))[0])), tuple(map(int, tip)), (30, 160, 40), 2)


def show_in_window(window, frame: np.ndarray, fps: int):
    try:
        import pygame
    except ImportError as exc:
        import gymnasium as gym

        raise gym.error.DependencyNotInstalled('render_mode="human" needs pygame: pip install "slam_gym[viz]"') from exc
    if window is None:
        pygame.display.init()  # the display only, as Gymnasium's envs do: pygame.init() also starts audio
        try:
            window = {"screen": pygame.display.set_mode((frame.shape[1], frame.shape[0])), "clock": pygame.time.Clock()}
        except pygame.error as exc:
            raise RuntimeError(f'render_mode="human" needs a display ({exc}); use render_mode="rgb_array"') from exc
        pygame.display.set_caption("ScoutSLAM-v0")
    surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
    window["screen"].blit(surface, (0, 0))
    pygame.event.pump()
    pygame.display.flip()
    window["clock"].tick(fps)
    return window


def close_window(window) -> None:
    import pygame

    pygame.display.quit()
