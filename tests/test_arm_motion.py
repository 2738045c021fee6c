"""Planned arm motion in the simulated cell: nothing teleports, trajectories are followed,
collisions in transit are reported, the carried object is released outside the basket."""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.motion_planning import PARK_JOINTS, JointTrajectory, line_profile
from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
from bin_picking.transforms import make_transform, rot_y, rot_z

TOP_DOWN = rot_y(np.pi)
JUMP_LIMIT = 0.01      # m between two physics steps


class StepWatcher:
    """Wraps the cell's pybullet module: after every ``stepSimulation`` it records where
    each arm link, the hand and every object are, and the largest move between steps."""

    def __init__(self, cell) -> None:
        self._pb = cell.pb
        self.cell = cell
        self.steps = 0
        self.largest = 0.0
        self.where = ''
        self._last = None

    def __getattr__(self, name):
        return getattr(self._pb, name)

    def positions(self) -> dict:
        pb, c = self._pb, self.cell.client
        found = {}
        arm = self.cell.arm
        for link in range(7):
            found[f'arm link {link}'] = np.asarray(
                pb.getLinkState(arm.body, link, physicsClientId=c)[0])
        found['hand'] = np.asarray(pb.getBasePositionAndOrientation(
            self.cell.hand_body.body, physicsClientId=c)[0])
        for body, name in self.cell.objects.items():
            found[name] = np.asarray(pb.getBasePositionAndOrientation(
                body, physicsClientId=c)[0])
        return found

    def stepSimulation(self, *args, **kwargs):  # noqa: N802 (pybullet's name)
        result = self._pb.stepSimulation(*args, **kwargs)
        self.steps += 1
        now = self.positions()
        if self._last is not None:
            for name, position in now.items():
                move = float(np.linalg.norm(position - self._last[name]))
                if move > self.largest:
                    self.largest, self.where = move, f'{name} at step {self.steps}'
        self._last = now
        return result


@pytest.fixture(scope='module')
def cell():
    with SimCell(load_cell_settings(floating_hand=False)) as arm_cell:
        yield arm_cell


def cube_at_centre(cell, yaw: float = 0.3) -> np.ndarray:
    cell.reset(seed=0, object_count=1, object_set='cube')
    floor = cell.basket.pose
    pose = make_transform(floor[:3, :3] @ rot_z(yaw), floor[:3, 3] + floor[:3, 2] * 0.0251)
    cell.set_object_pose('cube_small', pose)
    return cell.object_pose(cell.body_of('cube_small'))


def watch(cell) -> StepWatcher:
    watcher = StepWatcher(cell)
    cell.pb = watcher
    return watcher


def test_a_pick_moves_only_by_motors_and_carries_the_cube_out(cell):
    cube = cube_at_centre(cell)
    grasp = make_transform(rot_z(0.3 + np.pi / 2) @ TOP_DOWN, cube[:3, 3])
    watcher = watch(cell)
    try:
        outcome = cell.execute_grasp(grasp, 0.068)
    finally:
        cell.pb = watcher._pb
    assert outcome.outcome == 'success', outcome.message
    assert outcome.removed_objects == ['cube_small']
    # nothing jumped: every arm link, the hand and the cube moved < 1 cm per step
    assert watcher.steps > 1000
    assert watcher.largest < JUMP_LIMIT, watcher.where
    # the cube lies on the table beside the basket, near the drop-off
    state = cell.scene_state()
    assert state.objects_removed == 1 and state.objects_in_basket == 0
    position = state.objects[0].pose[:3, 3]
    drop = np.asarray(cell.motion.settings.drop_off_position)
    assert np.linalg.norm(position[:2] - drop[:2]) < 0.15
    assert position[2] < 0.06
    # the arm is back at the park pose; the motion times and the record are filled in
    np.testing.assert_allclose(cell.arm.joints(), PARK_JOINTS, atol=0.01)
    times = outcome.motion_times
    assert set(times) == {'plan', 'transit', 'approach', 'close', 'lift', 'transfer'}
    assert times['approach'] >= 0.7 and times['lift'] >= 1.0 + cell.settings.hold_time
    executed = outcome.executed
    assert [name for name, _, _ in executed.segments][:4] == ['transit', 'approach', 'lift',
                                                              'transfer']
    assert np.all(np.diff(executed.times) > 0)
    assert outcome.simulated_time == pytest.approx(executed.times[-1], abs=0.05)
    jumps = np.max(np.abs(np.diff(np.asarray(executed.positions), axis=0)), axis=1)
    assert np.max(jumps) < 0.1                 # rad between records (every 4th step)


def test_the_trajectory_is_tracked_closely(cell):
    cell.reset(seed=0, object_count=1, object_set='cube')
    motion = cell.motion
    start = cell.arm.joints()
    goal = np.array([0.4, 0.5, 0.0, -1.2, 0.0, 1.0, 0.3])
    times, positions, velocities = line_profile(start, goal, motion.settings.velocity_limits,
                                                motion.settings.acceleration_limits, 0.02)
    from bin_picking.robot_driver.arm_motion import ExecutedMotion
    result = motion.follow(JointTrajectory('test', times, positions, velocities),
                           ExecutedMotion(), 0.0, watch=True)
    assert not result.contact
    assert result.tracking_error < 0.02, result.tracking_error     # rad
    np.testing.assert_allclose(cell.arm.joints(), goal, atol=2e-3)


def test_an_obstacle_the_world_model_lacks_is_a_collision_in_transit(cell):
    """A static box in the air outside the regions the driver's world model covers (the
    basket and the drop-off area): the planned transit runs into it; the contact stops
    the motion and the arm goes back to park."""
    cube = cube_at_centre(cell)
    grasp = make_transform(rot_z(0.3 + np.pi / 2) @ TOP_DOWN, cube[:3, 3])
    plan = cell.execute_grasp(grasp, 0.068, check_only=True)
    assert plan.outcome == 'success'
    motion = cell.motion
    motion.update_world()
    pick = motion.planner.plan_pick(grasp, 0.068, 0.07, cell.settings.lift_height,
                                    start=cell.arm.joints(), with_return=False)
    halfway = pick.segments['transit'].positions[len(pick.segments['transit'].positions) // 2]
    motion.planner._model.compute_forward_kinematics(halfway)
    elbow = motion.planner._model.get_link_pose(5).to_transformation_matrix()[:3, 3]
    cell.add_box('ceiling_lamp', [0.08, 0.08, 0.08], elbow, mass=0.0)
    assert not np.any(np.all(np.abs(motion.object_points()[:, :2] - elbow[:2]) < 0.04,
                             axis=1)), 'the box must lie outside the rays of the world model'
    watcher = watch(cell)
    try:
        outcome = cell.execute_grasp(grasp, 0.068)
    finally:
        cell.pb = watcher._pb
    assert outcome.outcome == 'collision_in_transit', outcome.message
    assert outcome.phase == 'transit'
    assert 'ceiling_lamp' in outcome.touched_objects
    assert watcher.largest < JUMP_LIMIT, watcher.where
    assert cell.scene_state().objects_in_basket == 1


def test_an_empty_grasp_goes_back_to_park_without_jumps(cell):
    cube = cube_at_centre(cell)
    grasp = make_transform(rot_z(0.3 + np.pi / 2) @ TOP_DOWN, cube[:3, 3])
    grasp[:3, 3] += 0.05 * grasp[:3, 0]           # beside the cube along the finger width
    watcher = watch(cell)
    try:
        outcome = cell.execute_grasp(grasp, 0.068)
    finally:
        cell.pb = watcher._pb
    assert outcome.outcome == 'empty_grasp', outcome.message
    assert watcher.largest < JUMP_LIMIT, watcher.where
    np.testing.assert_allclose(cell.arm.joints(), PARK_JOINTS, atol=0.01)
    assert cell.scene_state().objects_in_basket == 1


def test_drop_off_places_are_outside_the_camera_view():
    """Removed objects are released where the work-area camera does not see them: no point
    of a table-top capture lies within 5 cm of any of the six drop-off places (an object
    released at the earlier (0.23, -0.55) m place lay in view and was picked again)."""
    from bin_picking.robot_driver.arm_motion import DROP_OFF_GRID
    with SimCell(load_cell_settings(floating_hand=False, table_top=True)) as table_cell:
        table_cell.reset(seed=1, object_count=1, object_set='cube', table_top=True)
        points = table_cell.capture().points
        base = np.asarray(table_cell.motion.settings.drop_off_position[:2])
        for offset in DROP_OFF_GRID:
            place = base + np.asarray(offset)
            near = np.linalg.norm(points[:, :2] - place, axis=1) < 0.05
            assert not near.any(), f'drop-off place {place.tolist()} is in the camera view'
