"""``GrowingRows``: rows appended one at a time, read whole as an array; and the map error the
environment reports from a map view it keeps between steps."""

import numpy as np
import pytest

from slam_gym import metrics
from slam_gym.growing_rows import GrowingRows


def test_rows_read_back_as_the_array_of_the_appended_rows():
    rng = np.random.default_rng(0)
    rows = GrowingRows((2, 2), capacity=1)
    expected = []
    for k in range(100):  # seven doublings
        row = rng.normal(size=(2, 2))
        rows.append(row)
        expected.append(row)
        assert len(rows) == k + 1
    assert np.array_equal(rows.view, np.array(expected)) and rows.view.dtype == float
    rows.view[3] = 0.0  # the view is the storage
    assert not rows.view[3].any()
    flags = GrowingRows((), bool)
    for k in range(40):
        flags.append(k % 3 == 0)
    assert np.array_equal(np.flatnonzero(flags.view), np.arange(0, 40, 3))
    assert len(GrowingRows((3,))) == 0 and GrowingRows((3,)).view.shape == (0, 3)
    with pytest.raises(ValueError, match="shape"):
        GrowingRows((3,)).append(5.0)  # would broadcast into [5, 5, 5]


@pytest.mark.parametrize("kwargs, steps", [({"slam": "appearance", "encoder_noise_deg_s": 40.0}, 2400),
                                           ({"slam": "ekf"}, 600)])
def test_reported_map_error_is_that_of_the_current_map_every_step(make_env, kwargs, steps):
    """The environment recomputes the map error and duplicate count only when the SLAM gives a
    new map view; whatever it keeps must be what the current view gives, step after step."""
    from tests.test_appearance_slam import drive_corridor_loop

    env = make_env(max_episode_steps=5000, **kwargs)
    checked = []

    class Checking:
        def step(self, action):
            out = env_step(action)
            view = env.unwrapped.estimated_map()
            checked.append((out[4]["map_error"], metrics.map_rmse(view.positions, view.true_positions),
                            out[4]["n_duplicate_features"], metrics.n_duplicates(view.true_ids)))
            return out

    env_step = env.step
    env.step = Checking().step
    drive_corridor_loop(env, steps)
    reported, actual, dup_reported, dup_actual = np.array(checked).T
    assert np.array_equal(reported, actual) and np.array_equal(dup_reported, dup_actual)
    assert len(np.unique(reported)) > 10  # the map changed many times over the drive
    if kwargs["slam"] == "appearance":  # its view is kept between steps and shared: nobody may change it
        with pytest.raises(ValueError, match="read-only"):
            env.unwrapped.estimated_map().positions[0] = 0.0
        with pytest.raises(ValueError, match="read-only"):
            env.unwrapped.slam.node_poses[0] = 0.0
