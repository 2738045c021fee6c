"""The executive's feasibility check plans the whole pick in its perceived world."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.executive.feasibility import feasibility_from_settings
from bin_picking.executive.motion_check import MotionCheck, perceived_world
from bin_picking.executive.settings import load_executive_settings
from bin_picking.grasp import GraspCandidate
from bin_picking.hand_geometry import hand_profile
from bin_picking.motion_planning import top_down_pose
from bin_picking.outcomes import FeasibilityRejection, NoGraspCause, no_grasp_cause
from bin_picking.transforms import make_transform, rot_z

BASKET = BasketModel(pose=make_transform(rot_z(np.pi / 2), [0.6, 0.0, 0.01]),
                     inner_length=0.40, inner_width=0.30, wall_height=0.10,
                     wall_thickness=0.01)


def block_cloud(centre, size, spacing=0.005, seed=0):
    """Noisy points on the top and sides of an axis-aligned box (world m)."""
    rng = np.random.default_rng(seed)
    centre, half = np.asarray(centre, float), np.asarray(size, float) / 2.0
    u = np.arange(-half[0], half[0] + 1e-9, spacing)
    v = np.arange(-half[1], half[1] + 1e-9, spacing)
    w = np.arange(-half[2], half[2] + 1e-9, spacing)
    top = np.array([[x, y, half[2]] for x in u for y in v])
    sides = [np.array([[s * half[0], y, z] for y in v for z in w]) for s in (-1, 1)]
    sides += [np.array([[x, s * half[1], z] for x in u for z in w]) for s in (-1, 1)]
    points = np.vstack([top] + sides) + centre
    return points + rng.normal(0.0, 0.001, points.shape)


def perception(points):
    return SimpleNamespace(basket=BASKET, object_points=points, support_height=None)


@pytest.fixture(scope='module')
def check():
    settings = load_executive_settings()
    assert settings.check_reachability and settings.reachability == 'plan'
    return feasibility_from_settings(settings, hand_profile('pg70'), reachable=None)


def candidate(pose, width=0.06):
    return GraspCandidate(pose=pose, opening_width=width, score=1.0, planner='test',
                          finger_points=np.zeros((2, 3)))


def test_the_default_check_is_the_motion_plan(check):
    assert isinstance(check.checker.reachable, MotionCheck)
    block = block_cloud([0.6, 0.0, 0.06], [0.04, 0.04, 0.10])
    result = check(candidate(top_down_pose([0.6, 0.0, 0.09])), perception(block))
    assert result.feasible, result.reason
    assert result.reachability_checks == 1
    plan = check.checker.reachable.last_plan
    assert plan.feasible and set(plan.segments) == {'transit', 'approach', 'lift', 'transfer'}


def test_the_arm_against_the_cloud_is_checked_not_only_the_hand(check):
    """A shelf of points 20-24 cm above the grasp: the hand's swept boxes (7 cm of
    approach) do not reach it, the arm above the hand does at every variation."""
    block = block_cloud([0.6, 0.0, 0.06], [0.04, 0.04, 0.10])
    shelf = block_cloud([0.6, 0.0, 0.32], [0.5, 0.5, 0.04], spacing=0.008, seed=1)
    scene = perception(np.vstack([block, shelf]))
    grasp = candidate(top_down_pose([0.6, 0.0, 0.09]))
    sweep = check.scene_for(scene).sweep(grasp.pose, 0.06, 0.07)
    assert not sweep.collides
    result = check(grasp, scene)
    assert not result.feasible
    assert result.rejection_kinds
    assert all(kind.is_unreachable for kind in result.rejection_kinds)
    assert FeasibilityRejection.COLLISION_AT_GRASP in result.rejection_kinds
    assert 'cloud' in result.reason
    assert no_grasp_cause([result.rejection_kinds], 0) == NoGraspCause.UNREACHABLE


def test_out_of_reach_is_no_ik(check):
    far = block_cloud([1.5, 0.0, 0.06], [0.04, 0.04, 0.10])
    world = SimpleNamespace(basket=None, object_points=far, support_height=0.0)
    result = check(candidate(top_down_pose([1.5, 0.0, 0.09])), world)
    assert not result.feasible
    assert FeasibilityRejection.NO_IK in result.rejection_kinds


def test_perceived_world_puts_the_table_under_the_basket_or_the_objects():
    points = block_cloud([0.6, 0.0, 0.06], [0.04, 0.04, 0.10])
    world = perceived_world(perception(points))
    assert world.basket is BASKET and world.points is points
    assert world.table.centre[2] + world.table.half_extents[2] == pytest.approx(0.0, abs=1e-9)
    table_top = perceived_world(SimpleNamespace(basket=None, object_points=points,
                                                support_height=0.02))
    assert table_top.basket is None
    assert table_top.table.centre[2] + table_top.table.half_extents[2] == pytest.approx(0.02)
    assert np.allclose(table_top.table.centre[:2], [0.6, 0.0], atol=0.01)
