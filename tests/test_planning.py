"""The planner contract (bin_picking.planning): one validation for every planner, the search
region, merging, ``both``, and the PlanGrasps conversion. No ROS graph."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import PlanningError
from bin_picking.hand_geometry import hand_profile
from bin_picking.locomo_grasping import synthetic
from bin_picking.planning import (CombinedPlanner, make_planner, MAX_POINTS, object_request,
                                  PlanRequest, region_from_pose_and_size, search_region,
                                  UNBOUNDED_HEIGHT, validate_request)
from bin_picking.transforms import make_transform

PG70 = hand_profile('pg70')


def basket() -> BasketModel:
    return BasketModel(pose=make_transform(translation=(0.5, 0.0, 0.02)), inner_length=0.4,
                       inner_width=0.3, wall_height=0.1, wall_thickness=0.01)


def box_on_floor() -> np.ndarray:
    box = synthetic.box((0.04, 0.05, 0.06), 0.003, centre=(0.5, 0.0, 0.05))
    return synthetic.with_noise(box, 0.0005, 3)


@pytest.mark.parametrize('field, value, words', [
    ('frame_id', 'camera_optical', "'camera_optical'"),
    ('frame_id', '', 'empty frame_id'),
    ('opening', -0.01, 'gripper_opening'),
    ('opening', float('nan'), 'gripper_opening'),
    ('opening', 10.0, 'wider than the pg70'),
    ('time_budget', -1.0, 'time_budget'),
    ('time_budget', float('nan'), 'time_budget'),
    ('time_budget', float('inf'), 'time_budget'),
    ('max_tilt', float('nan'), 'max_tilt'),
    ('approach', np.array([np.nan, 0.0, -1.0]), 'approach'),
    ('basket_frame_id', 'camera', "basket is in frame 'camera'"),
])
def test_invalid_requests_are_refused_naming_the_field(field, value, words):
    request = PlanRequest(box_on_floor(), basket=basket(), basket_frame_id='world')
    setattr(request, field, value)
    with pytest.raises(PlanningError, match=words):
        validate_request(request, PG70)


def test_defaults_and_bounds_of_a_valid_request():
    points = np.concatenate([box_on_floor(), np.full((4, 3), np.nan)])
    valid = validate_request(PlanRequest(points, opening=0.0, time_budget=0.0, max_grasps=0,
                                         max_tilt=-1.0, approach=np.zeros(3)), PG70)
    assert valid.opening is None and valid.time_budget is None and valid.max_grasps is None
    assert valid.max_tilt is None and valid.approach is None
    assert np.isfinite(valid.points).all() and len(valid.points) == len(points) - 4
    tilted = validate_request(PlanRequest(points, approach=np.array([0.0, 0.0, -2.0])), PG70)
    assert np.allclose(tilted.approach, [0.0, 0.0, -1.0])
    many = np.random.default_rng(0).uniform(0.0, 0.5, size=(MAX_POINTS + 1000, 3))
    kept = len(validate_request(PlanRequest(many), PG70).points)
    assert abs(kept - MAX_POINTS) < 0.01 * MAX_POINTS
    with pytest.raises(PlanningError, match='millimetres'):
        validate_request(PlanRequest(points * 1000.0), PG70)
    huge = dataclasses.replace(basket(), wall_height=1e6)
    with pytest.raises(PlanningError, match='wall_height'):
        validate_request(PlanRequest(points, basket=huge), PG70)


def test_search_region_is_the_basket_volume_up_to_twice_the_walls():
    region = search_region(basket())
    assert search_region(None) is None
    np.testing.assert_allclose(region.centre, [0.5, 0.0, 0.12])
    np.testing.assert_allclose(region.half_extents, [0.2, 0.15, 0.1])
    assert region_from_pose_and_size(np.eye(4), (0.0, 0.0, 0.0)) is None
    with pytest.raises(PlanningError, match='all zero'):
        region_from_pose_and_size(np.eye(4), (0.3, 0.0, 0.1))
    with pytest.raises(PlanningError, match='all zero'):
        region_from_pose_and_size(np.eye(4), (0.3, -0.2, 0.1))
    no_height_limit = region_from_pose_and_size(np.eye(4), (0.3, 0.2, 0.0))
    assert no_height_limit.half_extents[2] == pytest.approx(UNBOUNDED_HEIGHT / 2)


@pytest.mark.parametrize('name', ['haf', 'locomo', 'baseline', 'both'])
def test_every_planner_follows_the_contract(name):
    planner = make_planner(name, PG70)
    assert planner.name == name and planner.hand is PG70
    request = object_request(box_on_floor(), PG70, basket(), 0.02)
    result = planner.plan(request)
    assert result.planner == name and result.planning_time > 0
    assert result.grasps, result.message
    assert 'total' not in result.stage_times
    assert all(g.planner in ('haf', 'locomo', 'baseline') for g in result.grasps)
    # no grasp is an empty result with a reason, not an exception
    empty = planner.plan(object_request(np.zeros((0, 3)), PG70, basket(), 0.02))
    assert empty.grasps == [] and empty.message
    with pytest.raises(PlanningError, match="'camera_optical'"):
        planner.plan(PlanRequest(box_on_floor(), frame_id='camera_optical'))


def test_both_merges_haf_and_locomo_on_one_scale():
    both = make_planner('both', PG70)
    assert isinstance(both, CombinedPlanner)
    result = both.plan(object_request(box_on_floor(), PG70, basket(), 0.02))
    planners = {g.planner for g in result.grasps}
    assert planners == {'haf', 'locomo'}, result.message
    merged = [g.details['merged_score'] for g in result.grasps]
    assert merged == sorted(merged, reverse=True)
    assert any(stage.startswith('haf.') for stage in result.stage_times)
    assert any(stage.startswith('locomo.') for stage in result.stage_times)
    assert set(r.planner for r in result.extras['members']) == {'haf', 'locomo'}


def test_plan_grasps_message_conversion_refuses_bad_fields():
    pytest.importorskip('bin_picking_interfaces')
    from bin_picking_interfaces.srv import PlanGrasps
    from bin_picking.ros_conversions import make_header, plan_request_from_msg, xyz_to_cloud
    points = box_on_floor().astype(np.float32)
    request = PlanGrasps.Request(cloud=xyz_to_cloud(points, make_header('world')))
    converted = plan_request_from_msg(request)
    assert converted.frame_id == 'world' and converted.region is None
    assert converted.basket is None and len(converted.points) == len(points)
    request.search_region_size.z = 0.3
    with pytest.raises(PlanningError, match='all zero'):
        plan_request_from_msg(request)
    request.search_region_size.x = request.search_region_size.y = 0.3
    request.search_region_pose.orientation.w = 1.0
    assert plan_request_from_msg(request).region is not None
    request.has_basket = True
    request.basket.header.frame_id = 'camera'
    request.basket.pose.orientation.w = 1.0
    request.basket.inner_length = request.basket.inner_width = 0.3
    request.basket.wall_height = request.basket.wall_thickness = 0.05
    converted = plan_request_from_msg(request)
    with pytest.raises(PlanningError, match="'camera'"):
        validate_request(converted, PG70)
    assert math.isclose(converted.basket.wall_height, 0.05)


@pytest.mark.parametrize('points, words', [
    (np.tile([[0.1, 0.0, 0.05]], (500, 1)), 'identical'),
    (box_on_floor() * 1e-6, 'micrometres'),
    (np.random.default_rng(4).choice([-3e38, 3e38], size=(200, 3)), 'garbage'),
])
def test_degenerate_clouds_are_refused_with_what_is_wrong(points, words):
    with pytest.raises(PlanningError, match=words):
        validate_request(PlanRequest(points), PG70)


def test_a_wrong_byte_order_flag_is_named():
    pytest.importorskip('bin_picking_interfaces')
    from bin_picking_interfaces.srv import PlanGrasps
    from bin_picking.ros_conversions import make_header, plan_request_from_msg, xyz_to_cloud
    request = PlanGrasps.Request(cloud=xyz_to_cloud(box_on_floor().astype(np.float32),
                                                    make_header('world')))
    request.cloud.is_bigendian = True
    with pytest.raises(PlanningError, match='is_bigendian = True looks wrong'):
        plan_request_from_msg(request)
