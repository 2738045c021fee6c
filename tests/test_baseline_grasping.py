"""The geometric baseline planner on seeded synthetic clouds."""
import numpy as np
import pytest

from bin_picking.baseline_grasping import plan_baseline_grasps
from bin_picking.grasp import PlanningError
from bin_picking.hand_geometry import hand_profile


def _box_top(centre, size_x, size_y, height, spacing=0.003, seed=0):
    rng = np.random.default_rng(seed)
    xs = np.arange(-size_x / 2, size_x / 2, spacing)
    ys = np.arange(-size_y / 2, size_y / 2, spacing)
    grid = np.array(np.meshgrid(xs, ys)).reshape(2, -1).T
    top = np.column_stack([grid + centre[:2], np.full(len(grid), height)])
    return top + rng.normal(0, 0.0005, top.shape)


def test_box_is_grasped_across_its_short_side_near_its_centre():
    cloud = _box_top([0.6, 0.1, 0], 0.10, 0.04, 0.05)
    grasps = plan_baseline_grasps(cloud, hand_profile('pg70'), support_height=0.0)
    best = grasps[0]
    assert np.linalg.norm(best.position[:2] - [0.6, 0.1]) < 0.005
    assert abs(best.closing_axis[1]) > 0.99          # closes along y, the 4 cm side
    assert best.approach[2] == pytest.approx(-1.0)
    assert 0.04 < best.opening_width <= 0.068
    assert best.position[2] > 0.02                    # fingertips stay above the support


def test_highest_object_first_and_too_wide_objects_skipped():
    low = _box_top([0.5, 0.0, 0], 0.05, 0.03, 0.03)
    high = _box_top([0.7, 0.0, 0], 0.05, 0.03, 0.08, seed=1)
    wide = _box_top([0.6, 0.2, 0], 0.12, 0.12, 0.12, seed=2)   # wider than the pg70 stroke
    grasps = plan_baseline_grasps(np.vstack([low, high, wide]), hand_profile('pg70'), 0.0)
    assert np.linalg.norm(grasps[0].position[:2] - [0.7, 0.0]) < 0.01
    assert all(np.linalg.norm(g.position[:2] - [0.6, 0.2]) > 0.03 for g in grasps)


def test_empty_cloud_is_refused():
    with pytest.raises(PlanningError, match='object points'):
        plan_baseline_grasps(np.zeros((0, 3)), hand_profile('pg70'), 0.0)
