"""Grasp execution in the simulated cell (no ROS): outcomes, put-down, bad requests."""
from __future__ import annotations

import time

import numpy as np
import pytest

from bin_picking.transforms import make_transform, rot_x, rot_y, rot_z
from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings

TOP_DOWN = rot_y(np.pi)      # grasp z = world -z, grasp y = world y, grasp x = world -x


@pytest.fixture(scope='module')
def arm_cell():
    """The default cell: KUKA iiwa with the pg70 hand, kinect, basket."""
    with SimCell(load_cell_settings(floating_hand=False)) as cell:
        yield cell


@pytest.fixture(scope='module')
def hand_cell():
    """A floating-hand cell (no arm)."""
    with SimCell(load_cell_settings(floating_hand=True)) as cell:
        yield cell


def cube_in_basket_centre(cell, seed: int = 0, yaw: float = 0.0) -> np.ndarray:
    """Reset with one 5 cm cube and put it flat at the basket centre; its world pose."""
    cell.reset(seed=seed, object_count=1, object_set='cube')
    floor = cell.basket.pose
    pose = make_transform(floor[:3, :3] @ rot_z(yaw), floor[:3, 3] + floor[:3, 2] * 0.0251)
    cell.set_object_pose('cube_small', pose)
    return cell.object_pose(cell.body_of('cube_small'))


def top_down_grasp(position, yaw: float = 0.0, depth: float = 0.0) -> np.ndarray:
    """A top-down grasp at ``position`` (world, m) with the closing axis at ``yaw``."""
    return make_transform(rot_z(yaw) @ TOP_DOWN, np.asarray(position) + [0, 0, -depth])


def state_snapshot(cell):
    return [(o.name, o.pose.copy()) for o in cell.scene_state().objects]


@pytest.mark.parametrize('cell_name', ['arm_cell', 'hand_cell'])
def test_cube_with_a_good_pose_succeeds_and_shifted_5cm_is_empty(request, cell_name):
    cell = request.getfixturevalue(cell_name)
    cube = cube_in_basket_centre(cell, yaw=0.3)
    grasp = top_down_grasp(cube[:3, 3], yaw=0.3)
    outcome = cell.execute_grasp(grasp, 0.068)
    assert outcome.outcome == 'success', outcome.message
    assert outcome.reachable and outcome.held_objects == ['cube_small']
    assert 0.048 < outcome.final_opening < 0.0505          # the 5 cm cube is between the pads
    assert outcome.lifted_height > 0.19
    state = cell.scene_state()
    assert state.objects_in_basket == 0 and state.objects_removed == 1
    assert not state.basket.inside_mask(state.objects[0].pose[:3, 3][None])[0]

    cube = cube_in_basket_centre(cell, yaw=0.3)
    shifted = grasp.copy()
    shifted[:3, 3] += 0.05 * grasp[:3, 0]        # along the finger width: beside the cube
    outcome = cell.execute_grasp(shifted, 0.068)
    assert outcome.outcome == 'empty_grasp', outcome.message
    assert outcome.phase == 'close'
    assert outcome.held_objects == [] and outcome.final_opening < 0.002
    state = cell.scene_state()
    assert state.objects_in_basket == 1 and state.objects_removed == 0
    np.testing.assert_allclose(state.objects[0].pose[:3, 3], cube[:3, 3], atol=0.003)


@pytest.mark.parametrize('cell_name', ['arm_cell', 'hand_cell'])
def test_fingers_landing_on_the_cube_is_a_collision_on_approach(request, cell_name):
    """The arm's planner lets the fingers enter the objects' cloud on the straight approach
    (they straddle the object there); the physics finds the finger on the cube."""
    cell = request.getfixturevalue(cell_name)
    cube = cube_in_basket_centre(cell)
    grasp = top_down_grasp(cube[:3, 3])
    grasp[:3, 3] += 0.05 * grasp[:3, 1]          # along the closing axis: a finger on top
    outcome = cell.execute_grasp(grasp, 0.068)
    assert outcome.outcome == 'collision_on_approach', outcome.message
    assert 'cube_small' in outcome.message and outcome.touched_objects == ['cube_small']
    assert outcome.phase in ('pre_grasp', 'approach')


def test_hand_pushed_into_the_basket_floor_is_refused_by_the_planner(arm_cell):
    cube_in_basket_centre(arm_cell)
    before = arm_cell.arm.joints()
    floor = arm_cell.basket.pose[:3, 3]
    corner = floor + arm_cell.basket.pose[:3, :3] @ [0.12, 0.09, 0.0]
    outcome = arm_cell.execute_grasp(top_down_grasp(corner, depth=0.01), 0.05)
    assert outcome.outcome == 'unreachable', outcome.message
    assert outcome.plan_failure == 'collision_at_grasp'
    assert 'basket' in outcome.message
    np.testing.assert_array_equal(before, arm_cell.arm.joints())


def test_hand_pushed_into_the_basket_floor_is_a_collision(hand_cell):
    cube_in_basket_centre(hand_cell)
    floor = hand_cell.basket.pose[:3, 3]
    corner = floor + hand_cell.basket.pose[:3, :3] @ [0.12, 0.09, 0.0]
    outcome = hand_cell.execute_grasp(top_down_grasp(corner, depth=0.01), 0.05)
    assert outcome.outcome == 'collision_on_approach', outcome.message
    assert 'basket' in outcome.message and 'basket' in outcome.touched_objects


def test_two_boxes_side_by_side_are_multiple_objects(hand_cell):
    hand_cell.reset(seed=0, object_count=1, object_set='cube', table_top=True)
    hand_cell.set_object_pose('cube_small', make_transform(None, [0.3, 0.4, 0.0251]))
    for name, y in (('left', -0.0151), ('right', 0.0151)):
        hand_cell.add_box(name, [0.03, 0.03, 0.04], [0.6, y, 0.02], mass=0.05)
    hand_cell.settle(240)
    outcome = hand_cell.execute_grasp(top_down_grasp([0.6, 0.0, 0.03]), 0.068)
    assert outcome.outcome == 'multiple_objects', outcome.message
    assert sorted(outcome.held_objects) == ['left', 'right']
    assert hand_cell.scene_state().objects_removed == 2


@pytest.mark.parametrize('mass, expected', [
    (3.5, 'success'), (4.5, 'slipped'), (8.0, 'slipped')])
def test_the_grip_holds_up_to_the_coulomb_limit(hand_cell, mass, expected):
    """2 fingers x 20 N x mu 1.0 = 40 N of friction hold 4.08 kg against gravity."""
    hand_cell.reset(seed=0, object_count=1, object_set='cube', table_top=True)
    hand_cell.set_object_pose('cube_small', make_transform(None, [0.3, 0.4, 0.0251]))
    hand_cell.add_box('anvil', [0.04, 0.04, 0.05], [0.6, 0.0, 0.025], mass=mass)
    hand_cell.settle(240)
    outcome = hand_cell.execute_grasp(top_down_grasp([0.6, 0.0, 0.03]), 0.06)
    assert outcome.outcome == expected, outcome.message
    assert outcome.touched_objects == ['anvil']
    if expected == 'slipped':
        assert outcome.held_objects == []
        assert hand_cell.scene_state().objects_removed == 0
    else:
        assert outcome.held_objects == ['anvil'] and outcome.lifted_height > 0.18


def test_unreachable_pose_and_check_only_move_nothing(arm_cell):
    cube = cube_in_basket_centre(arm_cell)
    before = state_snapshot(arm_cell)
    far = top_down_grasp([1.6, 0.0, 0.05])
    outcome = arm_cell.execute_grasp(far, 0.05)
    assert outcome.outcome == 'unreachable' and not outcome.reachable
    assert outcome.phase == 'reachability'
    assert 'inverse kinematics' in outcome.message and outcome.plan_failure == 'no_ik'
    check = arm_cell.execute_grasp(top_down_grasp(cube[:3, 3]), 0.068, check_only=True)
    assert check.reachable and check.outcome == 'success'
    assert 'check only' in check.message and check.duration < 5.0   # planned, not moved
    after = state_snapshot(arm_cell)
    for (name_a, pose_a), (name_b, pose_b) in zip(before, after):
        assert name_a == name_b
        np.testing.assert_array_equal(pose_a, pose_b)


@pytest.mark.parametrize('pose, width, message', [
    (np.full((4, 4), np.nan), 0.05, 'NaN'),
    (make_transform(rot_x(0.2) * 1.1, [0.6, 0, 0.1]), 0.05, 'rigid'),
    (np.eye(3), 0.05, '4x4'),
    (top_down_grasp([0.6, 0.0, 0.05]), 0.09, 'exceeds the pg70 stroke'),
    (top_down_grasp([0.6, 0.0, 0.05]), float('nan'), 'not finite'),
    (top_down_grasp([0.6, 0.0, 0.05]), -0.01, 'negative'),
])
def test_bad_grasp_requests_raise_and_leave_the_scene_unchanged(arm_cell, pose, width,
                                                                message):
    cube_in_basket_centre(arm_cell)
    before = state_snapshot(arm_cell)
    hand_before = arm_cell.hand_body.tcp_pose()
    with pytest.raises(ValueError, match=message):
        arm_cell.execute_grasp(pose, width)
    after = state_snapshot(arm_cell)
    np.testing.assert_array_equal(np.array([p for _, p in before]),
                                  np.array([p for _, p in after]))
    np.testing.assert_array_equal(hand_before, arm_cell.hand_body.tcp_pose())


def test_floating_hand_trial_on_a_single_object_is_fast(hand_cell):
    cube = cube_in_basket_centre(hand_cell)
    started = time.process_time()     # CPU time: the shared test machine may be loaded
    outcome = hand_cell.execute_grasp(top_down_grasp(cube[:3, 3]), 0.068)
    cpu = time.process_time() - started
    assert outcome.outcome == 'success'
    assert outcome.simulated_time > 2.5          # approach, close, lift 20 cm, hold 2 s
    assert cpu < 0.8                             # about 0.2 s measured here


def test_sensorhand_profile_grasps_a_wider_object():
    settings = load_cell_settings(floating_hand=True, hand_profile='sensorhand')
    with SimCell(settings) as cell:
        assert cell.hand.max_opening == pytest.approx(0.10)
        cell.reset(seed=0, object_count=1, object_set='cube', table_top=True)
        cell.set_object_pose('cube_small', make_transform(None, [0.3, 0.4, 0.0251]))
        cell.add_box('wide_box', [0.05, 0.08, 0.06], [0.6, 0.0, 0.03], mass=0.2)
        cell.settle(120)
        outcome = cell.execute_grasp(top_down_grasp([0.6, 0.0, 0.04]), 0.1)
        assert outcome.outcome == 'success', outcome.message
        assert outcome.held_objects == ['wide_box']
        assert 0.078 < outcome.final_opening < 0.0805


def test_benchmark_oracle_grasp_on_a_lone_cube_succeeds(hand_cell):
    from bin_picking.robot_driver.benchmark import bench_single_object, oracle_top_down_grasps
    cube_in_basket_centre(hand_cell, yaw=0.4)
    capture = hand_cell.capture()
    grasps = oracle_top_down_grasps(capture, hand_cell.scene_state(), hand_cell.hand)
    assert len(grasps) == 1 and grasps[0][3] == 'cube_small'
    _, pose, width, _ = grasps[0]
    assert 0.05 < width <= hand_cell.hand.max_opening
    outcome = hand_cell.execute_grasp(pose, width)
    assert outcome.outcome == 'success', outcome.message
    single = bench_single_object(hand_cell, trials=2, seed=3)
    assert single['outcomes'] == {'success': 2} and single['grasp_s']['count'] == 2


def test_the_same_grasp_in_the_same_scene_ends_the_same(hand_cell):
    finals = []
    for _ in range(2):
        hand_cell.reset(seed=21, object_count=5)
        target = hand_cell.scene_state().objects[2]
        outcome = hand_cell.execute_grasp(top_down_grasp(target.pose[:3, 3], yaw=0.7), 0.068)
        finals.append((outcome.outcome, outcome.message,
                       np.array([o.pose for o in hand_cell.scene_state().objects])))
    assert finals[0][:2] == finals[1][:2]
    np.testing.assert_array_equal(finals[0][2], finals[1][2])
