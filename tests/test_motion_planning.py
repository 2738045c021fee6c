"""The arm motion planner (bin_picking.motion_planning): seeded synthetic scenes, no ROS."""
import os

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import OrientedBox, hand_profile
from bin_picking.motion_planning import (
    PARK_JOINTS, SRDF_FILE, ArmMotionPlanner, MotionSettings, MotionWorld, PlanFailure,
    arm_urdf_path, flipped_about_approach, line_profile, table_slab, top_down_pose)
from bin_picking.transforms import make_transform, rot_x, rot_z

BASKET = BasketModel(pose=make_transform(rot_z(np.pi / 2), [0.6, 0.0, 0.01]),
                     inner_length=0.40, inner_width=0.30, wall_height=0.10,
                     wall_thickness=0.01)


def box_cloud(centre, size, spacing=0.005, rng=None):
    """Points on the surface of an axis-aligned box (world m): a synthetic object cloud."""
    centre, half = np.asarray(centre, float), np.asarray(size, float) / 2.0
    axes = [np.arange(-h, h + 1e-9, spacing) for h in half]
    points = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        grid = np.stack(np.meshgrid(axes[others[0]], axes[others[1]], indexing='ij'), -1)
        grid = grid.reshape(-1, 2)
        for sign in (-1, 1):
            face = np.zeros((len(grid), 3))
            face[:, others[0]], face[:, others[1]] = grid[:, 0], grid[:, 1]
            face[:, axis] = sign * half[axis]
            points.append(face)
    cloud = np.vstack(points) + centre
    if rng is not None:
        cloud = cloud + rng.normal(0.0, 0.001, cloud.shape)
    return cloud


@pytest.fixture(scope='module')
def planner():
    return ArmMotionPlanner(hand_profile('pg70'), MotionSettings(seed=3))


def test_shipped_srdf_is_used_and_nothing_is_generated(planner):
    assert os.path.isfile(SRDF_FILE)
    assert str(planner.srdf) == SRDF_FILE
    urdf_folder = os.path.dirname(arm_urdf_path())
    # mplib writes <urdf>_mplib.srdf next to the URDF when it has to generate one
    assert not [name for name in os.listdir(urdf_folder) if name.endswith('.srdf')]
    with open(SRDF_FILE) as srdf:
        text = srdf.read()
    assert 'lbr_iiwa_link_6" link2="lbr_iiwa_link_7"' in text


def test_forward_kinematics_match_the_simulated_arm(planner):
    """The TCP of the planner's model is where pybullet's iiwa puts it (same URDF, same
    flange and hand offsets)."""
    import pybullet
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(arm_urdf_path(), useFixedBase=True, physicsClientId=client)
        rng = np.random.default_rng(5)
        for _ in range(5):
            joints = rng.uniform(planner.lower, planner.upper)
            for index, value in enumerate(joints):
                pybullet.resetJointState(body, index, value, physicsClientId=client)
            state = pybullet.getLinkState(body, 6, computeForwardKinematics=1,
                                          physicsClientId=client)
            rotation = np.array(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            expected = make_transform(rotation, state[4]) @ planner.link7_T_tcp
            reached = planner.tcp_pose(joints)
            assert np.linalg.norm(reached[:3, 3] - expected[:3, 3]) < 1e-4
            assert np.allclose(reached[:3, :3], expected[:3, :3], atol=1e-4)
    finally:
        pybullet.disconnect(client)


def _check_trajectory(planner, segment):
    s = planner.settings
    assert np.all(np.diff(segment.times) > 0)
    assert np.all(np.abs(segment.velocities) <= s.velocity_limits[None] * 1.001 + 1e-9)
    velocity = np.diff(segment.positions, axis=0) / np.diff(segment.times)[:, None]
    assert np.all(np.abs(velocity) <= s.velocity_limits[None] * 1.02 + 1e-6)
    assert np.all(segment.positions >= planner.lower - 1e-6)
    assert np.all(segment.positions <= planner.upper + 1e-6)


def test_a_free_pick_plans_every_segment_within_the_limits(planner):
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    grasp = top_down_pose([0.6, 0.05, 0.05], yaw=0.4)
    plan = planner.plan_pick(grasp, 0.05, 0.07, 0.2)
    assert plan.feasible, plan.reason
    assert plan.failure == PlanFailure.NONE
    assert list(plan.segments) == ['transit', 'approach', 'lift', 'transfer', 'return']
    segments = list(plan.segments.values())
    assert np.allclose(segments[0].positions[0], PARK_JOINTS)
    for first, second in zip(segments[:-1], segments[1:]):
        assert np.allclose(first.positions[-1], second.positions[0], atol=1e-6)
    assert np.allclose(segments[-1].positions[-1], PARK_JOINTS)
    for segment in segments:
        _check_trajectory(planner, segment)
    # the approach is a straight line of the TCP from the pre-grasp to the grasp
    executed = plan.grasp_pose
    pre = executed[:3, 3] - 0.07 * executed[:3, 2]
    for joints in plan.segments['approach'].positions:
        tcp = planner.tcp_pose(joints)
        offset = tcp[:3, 3] - pre
        along = offset @ executed[:3, 2]
        assert -1e-3 <= along <= 0.07 + 1e-3
        assert np.linalg.norm(offset - along * executed[:3, 2]) < 1e-3
        assert np.allclose(tcp[:3, :3], executed[:3, :3], atol=5e-3)
    lifted = planner.tcp_pose(plan.segments['lift'].positions[-1])
    assert np.allclose(lifted[:3, 3], executed[:3, 3] + [0, 0, 0.2], atol=1e-3)
    # the approach at 0.1 m/s: 7 cm take at least 0.7 s
    assert plan.segments['approach'].duration >= 0.7
    drop = planner.tcp_pose(plan.segments['transfer'].positions[-1])
    assert np.allclose(drop[:3, 3], planner.settings.drop_off_position, atol=1e-3)
    assert not BASKET.inside_mask(drop[:3, 3][None], 0.0, 1.0)[0]


def test_every_sample_of_the_joint_paths_is_collision_free(planner):
    """A box in the air where the straight joint-space line from the park pose to the
    pre-grasp passes (measured: the wrist at about (0.6, 0, 0.87) m halfway): RRT-Connect
    goes around it, and every trajectory sample is collision-free."""
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    grasp = top_down_pose([0.62, 0.0, 0.05])
    free = planner.plan_pick(grasp, 0.05, 0.07, 0.2)
    assert free.feasible, free.reason
    block = OrientedBox('block', (0.65, -0.03, 0.87), (0.06, 0.06, 0.06))
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0), boxes=[block]))
    planner._mode(straight=False)
    transit = free.segments['transit']
    assert not planner._segment_free(transit.positions[0], transit.positions[-1])
    plan = planner.plan_pick(grasp, 0.05, 0.07, 0.2)
    assert plan.feasible, plan.reason
    assert len(plan.segments['transit'].positions) > 2
    planner._mode(straight=False, margins=False)
    for name in ('transit', 'transfer', 'return'):
        for joints in plan.segments[name].positions:
            assert not planner.collisions(joints), name


def test_unreachable_grasp_is_no_ik(planner):
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    plan = planner.plan_pick(top_down_pose([1.6, 0.0, 0.05]), 0.05, 0.07, 0.2)
    assert not plan.feasible
    assert plan.failure == PlanFailure.NO_IK
    assert 'inverse kinematics' in plan.reason


def test_grasp_inside_the_basket_floor_collides_at_the_grasp(planner):
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    plan = planner.plan_pick(top_down_pose([0.6, 0.0, 0.0]), 0.05, 0.07, 0.2)
    assert not plan.feasible
    assert plan.failure == PlanFailure.COLLISION_AT_GRASP
    assert 'basket:floor' in plan.reason


def test_a_pre_grasp_out_of_reach_is_no_path(planner):
    """The grasp itself is reachable, but 25 cm back along an approach tilted towards the
    base the straight line leaves the workspace: no path (not no IK)."""
    planner.set_world(MotionWorld(table=table_slab(0.0)))
    from bin_picking.transforms import rot_y
    grasp = make_transform(rot_y(0.3) @ rot_x(np.pi), [0.7, 0.0, 0.1])
    assert planner.plan_pick(grasp, 0.05, 0.07, 0.2).feasible
    plan = planner.plan_pick(grasp, 0.05, 0.25, 0.2)
    assert not plan.feasible
    assert plan.failure == PlanFailure.NO_PATH
    assert 'along the straight line' in plan.reason


def test_the_cloud_is_an_obstacle_for_the_palm_but_the_fingers_may_straddle(planner):
    rng = np.random.default_rng(11)
    # a 4 x 4 x 10 cm block standing on the floor (z 0.01 .. 0.11)
    block = box_cloud([0.6, 0.0, 0.06], [0.04, 0.04, 0.10], rng=rng)
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0), points=block))
    # the pads 6 cm apart around it, the TCP 2 cm below its top: the palm face 2 cm above
    plan = planner.plan_pick(top_down_pose([0.6, 0.0, 0.09]), 0.06, 0.07, 0.2)
    assert plan.feasible, plan.reason
    # 4 cm deeper the palm sits in the block's cloud (the fingertips still above the floor)
    plan = planner.plan_pick(top_down_pose([0.6, 0.0, 0.05]), 0.06, 0.07, 0.2)
    assert not plan.feasible
    assert plan.failure == PlanFailure.COLLISION_AT_GRASP
    assert 'cloud' in plan.reason and 'hand:palm' in plan.reason


def test_tilted_grasps_and_swapped_fingers(planner):
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    tilted = make_transform(rot_z(0.3) @ rot_x(np.pi) @ rot_x(0.35), [0.55, -0.05, 0.05])
    plan = planner.plan_pick(tilted, 0.05, 0.07, 0.2)
    assert plan.feasible, plan.reason
    swapped = flipped_about_approach(tilted)
    assert np.allclose(plan.grasp_pose, tilted) or np.allclose(plan.grasp_pose, swapped)


def test_held_object_is_carried_and_released(planner):
    """A held box that does not fit through a low bar beside the drop-off blocks the
    transfer; without it (released) the same path is free."""
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    plan = planner.plan_pick(top_down_pose([0.6, 0.0, 0.05]), 0.05, 0.07, 0.2)
    assert plan.feasible, plan.reason
    drop = planner.drop_off_joints()
    below = OrientedBox('held', (0.0, 0.0, 0.15), (0.03, 0.03, 0.2))   # grasp frame
    planner.attach_held_object(below)
    try:
        planner._mode(straight=False)
        # a 40 cm long object sticking out of the hand at the drop-off reaches the table
        assert any('held_object' in pair and 'table' in pair
                   for pair in planner.collisions(drop))
    finally:
        planner.detach_held_object()
    planner._mode(straight=False)
    assert not planner.collisions(drop)


def test_line_profile_is_time_optimal_within_the_limits():
    velocity = np.full(7, 1.0)
    acceleration = np.full(7, 2.0)
    first, second = np.zeros(7), np.array([2.0, 0.5, 0, 0, 0, 0, -1.0])
    times, positions, velocities = line_profile(first, second, velocity, acceleration, 0.001)
    assert np.allclose(positions[0], first) and np.allclose(positions[-1], second)
    assert np.max(np.abs(velocities)) <= 1.0 + 1e-9
    accelerations = np.diff(velocities, axis=0) / np.diff(times)[:, None]
    assert np.max(np.abs(accelerations)) <= 2.0 + 1e-6
    # joint 0 moves 2 rad: 0.5 s ramps up and down at 2 rad/s^2, 1.5 s at 1 rad/s
    assert times[-1] == pytest.approx(2.5, abs=1e-6)
    # a short move never reaches the top speed (triangle)
    times, _, velocities = line_profile(first, np.full(7, 0.1), velocity, acceleration, 0.001)
    assert times[-1] == pytest.approx(2 * np.sqrt(0.1 / 2.0), abs=1e-6)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='velocity_scale'):
        MotionSettings(velocity_scale=1.5)
    with pytest.raises(ValueError, match='planning_time'):
        MotionSettings(planning_time=0.0)
    with pytest.raises(ValueError, match='drop_off_position'):
        MotionSettings(drop_off_position=(0.1, float('nan'), 0.3))


def test_retrace_backs_out_of_a_wall_along_the_executed_path(planner):
    """An arm that stopped with its hand in the basket floor cannot start a new path from
    there; retrace returns along the executed samples to the newest free one."""
    planner.set_world(MotionWorld(basket=BASKET, table=table_slab(0.0)))
    park = np.asarray(PARK_JOINTS, dtype=float)
    above, _ = planner.grasp_configurations(top_down_pose([0.6, 0.0, 0.08]), park)
    from bin_picking.motion_planning import PlanningError
    stuck = planner._ik(top_down_pose([0.6, 0.0, -0.005]), above[0])   # fingers in the floor
    assert stuck is not None
    executed = [park + (stuck - park) * k / 200 for k in range(201)]
    with pytest.raises(PlanningError, match='start configuration collides'):
        planner.plan_joint_path(stuck, [park], 'return', margins=False)
    way_out = planner.retrace(executed, 'retrace')
    assert np.allclose(way_out.positions[0], stuck)
    end = way_out.positions[-1]
    assert not planner.collisions(end)
    assert planner.plan_joint_path(end, [park], 'return', margins=False).positions.size
    # every configuration it passes was executed before (within the merge spacing)
    nearest = [min(np.max(np.abs(q - e)) for e in executed) for q in way_out.positions]
    assert max(nearest) < 0.03
    with pytest.raises(PlanningError, match='no configuration of the executed path'):
        planner.retrace(executed[-3:], 'retrace')
