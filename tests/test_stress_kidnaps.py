"""The kidnaps of ``benchmarks/cml_stress.py`` set the robot down in a mapped place (issue 12,
item 3): a pose of its own route, old enough to be mapped, far enough to be a kidnap, with
features in view there."""

from __future__ import annotations

import importlib.util
import math
import os

import numpy as np

from slam_gym.slam_trace import SLAMTrace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cml_stress():
    spec = importlib.util.spec_from_file_location("cml_stress", os.path.join(ROOT, "benchmarks", "cml_stress.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_kidnap_sets_the_robot_down_on_its_own_mapped_route(tmp_path):
    stress = _cml_stress()
    cell = dict(layout="office", fov=68, noise=30, clutter=0, driver="plan", seed=0)
    steps, at = 420, 400
    path, kidnapped = stress.record(cell, steps, str(tmp_path), kidnap_at=(at,))
    trace = SLAMTrace.load(path)
    assert kidnapped == [at]
    poses = np.array([s.true_pose for s in trace.steps])  # row k: after step k (row 0: the reset)
    before, after = poses[at - 1], poses[at]
    jump = math.hypot(*(after[:2] - before[:2]))
    assert jump >= stress.KIDNAP_DISTANCE - 0.1  # less one step of motion
    # within one step's motion of a pose at least KIDNAP_AGE steps old, with its heading
    old = poses[1:at - stress.KIDNAP_AGE + 1]
    gap = np.hypot(old[:, 0] - after[0], old[:, 1] - after[1])
    heading = np.abs(np.angle(np.exp(1j * (old[:, 2] - after[2]))))
    close = np.flatnonzero((gap < 0.1) & (heading < 0.2))
    assert len(close), "the kidnap did not land on an earlier pose of the route"
    # where the robot was set down, it sees features of the map it built from there
    seen_before = {int(i) for s in trace.steps[:at] for i in s.true_ids if i >= 0}
    seen_after = [int(i) for s in trace.steps[at:at + 5] for i in s.true_ids if i >= 0]
    assert sum(i in seen_before for i in seen_after) >= 2
    # the plan driver carries on along the route from there, not into a wall towards its old waypoint
    assert math.hypot(*(poses[-1, :2] - after[:2])) > 0.3


def test_a_loss_is_judged_by_its_pairings_with_features_mapped_before_the_kidnap():
    """``_old_pairings``: from a wrong pose the filter maps what it sees and pairs it again
    rightly; only the pairings with features created before the kidnap (handles below
    ``features_created`` then) count, with their own wrong ones."""
    from slam_gym.slam_trace import ReplayResult

    stress = _cml_stress()
    handles = [np.array([1, 7]), np.array([8, 9]), np.array([2, 3, 9]), np.array([], dtype=np.int64)]
    wrong = [np.array([True, False]), np.array([False, False]), np.array([False, True, True]), np.zeros(0, bool)]
    result = ReplayResult(np.zeros((4, 3)), np.zeros((4, 3, 3)), {}, np.zeros(4, bool), np.zeros(4, bool),
                          handles, wrong, np.array([5, 8, 10, 10]))
    assert stress._old_pairings(result, slice(0, 4), 5) == (3, 2)
    assert stress._old_pairings(result, slice(1, 2), 5) == (0, 0)  # all with features mapped since
    assert result.pairings.tolist() == [2, 2, 3, 0] and result.wrong_pairings.tolist() == [1, 0, 2, 0]
