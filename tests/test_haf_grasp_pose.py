"""HAF grasp poses on round and thin objects (issue 14): the pads' reach on thin objects,
closing across the axis of elongated ones, tilt preference. Seeded synthetic clouds; the
planner tests use the shipped model and the PG70 (the cell's hand). No ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.haf_grasping.features import WINDOW
from bin_picking.haf_grasping.geometry import HafGeometry
from bin_picking.haf_grasping.planner import HafPlanner
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.planning import PlanRequest
from bin_picking.transforms import rot_z


@pytest.fixture(scope='module')
def model() -> HafModel:
    return HafModel.load(default_model_path())


def lying_cylinder(radius: float, length: float, yaw: float = 0.0, spacing: float = 0.002,
                   seed: int = 0) -> np.ndarray:
    """Points (world, m) of the upper half of a cylinder lying on the support z = 0 with its
    axis along x rotated by ``yaw`` about z, as a camera above sees it; 0.5 mm noise."""
    rng = np.random.default_rng(seed)
    xs = np.arange(-length / 2, length / 2 + 1e-9, spacing)
    angles = np.linspace(0.0, math.pi, max(8, int(math.pi * radius / spacing)))
    x, angle = np.meshgrid(xs, angles, indexing='ij')
    points = np.column_stack([x.ravel(), radius * np.cos(angle.ravel()),
                              radius + radius * np.sin(angle.ravel())])
    points = points @ rot_z(yaw).T
    return points + rng.normal(scale=0.0005, size=points.shape)


def plan_on_table(planner: HafPlanner, points: np.ndarray):
    """The request the executive makes on a table: object points only, support z = 0."""
    return planner.plan(PlanRequest(points=points, support_height=0.0,
                                    opening=planner.hand.max_opening))


def test_required_pad_overlap_is_relative_only_for_thin_objects():
    geometry = HafGeometry(load_haf_settings(hand_profile='pg70', min_pad_overlap=0.01,
                                             min_pad_overlap_fraction=0.6))
    assert geometry.required_pad_overlap(0.05) == pytest.approx(0.01)
    assert geometry.required_pad_overlap(0.012) == pytest.approx(0.0072)
    off = HafGeometry(load_haf_settings(hand_profile='pg70', min_pad_overlap=0.01,
                                        min_pad_overlap_fraction=0.0))
    assert off.required_pad_overlap(0.012) == pytest.approx(0.01)


def test_a_thin_lying_rod_is_feasible_below_its_axis_only_with_the_relative_overlap():
    """A 12 mm rod across the window: the fingertips stop at the support clearance (4 mm),
    8 mm below its top, past its axis (6 mm). The fixed 10 mm overlap refuses it."""
    settings = dict(hand_profile='pg70', min_pad_overlap=0.01, clearance=0.004,
                    support_clearance=0.004)
    window = np.zeros((1, WINDOW, WINDOW), dtype=np.float32)
    window[0, :, 6:8] = 0.012                    # the rod runs along x, across the closing y
    cell = 0.0068
    on = HafGeometry(load_haf_settings(min_pad_overlap_fraction=0.6, **settings))
    off = HafGeometry(load_haf_settings(min_pad_overlap_fraction=0.0, **settings))
    assert on.feasible_windows(window, 0.068, cell).tolist() == [True]
    assert off.feasible_windows(window, 0.068, cell).tolist() == [False]


@pytest.mark.parametrize('yaw_deg', [0.0, 50.0])
def test_closing_axis_alignment_of_a_lying_cylinder(yaw_deg):
    geometry = HafGeometry(load_haf_settings(hand_profile='pg70', axis_radius=0.04,
                                             min_axis_points=20))
    yaw = math.radians(yaw_deg)
    points = lying_cylinder(0.015, 0.12, yaw)
    axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.02]
    # grasp frame: +z down (approach), +y closing; closing across the axis
    pose[:3, :3] = np.column_stack([axis, np.cross([0.0, 0.0, -1.0], axis), [0, 0, -1.0]])
    along, elongation = geometry.closing_axis_alignment(pose, points, 0.032)
    assert along < 0.1 and elongation > 0.7
    # the same cylinder closed along its axis (a 60 mm one fits the stroke)
    short = lying_cylinder(0.015, 0.06, yaw)
    turned = pose.copy()
    turned[:3, :3] = np.column_stack([np.cross(axis, [0.0, 0.0, -1.0]), axis, [0, 0, -1.0]])
    along, elongation = geometry.closing_axis_alignment(turned, short, 0.066)
    assert along > 0.9 and elongation > 0.5


def test_closing_axis_alignment_of_a_ball_has_no_axis():
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    ball = 0.025 * directions[directions[:, 2] > 0] + [0.0, 0.0, 0.025]
    geometry = HafGeometry(load_haf_settings(hand_profile='pg70'))
    pose = np.eye(4)
    pose[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    pose[:3, 3] = [0.0, 0.0, 0.03]
    _, elongation = geometry.closing_axis_alignment(pose, ball, 0.052)
    assert elongation < 0.3


@pytest.mark.parametrize('yaw_deg', [0.0, 35.0, 80.0])
def test_lying_cylinder_is_grasped_straight_across_its_axis_with_pads_at_mid_height(
        model, yaw_deg):
    planner = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0),
                         model=model)
    radius = 0.016
    yaw = math.radians(yaw_deg)
    result = plan_on_table(planner, lying_cylinder(radius, 0.11, yaw, seed=int(yaw_deg)))
    assert result.grasps, result.message
    best = result.grasps[0]
    assert best.tilt == pytest.approx(0.0)
    axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert abs(float(best.closing_axis @ axis)) < math.cos(math.radians(70))
    # the pads (TCP +- 20 mm along the vertical approach) span the cylinder's axis height
    pad_half = planner.hand.pad_length / 2
    tcp_z = float(best.position[2])
    assert tcp_z - pad_half < radius - 0.004 and tcp_z + pad_half > radius + 0.004
    assert abs(float(best.position[:2] @ axis[:2])) < 0.03


def test_thin_lying_rod_gets_straight_grasps_below_its_axis(model):
    """A 12 mm pen: with the fixed 10 mm pad overlap only tilted grasps were left (in the
    cell such grasps closed obliquely on pens and squeezed them out); now there are
    straight grasps too, with the fingertips below the pen's axis."""
    planner = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0),
                         model=model)
    yaw = math.radians(20.0)
    points = lying_cylinder(0.006, 0.14, yaw, spacing=0.0015, seed=5)
    result = plan_on_table(planner, points)
    straight = [g for g in result.grasps if abs(g.tilt) < 1e-9]
    assert straight, result.message
    for grasp in straight:
        fingertip_z = float(grasp.position[2]) + planner.hand.fingertip_z * float(
            grasp.pose[2, 2])
        assert fingertip_z < 0.006                   # below the pen's axis
    old = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0,
                                       min_pad_overlap_fraction=0.0, support_clearance=0.004),
                     model=model)
    before = plan_on_table(old, points)
    assert all(g.tilt > 0.1 for g in before.grasps)


def test_a_lying_cylinder_wider_than_the_stroke_is_not_pinched_above_its_widest_section(model):
    """72 mm across, 68 mm stroke: the fingers only get down to the upper flanks, where the
    squeeze pushes the cylinder out downwards. Without the widening check HAF grasped it
    across like that; with it no grasp closes across it."""
    radius, yaw = 0.036, math.radians(10.0)
    points = lying_cylinder(radius, 0.12, yaw, seed=2)
    axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])

    def across(planner):
        result = plan_on_table(planner, points)
        # across the body (within 20 deg), away from the flat ends
        return [g for g in result.grasps
                if abs(float(g.closing_axis @ axis)) < math.cos(math.radians(70))
                and abs(float(g.position[:2] @ axis[:2])) < 0.045]
    old = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0,
                                       widening_check_depth=0.0), model=model)
    new = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0), model=model)
    pinched = across(old)
    assert pinched and all(float(g.position[2]) - new.hand.pad_length / 2 > radius
                           for g in pinched)
    assert across(new) == []


def test_finger_bound_lowers_the_clearance_only_over_bare_support_next_to_low_objects():
    geometry = HafGeometry(load_haf_settings(hand_profile='pg70', clearance=0.004,
                                             support_clearance=0.002))
    heights = np.array([0.0, 0.003, 0.02])
    assert geometry.finger_bound(heights, True).tolist() == pytest.approx(
        [0.002, 0.007, 0.024])
    # beside a taller object (a bowl, whose flank may hide under its rim) as before
    assert geometry.finger_bound(heights, False).tolist() == pytest.approx(
        [0.004, 0.007, 0.024])
    same = HafGeometry(load_haf_settings(hand_profile='pg70', clearance=0.004,
                                         support_clearance=0.004))
    assert same.finger_bound(heights[:2], True).tolist() == pytest.approx([0.004, 0.007])


def test_a_9mm_pen_is_feasible_only_with_fingertips_close_to_the_bare_support():
    """A 9 mm pen (household-train rod_000, rod_005; 8-9 mm, below the former 10 mm
    min_object_height): the pads must reach 0.6 x 9 = 5.4 mm
    below its top, so the fingertips at most 3.6 mm above the table. With 4 mm above the
    bare support only tilted grasps were left (they slipped in the cell); 2 mm allows a
    straight grasp. Something observed under a finger still keeps the 4 mm clearance."""
    window = np.zeros((1, WINDOW, WINDOW), dtype=np.float32)
    window[0, :, 6:8] = 0.009                    # the pen runs along x, across the closing y
    cell = 0.0068
    settings = dict(hand_profile='pg70', clearance=0.004, min_pad_overlap_fraction=0.6)
    low = HafGeometry(load_haf_settings(support_clearance=0.002, min_object_height=0.006,
                                        **settings))
    old = HafGeometry(load_haf_settings(support_clearance=0.004, min_object_height=0.006,
                                        **settings))
    assert low.feasible_windows(window, 0.068, cell).tolist() == [True]
    assert old.feasible_windows(window, 0.068, cell).tolist() == [False]
    # a 9 mm pen is not even a candidate with the former 10 mm min_object_height
    unseen = HafGeometry(load_haf_settings(support_clearance=0.002, min_object_height=0.01,
                                           **settings))
    assert unseen.feasible_windows(window, 0.068, cell).tolist() == [False]
    regions = low.window_footprints(0.068, cell)
    blocked = window.copy()
    blocked[0][regions['finger_pos']] = 0.001    # a 1 mm flat thing under one finger
    assert low.feasible_windows(blocked, 0.068, cell).tolist() == [False]


def test_grasped_height_is_the_top_between_the_pads_above_the_support():
    geometry = HafGeometry(load_haf_settings(hand_profile='pg70'))
    points = lying_cylinder(0.0055, 0.12, 0.0, seed=3) + np.array([0.0, 0.0, 0.1])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    pose[:3, 3] = [0.0, 0.0, 0.1 + 0.022]        # straight down, fingertips 2 mm up
    height = geometry.grasped_height(pose, points, 0.02, np.array([0.0, 0.0, 0.1]),
                                     np.array([0.0, 0.0, 1.0]))
    assert height == pytest.approx(0.011, abs=0.0015)
    away = pose.copy()
    away[:3, 3] = [0.0, 0.1, 0.122]              # nothing between the pads
    assert geometry.grasped_height(away, points, 0.02, np.array([0.0, 0.0, 0.1]),
                                   np.array([0.0, 0.0, 1.0])) == 0.0


def test_an_11mm_pen_is_grasped_straight_not_tilted(model):
    """An 11 mm pen (household-train rod_004, rod_006): HAF ranked 40 deg tilted grasps
    first (they slipped in the cell; the straight one held). On a low object a tilted
    grasp now loses low_object_tilt_penalty per rad, so the straight one is first."""
    points = lying_cylinder(0.0055, 0.14, math.radians(20.0), spacing=0.0015, seed=5)

    def best(penalty):
        planner = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0,
                                               low_object_tilt_penalty=penalty), model=model)
        result = plan_on_table(planner, points)
        assert result.grasps, result.message
        return result.grasps
    assert best(0.0)[0].tilt > 0.3
    grasps = best(0.6)
    assert grasps[0].tilt == pytest.approx(0.0)
    tilted = [g for g in grasps if g.tilt > 0.1]
    assert all(g.details['grasped_height'] < 0.02 for g in tilted)
