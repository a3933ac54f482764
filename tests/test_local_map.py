"""The ``local_map`` observation: egocentric, heading up, built from the pose estimate and the
robot's own ring readings; exact with the oracle pose, drifting with dead reckoning."""

import gymnasium as gym
import numpy as np
import pytest

from agents.policies import RandomWalk
from slam_gym.envs.local_map import CHANNELS, COARSENING, FRONTIER_CHANNEL, MAX_CELLS, LocalMap, channels, frontier_cells

KEYS = ("local_map", "pose_estimate", "ranges")


def _drive(env, steps: int, seed: int = 0):
    policy = RandomWalk(seed=seed)
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        obs, _, _, _, info = env.step(policy.act(obs, info))
    return obs, info


def _world_points(local_map: np.ndarray, channel: int, pose, resolution: float) -> np.ndarray:
    """Centres of the set cells of one channel, placed in the world from ``pose``."""
    size = local_map.shape[0]
    r, k = np.nonzero(local_map[:, :, channel])
    forward = (size / 2 - r - 0.5) * resolution
    left = (size / 2 - k - 0.5) * resolution
    x, y, theta = pose
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([x + c * forward - s * left, y + s * forward + c * left], axis=1)


def _distance_to_walls(points: np.ndarray, walls: np.ndarray) -> np.ndarray:
    a, b = walls[None, :, :2], walls[None, :, 2:]
    ab = b - a
    t = np.clip(np.einsum("pwk,pwk->pw", points[:, None] - a, ab) / np.maximum(np.einsum("pwk,pwk->pw", ab, ab), 1e-12),
                0, 1)
    nearest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - nearest, axis=2).min(axis=1)


def _obstacles_on_walls(env, obs, pose) -> float:
    """Share of the map's obstacle cells whose centre, placed from ``pose``, lies on a wall."""
    base = env.unwrapped
    points = _world_points(obs["local_map"], CHANNELS.index("obstacle"), pose, base.configs.env.local_map_resolution)
    d = _distance_to_walls(points, np.asarray(base.world.walls, dtype=float))
    # A cell centre is at most half a diagonal from the ray's end, which is on the wall's face.
    return float(np.mean(d <= base.configs.world.wall_thickness / 2 + 0.75 * base.configs.env.local_map_resolution))


def test_space_and_layout_of_the_local_map(make_env):
    env = make_env(observation_keys=KEYS, local_map_size=48, local_map_resolution=0.1)
    space = env.observation_space["local_map"]
    assert space.shape == (48, 48, len(CHANNELS)) and space.dtype == np.uint8
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(np.unique(obs["local_map"])) <= {0, 255}
    # The robot stands on its own track at the centre, on free floor.
    centre = obs["local_map"][23:25, 23:25]
    assert centre[..., CHANNELS.index("track")].any() and centre[..., CHANNELS.index("free")].any()
    from gymnasium.utils.env_checker import check_env

    check_env(env.unwrapped, skip_render_check=True)


def test_oracle_pose_gives_an_exact_map_and_heading_points_up(make_env):
    env = make_env(observation_keys=KEYS, slam=None)
    obs, info = _drive(env, 300)
    on_walls = _obstacles_on_walls(env, obs, info["true_pose"])
    assert on_walls > 0.99, on_walls
    base = env.unwrapped
    free = _world_points(obs["local_map"], CHANNELS.index("free"), info["true_pose"], base.configs.env.local_map_resolution)
    clear = _distance_to_walls(free, np.asarray(base.world.walls, dtype=float)) > base.configs.world.wall_thickness / 2
    assert clear.mean() > 0.97
    # Heading up: the wall straight ahead (ranges[0]) is drawn in the column above the robot.
    # From the office start (facing east along the corridor), turn to face the corridor's north wall.
    obs, _ = env.reset(seed=0, options={"pose": (6.0, 4.7, np.pi / 2)})
    size = obs["local_map"].shape[0]
    ahead = float(obs["ranges"][0])
    assert ahead < 2.5
    row = int(size / 2 - ahead / base.configs.env.local_map_resolution)
    column = obs["local_map"][max(row - 2, 0):row + 3, size // 2 - 2:size // 2 + 2, CHANNELS.index("obstacle")]
    assert column.any()


def test_dead_reckoning_map_drifts_with_the_estimate(make_env):
    oracle = make_env(observation_keys=KEYS, slam=None, encoder_noise_deg_s=120)
    drift = make_env(observation_keys=KEYS, slam="odometry", encoder_noise_deg_s=120)
    obs_o, info_o = _drive(oracle, 600)
    obs_d, info_d = _drive(drift, 600)
    assert np.allclose(info_o["true_pose"], info_d["true_pose"])  # the same path
    assert info_d["pose_error"] > 0.3
    exact = _obstacles_on_walls(oracle, obs_o, info_o["true_pose"])
    drifted = _obstacles_on_walls(drift, obs_d, info_d["true_pose"])
    assert exact > 0.99 and drifted < exact - 0.1, (exact, drifted)
    # The crop's frame is the estimate: placed from it, the cells land where the dead-reckoned
    # scans drew them, off the true walls (a map drawn from the true poses would land on them).
    in_map_frame = _obstacles_on_walls(drift, obs_d, obs_d["pose_estimate"].astype(float))
    assert in_map_frame < exact - 0.1, in_map_frame
    # Not the truth: the drifting map differs from the oracle's along the same path.
    assert (obs_o["local_map"] != obs_d["local_map"]).mean() > 0.05


def test_mapped_features_are_the_slam_estimates():
    env = gym.make("ScoutSLAM-v0", observation_keys=KEYS)
    obs, info = _drive(env, 200)
    base = env.unwrapped
    resolution = base.configs.env.local_map_resolution
    points = _world_points(obs["local_map"], CHANNELS.index("features"), obs["pose_estimate"].astype(float), resolution)
    estimated = base.estimated_map().positions
    assert len(points) > 5
    nearest = np.linalg.norm(points[:, None] - estimated[None], axis=2).min(axis=1)
    assert np.all(nearest <= 0.75 * resolution)
    env.close()


def test_same_seed_same_local_map(make_env):
    a, _ = _drive(make_env(observation_keys=KEYS), 100, seed=3)
    b, _ = _drive(make_env(observation_keys=KEYS), 100, seed=3)
    assert np.array_equal(a["local_map"], b["local_map"])


def test_flat_observation_scales_the_local_map(make_env):
    flat = make_env(observation_keys=("local_map", "odometry"), flatten_observation=True, local_map_size=16)
    dict_env = make_env(observation_keys=("local_map", "odometry"), local_map_size=16)
    f, _ = flat.reset(seed=1)
    d, _ = dict_env.reset(seed=1)
    assert f.shape == (16 * 16 * 4 + 3,) and flat.observation_space.contains(f)
    assert np.allclose(f[:-3], d["local_map"].ravel() / 255.0)


def test_memory_grows_with_the_estimate_and_stays_bounded():
    angles = np.linspace(0, 2 * np.pi, 128, endpoint=False)
    lm = LocalMap(32, 0.15, 3.0, angles)
    lm.reset((0.0, 0.0))
    lm.integrate((0.0, 0.0, 0.0), np.full(128, 2.0))
    lm.integrate((150.0, -80.0, 1.0), np.full(128, 2.0))  # a far estimate: the memory doubles to hold it
    view = lm.observation((150.0, -80.0, 1.0), np.zeros((0, 2)))
    assert view[..., CHANNELS.index("obstacle")].any() and lm.memory.shape[0] > 128
    back = lm.observation((0.0, 0.0, 0.0), np.zeros((0, 2)))
    assert back[..., CHANNELS.index("obstacle")].any()  # what was drawn first is still there
    lm.integrate((1e7, 1e7, 0.0), np.full(128, 2.0))  # beyond MAX_CELLS: not drawn, no crash
    assert lm.memory.shape[0] <= MAX_CELLS
    assert not lm.observation((1e7, 1e7, 0.0), np.zeros((0, 2))).any()


def _block_or(grid: np.ndarray, step: int) -> np.ndarray:
    n = grid.shape[0] // step
    return np.bitwise_or.reduce(np.bitwise_or.reduce(grid.reshape(n, step, n, step), axis=3), axis=1)


def test_coarse_grids_stay_aligned_when_the_memory_doubles():
    from slam_gym.envs import local_map

    # A doubling shifts the fine grid by _INITIAL_CELLS // 2 (times a power of two) cells: whole
    # cells of every coarse grid only if COARSENING ** (MAX_SCALES - 1) divides it.
    assert (local_map._INITIAL_CELLS // 2) % COARSENING ** (local_map.MAX_SCALES - 1) == 0
    with pytest.raises(ValueError, match="local_map_scales"):
        gym.make("ScoutSLAM-v0", observation_keys=KEYS, local_map_scales=local_map.MAX_SCALES + 1)
    gym.make("ScoutSLAM-v0", observation_keys=KEYS, local_map_scales=local_map.MAX_SCALES).close()
    with pytest.raises(ValueError, match="scales"):
        LocalMap(32, 0.15, 3.0, np.zeros(4), scales=2.9)


def test_coarse_memories_are_the_fine_one_in_blocks_through_growth():
    angles = np.linspace(0, 2 * np.pi, 128, endpoint=False)
    lm = LocalMap(32, 0.15, 3.0, angles, scales=3)
    lm.reset((0.3, -0.2))
    rng = np.random.default_rng(0)
    for pose in [(0.3, -0.2, 0.0), (12.0, 5.0, 1.0), (-40.0, 30.0, 2.0), (90.0, -70.0, -1.0)]:
        lm.integrate(pose, rng.uniform(0.2, 4.0, 128))  # each far pose doubles the memories
        for k, grid in enumerate(lm.coarse, start=1):
            assert np.array_equal(grid, _block_or(lm.memory, COARSENING ** k)), (pose, k)
    assert lm.memory.shape[0] >= 1024


def test_coarse_scales_reach_farther_and_stay_on_the_walls(make_env):
    fine_env = make_env(observation_keys=KEYS, slam=None)
    env = make_env(observation_keys=KEYS, slam=None, local_map_scales=2)
    assert env.observation_space["local_map"].shape == (64, 64, 2 * len(CHANNELS))
    fine, _ = _drive(fine_env, 400)
    obs, info = _drive(env, 400)
    assert env.observation_space.contains(obs)
    assert np.array_equal(obs["local_map"][..., :len(CHANNELS)], fine["local_map"])  # scale 0 as with one scale
    coarse = obs["local_map"][..., len(CHANNELS):]
    resolution = env.unwrapped.configs.env.local_map_resolution * COARSENING
    walls = np.asarray(env.unwrapped.world.walls, dtype=float)
    obstacles = _world_points(coarse, CHANNELS.index("obstacle"), info["true_pose"], resolution)
    # A crop cell's centre is at most half a diagonal from the memory cell it samples, whose ray
    # end is at most half a diagonal from that cell's centre.
    near = _distance_to_walls(obstacles, walls) <= env.unwrapped.configs.world.wall_thickness / 2 + np.sqrt(2) * resolution
    assert len(obstacles) and near.mean() > 0.99
    free = _world_points(coarse, CHANNELS.index("free"), info["true_pose"], resolution)
    reach = np.abs(free - info["true_pose"][:2]).max(axis=1)
    assert (reach > 64 / 2 * 0.15 * np.sqrt(2)).sum() > 5  # free floor the fine crop cannot show


@pytest.mark.parametrize("kwargs, name", [({"local_map_size": 63}, "local_map_size"),
                                          ({"local_map_size": 4}, "local_map_size"),
                                          ({"local_map_resolution": 0.0}, "local_map_resolution"),
                                          ({"local_map_size": True}, "local_map_size"),
                                          ({"local_map_scales": 0}, "local_map_scales"),
                                          ({"local_map_scales": 4}, "local_map_scales"),
                                          ({"local_map_scales": 1.5}, "local_map_scales"),
                                          ({"local_map_frontiers": 1}, "local_map_frontiers"),
                                          ({"local_map_frontiers": "yes"}, "local_map_frontiers")])
def test_bad_local_map_settings_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make("ScoutSLAM-v0", observation_keys=KEYS, **kwargs)


def test_frontier_cells_border_the_unknown_but_not_a_wall_gap():
    free, obstacle = 1, 2  # the memory's bits (slam_gym.envs.local_map)
    codes = np.zeros((8, 8), np.uint8)
    codes[:, :5] = free  # seen floor in columns 0-4, unknown beyond
    codes[0, :5] = obstacle  # a wall along row 0 with a gap at column 2: unknown behind a ray's miss
    codes[0, 2] = 0
    codes[4, 1] = free | 4  # the track bit leaves a cell free
    fr = frontier_cells(codes)
    # The open edge (column 4) is the frontier, except next to the wall (rows 0-1);
    # the cell below the wall's gap touches unknown but lies next to the wall's ends.
    assert fr[2:, 4].all() and not fr[:2, 4].any()
    assert not fr[:, :4].any() and not fr[:, 5:].any()
    # An obstacle cell is never a frontier, even free too; unknown borders at the crop edge are not.
    codes[5, 4] = free | obstacle
    assert not frontier_cells(codes)[4:7, 3:5].any()
    assert not frontier_cells(np.full((4, 4), free, np.uint8)).any()
    # Only a diagonal neighbour unknown: not a frontier (4-adjacency).
    diagonal = np.full((5, 5), free, np.uint8)
    diagonal[0, 0] = 0
    assert not frontier_cells(diagonal)[1, 1] and frontier_cells(diagonal)[0, 1]
    # A free cell beside an obstacle is not a frontier, though it borders the unknown.
    codes = np.zeros((4, 4), np.uint8)
    codes[:, :2] = free
    codes[0, 1] = free | obstacle
    assert frontier_cells(codes)[2:, 1].all() and not frontier_cells(codes)[:2, 1].any()


def test_frontier_memory_is_the_whole_memorys_frontier(make_env):
    """The frontier bit, updated around each scan, equals the rule applied to the whole memory
    afterwards; each coarse cell's bit is the OR of the finer cells it covers."""
    env = make_env(observation_keys=KEYS, layout="random", local_map_frontiers=True, local_map_scales=3)
    _drive(env, 400, seed=3)
    local = env.unwrapped.local_map
    memory = local.memory
    bit = (memory & 8).astype(bool)
    assert bit.sum() > 20
    assert np.array_equal(bit, frontier_cells(memory))
    for k, grid in enumerate(local.coarse, start=1):
        step = COARSENING ** k
        pooled = bit.reshape(grid.shape[0], step, grid.shape[1], step).any(axis=(1, 3))
        assert np.array_equal((grid & 8).astype(bool), pooled)


def test_frontier_channel_marks_where_unseen_floor_begins(make_env):
    """With the oracle pose, every frontier cell lies next to floor the robot has not seen
    (``CoverageMap``, the ground truth's visibility) and off the walls; the other channels are
    those of the map without frontiers."""
    from scipy.spatial import cKDTree

    for layout in ("office", "random"):
        env = make_env(observation_keys=KEYS, slam=None, layout=layout, local_map_frontiers=True, local_map_scales=2)
        plain = make_env(observation_keys=KEYS, slam=None, layout=layout, local_map_scales=2)
        per_view = len(channels(True))
        assert env.observation_space["local_map"].shape == (64, 64, 2 * per_view)
        frontier = [k * per_view + channels(True).index(FRONTIER_CHANNEL) for k in range(2)]
        others = [c for c in range(2 * per_view) if c not in frontier]
        obs, info = _drive(env, 300, seed=1)
        reference, _ = _drive(plain, 300, seed=1)
        assert np.array_equal(obs["local_map"][..., others], reference["local_map"])
        base = env.unwrapped
        resolution = base.configs.env.local_map_resolution
        points = _world_points(obs["local_map"], frontier[0], info["true_pose"], resolution)
        assert len(points) > 20
        grid, coverage = base.coverage.grid, base.coverage
        rows, cols = np.nonzero(grid.reachable & ~coverage.seen)
        unseen = cKDTree(grid.cell_centres(rows, cols))
        to_unseen, _ = unseen.query(points)
        assert to_unseen.max() <= 2.5 * resolution, to_unseen.max()
        walls = np.asarray(base.world.walls, dtype=float)
        assert _distance_to_walls(points, walls).min() > base.configs.world.wall_thickness / 2 + 0.75 * resolution
        # The coarse view's frontier cells (if any) border unseen floor at its own cell size.
        # The coarse view pools the fine frontiers (exactly, in the memory: the test above), so
        # it holds frontier cells, and they border unseen floor at its own cell size.
        coarse = _world_points(obs["local_map"], frontier[1], info["true_pose"], COARSENING * resolution)
        assert len(coarse) > 0
        assert unseen.query(coarse)[0].max() <= 2.5 * COARSENING * resolution
        # Free cells off the frontier mostly lie deep in seen floor.
        inner = (obs["local_map"][..., 0] > 0) & (obs["local_map"][..., frontier[0]] == 0)
        masked = obs["local_map"].copy()
        masked[..., 0] = 255 * inner
        to_unseen, _ = cKDTree(grid.cell_centres(rows, cols)).query(_world_points(masked, 0, info["true_pose"], resolution))
        assert np.median(to_unseen) > 3 * resolution
