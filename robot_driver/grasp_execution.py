"""Grasp execution in the simulated cell: pre-grasp, approach, close, lift, hold, verdict.

:class:`GraspExecutor` runs one grasp on a :class:`~bin_picking.robot_driver.sim_cell.SimCell`
(through its public state: pybullet client, hand and arm bodies, objects): reachability and
the robot motion (:meth:`GraspExecutor.plan_motion`: IK along the straight approach and the
lift, or the floating hand), the robot placed kinematically at the pre-grasp pose after a
collision check there (standing in for a collision-free path planner), then only motors and
constraints: straight approach, force-limited closing, lift, hold, and the verdict.

The verdict is a :class:`GraspExecutionResult` with structured fields: the
:class:`~bin_picking.outcomes.GraspOutcome`, the :class:`~bin_picking.outcomes.GraspPhase`
in which it was reached and the names of what the hand touched; the message is for people
only. Honest physics: a grasp succeeds only when the object is still held by the fingers'
friction after the lift and the hold; nothing is welded or teleported into the hand.
World frame, metres, seconds. No rclpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np

from bin_picking.outcomes import GraspOutcome, GraspPhase
from bin_picking.robot_driver.cell_settings import PARK_POSITION
from bin_picking.transforms import is_rigid_transform, make_transform, rot_x


@dataclass
class GraspExecutionResult:
    """The result of one grasp execution (or reachability check)."""

    outcome: GraspOutcome
    reachable: bool
    held_objects: List[str]
    message: str                # for people; the fields say what happened
    duration: float             # s wall
    simulated_time: float = 0.0     # s of simulated time
    lifted_height: float = 0.0      # m, rise of the held object(s)
    final_opening: float = 0.0      # m, pad distance after closing
    removed_objects: List[str] = field(default_factory=list)
    touched_objects: List[str] = field(default_factory=list)  # what the fingers closed on,
    #                               or what the hand/arm hit during the approach
    phase: GraspPhase = GraspPhase.LIFT    # where the verdict was reached


class GraspExecutor:
    """Executes grasps on one SimCell (``cell``); see :meth:`execute`."""

    def __init__(self, cell) -> None:
        self.cell = cell

    def execute(self, grasp_pose: np.ndarray, opening_width: float,
                pre_grasp_distance: Optional[float] = 0.07,
                check_only: bool = False) -> GraspExecutionResult:
        """Execute one grasp given as a 4x4 world_T_grasp (TCP frame, +z approach, +y
        closing; world frame, m) with the pads ``opening_width`` m apart (0 = full stroke).

        Reachability check (IK with the arm), pre-grasp ``pre_grasp_distance`` m back along
        the approach (None or 0 = the settings' value), straight approach, force-limited
        closing, lift, hold, verdict, put-down of the held object(s) outside the basket.
        ``check_only`` only checks reachability and moves nothing. Invalid input raises
        ValueError before anything moves.
        """
        started = time.perf_counter()
        pose = validate_grasp_pose(grasp_pose)
        width = self._validate_width(opening_width)
        distance = self._validate_pre_grasp_distance(pre_grasp_distance)
        s = self.cell.settings
        pre = pose.copy()
        pre[:3, 3] = pose[:3, 3] - distance * pose[:3, 2]
        lifted = pose.copy()
        lifted[:3, 3] = pose[:3, 3] + np.array([0.0, 0.0, s.lift_height])
        motion, reason = self.plan_motion(pre, pose, lifted)
        if motion is None:
            return GraspExecutionResult(GraspOutcome.UNREACHABLE, False, [], reason,
                                        time.perf_counter() - started,
                                        phase=GraspPhase.REACHABILITY)
        if check_only:
            return GraspExecutionResult(GraspOutcome.SUCCESS, True, [],
                                        'reachable (check only, nothing moved)',
                                        time.perf_counter() - started,
                                        phase=GraspPhase.REACHABILITY)
        outcome = self._run_grasp(motion, width)
        outcome.duration = time.perf_counter() - started
        return outcome

    def _validate_width(self, opening_width: float) -> float:
        if isinstance(opening_width, bool) or not isinstance(opening_width,
                                                             (int, float, np.floating)):
            raise ValueError(f'opening width must be a number, got {opening_width!r}')
        if not np.isfinite(opening_width):
            raise ValueError(f'opening width is not finite: {opening_width}')
        if opening_width < 0:
            raise ValueError(f'opening width must not be negative, got {opening_width}')
        if opening_width == 0:
            return self.cell.hand.max_opening
        return self.cell.hand.validate_opening(float(opening_width))

    def _validate_pre_grasp_distance(self, distance: Optional[float]) -> float:
        if distance is None or distance == 0:
            return self.cell.settings.pre_grasp_distance
        if not np.isfinite(distance) or distance < 0 or distance > 0.5:
            raise ValueError(f'pre-grasp distance must be in [0, 0.5] m, got {distance}')
        return float(distance)

    def plan_motion(self, pre: np.ndarray, grasp: np.ndarray, lifted: np.ndarray
                    ) -> Tuple[Optional[dict], str]:
        """The robot motion of a grasp from the 4x4 world poses ``pre`` (pre-grasp),
        ``grasp`` and ``lifted``: ({'kind': 'floating', poses}, '') or ({'kind': 'arm',
        'path': joint path, 'grasp_index': index of the grasp waypoint, poses}, ''), or
        (None, reason) when unreachable (also with the fingers swapped)."""
        if self.cell.arm is None:
            return {'kind': 'floating', 'pre': pre, 'grasp': grasp, 'lifted': lifted}, ''
        from bin_picking.robot_driver.arm import flipped_about_approach
        reasons = []
        for candidate in (grasp, flipped_about_approach(grasp)):
            rotation = candidate[:3, :3]
            pre_c = make_transform(rotation, pre[:3, 3])
            lifted_c = make_transform(rotation, lifted[:3, 3])
            approach = _line(pre_c, candidate, 0.02)
            lift = _line(candidate, lifted_c, 0.04)
            path, reason = self.cell.arm.plan(approach + lift[1:])
            if path is not None:
                return {'kind': 'arm', 'path': path, 'grasp_index': len(approach) - 1,
                        'pre': pre_c, 'grasp': candidate, 'lifted': lifted_c}, ''
            reasons.append(reason)
        return None, 'unreachable: ' + '; with the fingers swapped: '.join(reasons)

    def _place_robot(self, motion: dict, width: float) -> None:
        if motion['kind'] == 'floating':
            self.cell.hand_body.set_tcp_pose(motion['pre'])
        else:
            self.cell.arm.reset_joints(motion['path'][0])
        self.cell.hand_body.set_opening(width)

    def _command_robot(self, motion: dict, segment: str, fraction: float) -> None:
        """Servo targets at ``fraction`` (0..1) of the 'approach' or 'lift' segment."""
        fraction = float(np.clip(fraction, 0.0, 1.0))
        if motion['kind'] == 'floating':
            start, end = (('pre', 'grasp') if segment == 'approach' else ('grasp', 'lifted'))
            target = motion[start].copy()
            target[:3, 3] = (1 - fraction) * motion[start][:3, 3] + fraction * motion[end][:3, 3]
            self.cell.hand_body.drive_to(target)
            return
        path, grasp_index = motion['path'], motion['grasp_index']
        first, last = (0, grasp_index) if segment == 'approach' else (grasp_index, len(path) - 1)
        position = first + fraction * (last - first)
        below = int(np.floor(position))
        above = min(below + 1, last)
        weight = position - below
        self.cell.arm.command((1 - weight) * path[below] + weight * path[above])

    def _park_robot(self) -> None:
        self.cell.hand_body.command_opening(self.cell.hand.max_opening, self.cell.hand.grip_force)
        if self.cell.arm is not None:
            self.cell.arm.park()
        else:
            self.cell.hand_body.set_tcp_pose(make_transform(rot_x(np.pi), PARK_POSITION))
        self.cell.hand_body.set_opening(self.cell.hand.max_opening)

    def _contact_force(self) -> Tuple[float, List[str]]:
        """Summed normal force (N) between the robot and everything else, and the names of
        what it touches."""
        cell = self.cell
        total, touched = 0.0, set()
        for robot in cell.robot_bodies:
            for point in cell.pb.getContactPoints(bodyA=robot, physicsClientId=cell.client):
                if point[2] in cell.robot_bodies:
                    continue
                total += point[9]
                touched.add(cell.body_names.get(point[2], str(point[2])))
        return total, sorted(touched)

    def _penetrations(self) -> List[str]:
        """Names of the bodies the robot penetrates now (collision detection, no step)."""
        cell = self.cell
        cell.pb.performCollisionDetection(physicsClientId=cell.client)
        hits = set()
        for robot in cell.robot_bodies:
            for point in cell.pb.getContactPoints(bodyA=robot, physicsClientId=cell.client):
                if point[2] not in cell.robot_bodies and point[8] < -1e-4:
                    hits.add(cell.body_names.get(point[2], str(point[2])))
        return sorted(hits)

    def _finger_contacts(self) -> Tuple[set, set]:
        """Object body ids touching the -y finger and the +y finger."""
        cell = self.cell
        sets = []
        for link in cell.hand_body.finger_links:
            points = cell.pb.getContactPoints(bodyA=cell.hand_body.body, linkIndexA=link,
                                              physicsClientId=cell.client)
            sets.append({p[2] for p in points if p[2] in cell.objects})
        return sets[0], sets[1]

    def _hand_objects(self) -> set:
        """Object body ids touching any part of the hand."""
        points = self.cell.pb.getContactPoints(bodyA=self.cell.hand_body.body,
                                               physicsClientId=self.cell.client)
        return {p[2] for p in points if p[2] in self.cell.objects}

    def _step(self, count: int = 1) -> None:
        for _ in range(count):
            self.cell.pb.stepSimulation(physicsClientId=self.cell.client)

    def _run_grasp(self, motion: dict, width: float) -> GraspExecutionResult:
        s, dt = self.cell.settings, self.cell.settings.time_step
        self._place_robot(motion, width)
        steps = 0
        penetrated = self._penetrations()
        if penetrated:
            self._park_robot()
            return GraspExecutionResult(GraspOutcome.COLLISION_ON_APPROACH, True, [],
                                        f'the hand/arm at the pre-grasp pose collides with '
                                        f'{", ".join(penetrated)}', 0.0,
                                        touched_objects=penetrated,
                                        phase=GraspPhase.PRE_GRASP)
        heights = {b: self.cell.object_pose(b)[2, 3] for b in self.cell.objects
                   if not self.cell.removed[b]}
        # straight approach
        distance = float(np.linalg.norm(motion['grasp'][:3, 3] - motion['pre'][:3, 3]))
        approach_steps = max(1, int(np.ceil(distance / s.approach_speed / dt)))
        for step in range(1, approach_steps + 1):
            self._command_robot(motion, 'approach', step / approach_steps)
            self._step()
            steps += 1
            force, touched = self._contact_force()
            if force > s.collision_force:
                return self._abort(steps, f'contact force {force:.1f} N with '
                                          f'{", ".join(touched)} during the approach, '
                                          f'{(1 - step / approach_steps) * distance * 1000:.0f}'
                                          ' mm before the grasp pose', touched,
                                   GraspPhase.APPROACH)
        # settle into the grasp pose, then check the reached pose
        for _ in range(12):
            self._step()
            steps += 1
        reached = self.cell.hand_body.tcp_pose()
        position_error = float(np.linalg.norm(reached[:3, 3] - motion['grasp'][:3, 3]))
        cos = (np.trace(reached[:3, :3].T @ motion['grasp'][:3, :3]) - 1.0) / 2.0
        angle_error = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        if position_error > s.reach_position_tolerance \
                or angle_error > s.reach_orientation_tolerance:
            force, touched = self._contact_force()
            reason = (f'the hand stopped {position_error * 1000:.1f} mm / '
                      f'{np.degrees(angle_error):.1f} deg from the grasp pose')
            if force > 0.5:
                return self._abort(steps, reason + f', pressing on {", ".join(touched)}',
                                   touched, GraspPhase.APPROACH)
            self._park_robot()
            return GraspExecutionResult(GraspOutcome.UNREACHABLE, True, [], reason, 0.0,
                                        steps * dt, phase=GraspPhase.APPROACH)
        # close with the grip force
        self.cell.hand_body.close()
        max_close = int(np.ceil(width / 2.0 / self.cell.hand.closing_speed / dt)) + 60
        still = 0
        for step in range(max_close):
            self._step()
            steps += 1
            if np.all(np.abs(self.cell.hand_body.finger_velocities()) < 2e-3) and step > 8:
                still += 1
                if still >= 6:
                    break
            else:
                still = 0
        final_opening = self.cell.hand_body.opening()
        neg, pos = self._finger_contacts()
        between = neg | pos      # both fingers press on something: an object or a chain
        if not (neg and pos):
            touching = neg | pos
            self._park_robot()
            self.cell.settle(240)
            names = ', '.join(self.cell.objects[b] for b in touching)
            detail = ('nothing between the fingers' if not touching else
                      f'only one finger touches {names}')
            return GraspExecutionResult(
                GraspOutcome.EMPTY_GRASP, True, [], f'the hand closed to '
                f'{final_opening * 1000:.1f} mm: {detail}', 0.0, steps * dt,
                final_opening=final_opening,
                touched_objects=sorted(self.cell.objects[b] for b in touching),
                phase=GraspPhase.CLOSE)
        # lift and hold
        lift_steps = max(1, int(np.ceil(s.lift_height / s.lift_speed / dt)))
        for step in range(1, lift_steps + 1):
            self._command_robot(motion, 'lift', step / lift_steps)
            self._step()
            steps += 1
        hold_steps = int(round(s.hold_time / dt))
        self._step(hold_steps)
        steps += hold_steps
        # verdict
        threshold = s.held_lift_fraction * s.lift_height
        rises = {b: self.cell.object_pose(b)[2, 3] - z for b, z in heights.items()}
        lifted = sorted(b for b, rise in rises.items() if rise > threshold)
        neg, pos = self._finger_contacts()
        in_hand = self._hand_objects()
        held = [b for b in lifted if b in in_hand or b in (neg | pos)]
        names = [self.cell.objects[b] for b in lifted]
        rise = max((rises[b] for b in lifted), default=0.0)
        if not lifted:
            grasped = ', '.join(self.cell.objects[b] for b in between)
            result = GraspExecutionResult(
                GraspOutcome.SLIPPED, True, [], f'{grasped} was between the fingers but is '
                f'not held after the lift and {s.hold_time:.1f} s hold', 0.0)
        elif len(lifted) > 1:
            result = GraspExecutionResult(
                GraspOutcome.MULTIPLE_OBJECTS, True, names,
                f'{len(lifted)} objects were lifted: {", ".join(names)}', 0.0)
        elif lifted[0] in neg and lifted[0] in pos:
            result = GraspExecutionResult(
                GraspOutcome.SUCCESS, True, names, f'{names[0]} held between the fingers at '
                f'{final_opening * 1000:.1f} mm after lifting {rise * 100:.1f} cm and holding '
                f'{s.hold_time:.1f} s', 0.0)
        else:
            how = 'touches only one finger' if held else 'rose without touching the hand'
            result = GraspExecutionResult(GraspOutcome.SLIPPED, True, [],
                                          f'{names[0]} {how} after the lift: not held '
                                          'between the fingers', 0.0)
        result.simulated_time = steps * dt
        result.lifted_height = float(rise)
        result.final_opening = final_opening
        result.touched_objects = sorted(self.cell.objects[b] for b in between)
        # put the lifted objects down outside the basket
        if result.outcome.removes_objects:
            for body in lifted:
                self.cell.remove_object(body)
            result.removed_objects = names
        self._park_robot()
        self.cell.settle(480)
        return result

    def _abort(self, steps: int, reason: str, touched: List[str], phase: GraspPhase
               ) -> GraspExecutionResult:
        """End a grasp with collision_on_approach: park the robot, let the pile settle."""
        self._park_robot()
        self.cell.settle(240)
        return GraspExecutionResult(GraspOutcome.COLLISION_ON_APPROACH, True, [], reason, 0.0,
                                    steps * self.cell.settings.time_step,
                                    touched_objects=list(touched), phase=phase)


def validate_grasp_pose(grasp_pose) -> np.ndarray:
    """The grasp pose as a float 4x4 array; ValueError for NaN, wrong shape, non-rigid."""
    pose = np.asarray(grasp_pose, dtype=float)
    if pose.shape != (4, 4):
        raise ValueError(f'grasp pose must be a 4x4 matrix, got shape {pose.shape}')
    if not np.all(np.isfinite(pose)):
        raise ValueError('grasp pose contains NaN or infinite values')
    if not is_rigid_transform(pose, 1e-4):
        raise ValueError('grasp pose is not a rigid transform (its rotation is not orthonormal '
                         'with determinant +1, or its last row is not 0 0 0 1)')
    return pose


def _line(start: np.ndarray, end: np.ndarray, spacing: float) -> List[np.ndarray]:
    """Poses from ``start`` to ``end`` (same rotation) at most ``spacing`` m apart."""
    length = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
    count = max(1, int(np.ceil(length / spacing)))
    poses = []
    for i in range(count + 1):
        pose = start.copy()
        pose[:3, 3] = start[:3, 3] + (end[:3, 3] - start[:3, 3]) * (i / count)
        poses.append(pose)
    return poses
