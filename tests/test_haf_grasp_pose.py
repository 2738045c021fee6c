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
    settings = dict(hand_profile='pg70', min_pad_overlap=0.01, clearance=0.004)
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
                                       min_pad_overlap_fraction=0.0), model=model)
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
