"""Buildings: office and random layouts are connected, features lie on walls, files load."""

import numpy as np
import pytest
from scipy import ndimage

from slam_gym.world import World, WorldConfig, load_layout, office_layout, random_layout, save_layout
from slam_gym.world.features import CORNER, MARKER
from slam_gym.world.geometry import point_segment_distance, segments_cross

ROBOT_RADIUS = 0.06


def _flood_reaches_every_room(layout):
    """Independent check: rasterise walls at 5 cm, flood fill from the start, visit each room."""
    res = 0.05
    xmin, ymin, xmax, ymax = layout.bounds
    xs = np.arange(xmin + res / 2, xmax, res)
    ys = np.arange(ymin + res / 2, ymax, res)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], 1)
    clear = point_segment_distance(pts, layout.walls).min(1).reshape(gx.shape) > 0.025 + ROBOT_RADIUS
    labels, _ = ndimage.label(clear)
    cell = lambda x, y: labels[int((y - ymin) / res), int((x - xmin) / res)]  # noqa: E731
    start = cell(*layout.start[:2])
    assert start > 0
    return [room.name for room in layout.rooms if cell(*room.center) != start]


@pytest.mark.parametrize("seed", range(12))
def test_random_layouts_are_connected_and_seeded(seed):
    layout = random_layout(seed)
    assert len(layout.rooms) >= 4
    assert _flood_reaches_every_room(layout) == []
    np.testing.assert_array_equal(layout.walls, random_layout(seed).walls)


def test_random_layouts_differ_between_seeds():
    assert not np.array_equal(random_layout(0).walls, random_layout(1).walls)


def test_office_is_connected_with_a_corridor_loop():
    layout = office_layout()
    assert _flood_reaches_every_room(layout) == []
    names = {r.name for r in layout.rooms}
    assert {"corridor_south", "corridor_north", "corridor_west", "corridor_east"} <= names
    # The corridor ring is a loop: blocking one corridor side still leaves all four connected.
    south = np.array([[5.0, 4.0, 5.0, 5.4]])
    blocked = layout.walls.copy()
    from slam_gym.world.layout import Layout

    assert _flood_reaches_every_room(Layout(np.vstack([blocked, south]), layout.rooms, layout.start)) == []


@pytest.mark.parametrize("layout_name,seed", [("office", 0), ("random", 3), ("random", 9)])
def test_features_lie_on_walls_with_corners_and_markers(layout_name, seed):
    world = World.build(WorldConfig(layout=layout_name), seed, ROBOT_RADIUS)
    f = world.features
    dist = point_segment_distance(f.positions, world.walls).min(axis=1)
    assert np.all(dist < world.wall_radius + 0.07)
    assert np.all(dist > world.wall_radius)  # on the face, not inside the wall
    corners, markers = f.kind == CORNER, f.kind == MARKER
    assert corners.sum() > 20 and markers.sum() > 50
    assert np.all(f.bar_length[corners] == 0.0)
    assert np.all((f.bar_length[markers] >= 0.1) & (f.bar_length[markers] <= 0.6))
    assert np.all((f.bar_angle >= -np.pi / 2) & (f.bar_angle < np.pi / 2))


def test_office_features_are_fixed():
    a = World.build(WorldConfig(), 0, ROBOT_RADIUS).features
    b = World.build(WorldConfig(), 99, ROBOT_RADIUS).features
    np.testing.assert_array_equal(a.positions, b.positions)


def test_layout_file_round_trip_and_loads_into_env(tmp_path):
    layout = random_layout(5)
    path = tmp_path / "b.layout"
    save_layout(layout, path)
    back = load_layout(path)
    np.testing.assert_array_equal(back.walls, layout.walls)
    assert back.rooms == layout.rooms and back.start == layout.start
    from slam_gym.envs import ScoutSLAMEnv

    env = ScoutSLAMEnv(slam="odometry", layout=str(path))
    env.reset(seed=0)
    np.testing.assert_array_equal(env.world.walls, layout.walls)


@pytest.mark.parametrize(
    "text,message",
    [
        ("wall 0 0 1\n", ":1: 'wall' takes 4 values"),
        ("# ok\nwall 0 0 1 1\nwall 0 0 x 1\n", ":3: 'wall' values must be numbers"),
        ("wall 0 0 1 1\ndoor 1 2\n", ":2: unknown statement 'door'"),
        ("wall 0 0 0 0\n", ":1: wall has zero length"),
        ("wall 0 0 1 1\nroom r 2 2 1 1\n", ":2: room needs"),
        ("wall 0 0 1 nan\n", ":1: 'wall' values must be finite"),
        ("# nothing\n", "needs at least one 'wall'"),
        # The limits of the whole building (module docstring of slam_gym.world.layout).
        ("wall 0 0 5 0\n", "span"),  # one wall: no area
        ("wall 0 0 1e308 0\nwall 0 0 0 3\n", "within"),
        ("wall 1e300 0 1e300 3\nwall 1e300 3 1.1e300 3\n", "within"),
        ("wall 0 0 1000 0\nwall 1000 0 1000 1000\nwall 1000 1000 0 1000\nwall 0 1000 0 0\n", "span"),
        ("wall 0 0 4 0\nwall 4 0 4 3\nwall 4 3 0 3\nwall 0 3 0 0\nstart 9 9 0\n", "outside the building"),
    ],
)
def test_corrupt_layout_files_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.layout"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        load_layout(path)
    assert message in str(err.value) and str(path) in str(err.value)


def test_binary_or_missing_layout_file_is_a_clear_error(tmp_path):
    path = tmp_path / "bin.layout"
    path.write_bytes(b"\xff\xfe\x00wall")
    with pytest.raises(ValueError, match="UTF-8"):
        load_layout(path)
    with pytest.raises(ValueError, match="layout"):
        WorldConfig(layout=str(tmp_path / "missing.layout"))


def test_a_layout_file_too_large_is_refused_without_reading_it_whole(tmp_path, monkeypatch):
    import slam_gym.world.layout as layout_module

    monkeypatch.setattr(layout_module, "MAX_LAYOUT_BYTES", 1000)
    path = tmp_path / "huge.layout"
    path.write_text("wall 0 0 1 0 " + "#" * 5000 + "\n")
    with pytest.raises(ValueError, match="huge.layout: more than 1000 characters"):
        load_layout(path)


def test_walls_are_solid_for_line_queries():
    walls = office_layout().walls
    # Straight through the corridor's outer wall at x = 6 (no door there).
    assert segments_cross(np.array([[6.0, 3.5]]), np.array([[6.0, 4.5]]), walls)[0]
    # Through the door at x = 7.5.
    assert not segments_cross(np.array([[7.5, 3.5]]), np.array([[7.5, 4.5]]), walls)[0]


def test_a_foreign_file_given_as_layout_is_not_echoed(tmp_path):
    from slam_gym.world.layout import load_layout

    path = tmp_path / "passwd"
    secret = "root:x:0:0:" + "s" * 100 + ":/root:/bin/bash"
    path.write_text(secret + "\n")
    with pytest.raises(ValueError, match="unknown statement") as info:
        load_layout(str(path))
    assert secret not in str(info.value) and len(str(info.value)) < len(str(path)) + 100


def test_a_layout_without_start_or_room_starts_where_the_robot_fits(tmp_path):
    import gymnasium as gym

    path = tmp_path / "box.layout"
    path.write_text("wall 0 0 4 0\nwall 4 0 4 3\nwall 4 3 0 3\nwall 0 3 0 0\nwall 2 0 2 2\n")
    env = gym.make("ScoutSLAM-v0", layout=str(path), slam="odometry", camera_shape=(36, 64))
    _, info = env.reset(seed=0)
    world = env.unwrapped.world
    r, c = world.occupancy.cell_of(info["true_pose"][None, :2])
    assert world.occupancy.reachable[r[0], c[0]]
    env.close()


def test_a_start_inside_a_wall_is_refused_at_build():
    from slam_gym.world import World, WorldConfig
    from slam_gym.world.layout import Layout

    layout = Layout(walls=np.array([[0, 0, 4, 0], [4, 0, 4, 3], [4, 3, 0, 3], [0, 3, 0, 0], [2, 0, 2, 3]]),
                    start=(2.0, 1.5, 0.0), name="split")
    with pytest.raises(ValueError, match="inside a wall"):
        World(layout, None, 0.05, 0.06)


def test_too_many_walls_are_refused_and_a_large_floor_builds():
    from slam_gym.world import World, WorldConfig  # noqa: F401
    from slam_gym.world.features import make_features
    from slam_gym.world.layout import MAX_WALLS, Layout, wall_with_doors

    with pytest.raises(ValueError, match="at most"):
        Layout(walls=np.tile([[0.0, 0.0, 1.0, 1.0]], (MAX_WALLS + 1, 1)), name="many")
    walls = [[0, 0, 60, 0], [60, 0, 60, 60], [60, 60, 0, 60], [0, 60, 0, 0]]
    for k in range(1, 15):  # a 60 m x 60 m grid of 4 m rooms with doors: about 850 walls
        for seg in range(15):
            walls += wall_with_doors(4.0 * k, 4.0 * seg, 4.0 * k, 4.0 * seg + 4, doors=((2.0, 0.9),))
            walls += wall_with_doors(4.0 * seg, 4.0 * k, 4.0 * seg + 4, 4.0 * k, doors=((2.0, 0.9),))
    layout = Layout(walls=np.array(walls), start=(2.0, 2.0, 0.0), name="grid")
    features = make_features(layout.walls, layout.bounds, 0.045, 1.0, np.random.default_rng(0))
    world = World(layout, features, 0.05, 0.0585)
    assert world.occupancy.reachable.sum() * world.occupancy.cell_area > 0.8 * 60 * 60
    # Every room corner of the grid is a feature (T and X junctions included).
    assert len(features) > 4 * 14 * 14


def test_names_are_one_word_so_save_and_load_round_trip(tmp_path):
    from slam_gym.world.layout import Layout, Room, load_layout, save_layout

    walls = np.array([[0, 0, 4, 0], [4, 0, 4, 3], [4, 3, 0, 3], [0, 3, 0, 0]], dtype=float)
    for bad in ("two words", "with#hash", "line\nbreak", ""):
        with pytest.raises(ValueError, match="one word"):
            Layout(walls=walls, name=bad)
        with pytest.raises(ValueError, match="one word"):
            Room(bad, 0, 0, 1, 1)
    layout = Layout(walls=walls, rooms=(Room("hall-1", 0.5, 0.5, 3.5, 2.5),), start=(1.0, 1.0, 0.5), name="tiny_flat")
    save_layout(layout, tmp_path / "my flat #2.layout")
    again = load_layout(tmp_path / "my flat #2.layout")
    assert again.name == "tiny_flat" and again.rooms == layout.rooms and again.start == layout.start
    assert np.array_equal(again.walls, layout.walls)
    (tmp_path / "my flat #2.layout").write_text("wall 0 0 4 0\nwall 4 0 4 3\nwall 4 3 0 3\nwall 0 3 0 0\n")
    assert load_layout(tmp_path / "my flat #2.layout").name == "my_flat__2"
