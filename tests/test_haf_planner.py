"""The HAF planner with the shipped model: synthetic boxes, the real haf_grasping clouds,
bad input. No ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import PlanningError
from bin_picking.haf_grasping.geometry import basket_wall_points
from bin_picking.haf_grasping.planner import HafPlanner
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.hand_geometry import hand_profile
from bin_picking.planning import (PlanRequest, region_from_pose_and_size, search_region,
                                  UNBOUNDED_HEIGHT)
from bin_picking.transforms import make_transform, rot_z


@pytest.fixture(scope='module')
def model() -> HafModel:
    return HafModel.load(default_model_path())


@pytest.fixture(scope='module')
def planner(model) -> HafPlanner:
    # no time budget cut on a loaded test machine: the searched grids are asserted below
    # the HAF paper's hand (the cell's default hand is the PG70)
    return HafPlanner(load_haf_settings(time_budget=600.0, hand_profile='sensorhand'),
                      model=model)


def box_scene(size, centre_xy=(0.0, 0.0), yaw=0.0, floor_half=0.2, spacing=0.003,
              seed=0) -> np.ndarray:
    """Points of a box (full ``size`` m) standing on a flat floor at z = 0, seen from above:
    top face, four sides and the floor around it, with 1 mm noise."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size

    def grid(a, b):
        u, v = np.meshgrid(np.arange(-a / 2, a / 2 + 1e-9, spacing),
                           np.arange(-b / 2, b / 2 + 1e-9, spacing), indexing='ij')
        return u.ravel(), v.ravel()
    parts = []
    u, v = grid(sx, sy)
    parts.append(np.column_stack([u, v, np.full(u.size, sz)]))
    for axis, length in ((0, sx), (1, sy)):
        other = sy if axis == 0 else sx
        w, h = grid(other, sz)
        for sign in (-1, 1):
            side = np.zeros((w.size, 3))
            side[:, axis] = sign * length / 2
            side[:, 1 - axis] = w
            side[:, 2] = h + sz / 2
            parts.append(side)
    box = np.concatenate(parts)
    fu, fv = grid(2 * floor_half, 2 * floor_half)
    floor = np.column_stack([fu, fv, np.zeros(fu.size)])
    floor = floor[(np.abs(floor[:, 0]) > sx / 2 + 0.004) | (np.abs(floor[:, 1]) > sy / 2 + 0.004)]
    points = np.concatenate([box, floor]) @ rot_z(yaw).T
    points[:, :2] += centre_xy
    return points + rng.normal(scale=0.001, size=points.shape)


def region_at(centre_xy, size=(0.3, 0.3, 0.0)):
    """A search region around ``centre_xy``; a zero height does not crop in z."""
    return dict(region=region_from_pose_and_size(
        make_transform(None, [centre_xy[0], centre_xy[1], 0.0]),
        (size[0], size[1], size[2] or UNBOUNDED_HEIGHT)))


@pytest.mark.parametrize('yaw_deg', [0.0, 30.0, 75.0])
def test_box_on_a_floor_is_grasped_across_its_short_side_near_its_centre(planner, yaw_deg):
    yaw = math.radians(yaw_deg)
    centre = (0.4, -0.1)
    points = box_scene((0.06, 0.13, 0.08), centre, yaw)
    result = planner.plan(PlanRequest(points=points, **region_at(centre)))
    assert result.grasps, result.message
    best = result.grasps[0]
    short_axis = rot_z(yaw)[:, 0]
    # closing across the short side: within one roll step (15 deg) of the box's x axis
    assert abs(float(best.closing_axis @ short_axis)) > math.cos(math.radians(16))
    assert np.linalg.norm(best.position[:2] - centre) < 0.025
    assert best.approach @ np.array([0, 0, -1.0]) > math.cos(math.radians(1))
    assert 0.02 < best.position[2] < 0.08            # the pads straddle the box's upper part
    assert best.planner == 'haf' and best.opening_width == pytest.approx(0.10)
    assert 0.055 < best.details['closed_width'] <= 0.10
    scores = [g.score for g in result.grasps]
    assert scores == sorted(scores, reverse=True)


def test_box_too_wide_for_the_hand_is_only_pinched_at_its_corners(planner):
    # 14 x 16 cm: no side fits the 10 cm opening; only a corner fits between the fingers
    points = box_scene((0.14, 0.16, 0.06), (0.0, 0.0))
    result = planner.plan(PlanRequest(points=points, max_tilt=0.0, **region_at((0.0, 0.0))))
    corners = np.array([[sx * 0.07, sy * 0.08] for sx in (-1, 1) for sy in (-1, 1)])
    for grasp in result.grasps:
        assert np.min(np.linalg.norm(corners - grasp.position[:2], axis=1)) < 0.04
        # never across a side: the closing axis is diagonal
        assert min(abs(grasp.closing_axis[0]), abs(grasp.closing_axis[1])) > math.sin(
            math.radians(20))
    wide = planner.plan(PlanRequest(points=box_scene((0.30, 0.30, 0.06), (0.0, 0.0)),
                                    max_tilt=0.0, **region_at((0.0, 0.0), (0.1, 0.1, 0.0))))
    assert wide.grasps == [] and wide.message.startswith('no grasp found')


def test_pg70_scales_the_window_and_grasps_a_small_box(model):
    settings = load_haf_settings(hand_profile='pg70')
    planner = HafPlanner(settings, model=model)
    assert planner.cell_size_for(planner.opening_for(0.0)) == pytest.approx(0.0068)
    points = box_scene((0.04, 0.09, 0.06), (0.0, 0.0), spacing=0.002)
    result = planner.plan(PlanRequest(points=points, **region_at((0.0, 0.0), (0.2, 0.2, 0))))
    assert result.grasps, result.message
    best = result.grasps[0]
    assert best.opening_width == pytest.approx(0.068)
    assert abs(best.closing_axis[0]) > math.cos(math.radians(16))
    assert np.linalg.norm(best.position[:2]) < 0.02


def closed_finger_points_inside(grasp, points, hand) -> int:
    """Number of cloud points inside the finger boxes closed to the grasp's finger points."""
    width = float(np.linalg.norm(grasp.finger_points[1] - grasp.finger_points[0]))
    local = (points - grasp.pose[:3, 3]) @ grasp.pose[:3, :3]
    return int(sum(box.contains(local).sum() for box in hand.finger_boxes(width)))


@pytest.mark.parametrize('name', ['pcd2.pcd', 'table1_mult_obj.pcd'])
def test_real_haf_clouds_best_grasp_on_an_object_with_free_fingers(planner, haf_pcd_dir, name):
    open3d = pytest.importorskip('open3d')
    points = np.asarray(open3d.io.read_point_cloud(str(haf_pcd_dir / name)).points)
    assert len(points) > 1000
    result = planner.plan(PlanRequest(points=points))
    assert result.grasps, result.message
    best = result.grasps[0]
    support = 0.0                                    # table at z = 0 in both clouds
    assert best.position[2] >= support + 0.02        # on an object, not on the table
    assert float(np.min(best.finger_points[:, 2])) >= support + 0.02
    # the object is really between the fingers: points lie between the pads
    local = (points - best.pose[:3, 3]) @ best.pose[:3, :3]
    hand = planner.hand
    between = ((np.abs(local[:, 0]) <= hand.finger_width / 2)
               & (np.abs(local[:, 1]) <= best.details['closed_width'] / 2)
               & (np.abs(local[:, 2]) <= hand.pad_length / 2))
    assert between.sum() >= 5
    for grasp in result.grasps[:5]:
        assert closed_finger_points_inside(grasp, points, hand) == 0


def test_bad_input_raises_planning_error_no_grasp_is_an_empty_result(planner):
    points = box_scene((0.06, 0.13, 0.08))
    # valid requests without a grasp: an empty result with the reason
    for request, reason in ((PlanRequest(points=np.zeros((0, 3))), 'valid points'),
                            (PlanRequest(points=points[:5]), 'valid points'),
                            (PlanRequest(points=points, **region_at((3.0, 3.0))),
                             'holds 0 cloud points')):
        result = planner.plan(request)
        assert result.grasps == [] and reason in result.message
        assert result.message.startswith('no grasp found')
    # unusable requests: PlanningError naming the problem
    nan_pose = make_transform(None, [np.nan, 0.0, 0.0])
    with pytest.raises(PlanningError, match='NaN'):
        region_from_pose_and_size(nan_pose, (0.3, 0.3, 0.1))
    with pytest.raises(PlanningError, match='finite'):
        region_from_pose_and_size(np.eye(4), (np.nan, 0.3, 0.1))
    with pytest.raises(PlanningError, match='wider than the sensorhand'):
        planner.plan(PlanRequest(points=points, opening=0.2))
    with pytest.raises(PlanningError, match='max_region_extent'):
        planner.plan(PlanRequest(points=points, **region_at((0.0, 0.0), (3.0, 0.3, 0.0))))
    with pytest.raises(PlanningError, match="'camera_optical'"):
        planner.plan(PlanRequest(points=points, frame_id='camera_optical'))
    # NaN points are dropped, not fatal
    with_nan = np.concatenate([points, np.full((10, 3), np.nan)])
    assert planner.plan(PlanRequest(points=with_nan, **region_at((0.0, 0.0)))).grasps


def test_tilted_search_returns_tilted_approaches_and_respects_max_tilt(planner):
    points = box_scene((0.06, 0.13, 0.08))
    request = PlanRequest(points=points, max_grasps=200, **region_at((0.0, 0.0)))
    result = planner.plan(request)
    tilts = {round(math.degrees(g.tilt)) for g in result.grasps}
    assert {g.roll for g in result.grasps}
    assert len(result.extras['grids']) == 36
    for grasp in result.grasps:
        # approach = tilt from straight down, recorded in the candidate
        angle = math.degrees(math.acos(-grasp.approach[2]))
        assert angle == pytest.approx(math.degrees(grasp.tilt), abs=0.5)
    assert tilts <= {0, 20, 40}
    limited = planner.plan(PlanRequest(points=points, max_tilt=math.radians(5),
                                       **region_at((0.0, 0.0))))
    assert len(limited.extras['grids']) == 12
    assert all(abs(g.tilt) < 1e-9 for g in limited.grasps)
    assert hand_profile('sensorhand').max_opening == pytest.approx(0.10)


def test_basket_walls_are_obstacles_never_grasped(planner):
    basket = BasketModel(pose=make_transform(None, [0.6, 0.0, 0.01]), inner_length=0.4,
                         inner_width=0.3, wall_height=0.1, wall_thickness=0.01)
    points = box_scene((0.06, 0.13, 0.08), (0.6, 0.0), floor_half=0.0)
    points = points[points[:, 2] > 0.005] + np.array([0.0, 0.0, 0.01])
    # a region reaching over the rim: vertices on the walls are candidates too
    request = PlanRequest(points=points,
                          region=region_from_pose_and_size(basket.pose,
                                                           (0.5, 0.4, UNBOUNDED_HEIGHT)),
                          basket=basket, max_grasps=20, max_tilt=0.0)
    result = planner.plan(request)
    assert result.grasps, result.message
    walls = basket_wall_points(basket, 0.004)
    hand = planner.hand
    for grasp in result.grasps:
        local = (walls - grasp.pose[:3, 3]) @ grasp.pose[:3, :3]
        for box in hand.collision_boxes(grasp.opening_width) + [
                hand.closing_volume(grasp.opening_width)]:
            assert not box.contains(local).any(), box.name
    best = result.grasps[0]
    assert np.linalg.norm(best.position[:2] - [0.6, 0.0]) < 0.03


def test_a_low_object_is_found_although_the_basket_walls_look_like_ridges(model):
    # Vertices on the walls' tops look like great grasps to the SVM (a long ridge between
    # two drops); when they filled the refinement pool, a basket with only low objects
    # left ended "no grasp found" (household-train empty-basket, seed 200). A grasp centre
    # on a wall is never a candidate.
    basket = BasketModel(pose=make_transform(None, [0.6, 0.0, 0.01]), inner_length=0.4,
                         inner_width=0.3, wall_height=0.1, wall_thickness=0.0085)
    points = box_scene((0.03, 0.05, 0.03), (0.66, 0.08), floor_half=0.0)
    points = points[points[:, 2] > 0.004] + np.array([0.0, 0.0, 0.01])
    pg70 = HafPlanner(load_haf_settings(time_budget=600.0, max_refined=60), model=model)
    request = PlanRequest(points=points, region=search_region(basket), basket=basket,
                          max_grasps=5, max_tilt=0.0)
    result = pg70.plan(request)
    assert result.grasps, result.message
    assert all(np.linalg.norm(g.position[:2] - [0.66, 0.08]) < 0.03 for g in result.grasps)
    # the candidates classified are the object's, not the walls': no candidate vertex
    # within half a cell of a wall point (in each grid's frame)
    walls = basket_wall_points(basket, pg70.settings.basket_point_spacing)
    for grid in result.extras['grids'][:6]:
        xy = grid.grid.vertex_xy(grid.vertex_i, grid.vertex_j)
        walls_g = ((walls - grid.pivot) @ grid.world_r_g)[:, :2]
        gap = np.min(np.linalg.norm(xy[:, None, :] - walls_g[None, :, :], axis=2), axis=1)
        assert gap.min() > 0.5 * grid.grid.cell_size
