"""Grasp execution in the simulated cell: planned motion, approach, close, lift, transfer.

:class:`GraspExecutor` runs one grasp on a :class:`~bin_picking.robot_driver.sim_cell.SimCell`
(through its public state: pybullet client, hand and arm bodies, objects). With the arm
(:meth:`GraspExecutor._execute_with_arm`) the whole pick is planned first in the cell's
ground truth (:mod:`bin_picking.robot_driver.arm_motion`, :mod:`bin_picking.motion_planning`)
and then executed by the joint servos only: transit to the pre-grasp, contact-watched
straight approach, force-limited closing, lift, hold, verdict, transfer of the held object
to the drop-off, release by opening the hand, planned return to the park pose. Nothing is
placed kinematically. In floating-hand mode (data generation, no arm) the hand is placed
at the pre-grasp pose and a lifted object is put down outside the basket, as before.

The verdict is a :class:`GraspExecutionResult` with structured fields: the
:class:`~bin_picking.outcomes.GraspOutcome`, the :class:`~bin_picking.outcomes.GraspPhase`
in which it was reached, the names of what the hand touched, the motion-plan failure and
the motion times; the message is for people only. Honest physics: a grasp succeeds only
when the object is still held by the fingers' friction after the lift and the hold;
nothing is welded or teleported into the hand. World frame, metres, seconds. No rclpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from bin_picking.motion_planning import PARK_JOINTS, PlanningError
from bin_picking.outcomes import GraspOutcome, GraspPhase
from bin_picking.robot_driver.arm_motion import ExecutedMotion
from bin_picking.robot_driver.cell_settings import PARK_POSITION
from bin_picking.transforms import is_rigid_transform, make_transform, rot_x

# an object counts as pushed when it moved more than this (m): above the pile's settling
# jitter after a motion nearby, below any push worth reporting
MOVED_THRESHOLD = 0.005
# the push direction's horizontal part must be at least this fraction of its length: the
# push is designed horizontal (recovery.py), a mostly vertical request is a caller's error
MIN_HORIZONTAL_FRACTION = 0.5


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
    plan_failure: str = ''          # PlanFailure value when no motion was planned
    motion_times: Dict[str, float] = field(default_factory=dict)   # plan (s wall), transit,
    #                               approach, close, lift, transfer (s simulated)
    executed: Optional[ExecutedMotion] = None   # measured joint positions over the attempt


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
        if self.cell.arm is not None:
            return self._execute_with_arm(pose, width, distance, check_only, started)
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

    # --- recovery push (issue 14 item 4) ---------------------------------------------
    def push(self, push_pose: np.ndarray, direction, distance: float, opening: float = 0.0,
             descent: Optional[float] = None, check_only: bool = False
             ) -> GraspExecutionResult:
        """Push objects with the hand: a planned transit to ``descent`` m (None or 0 = the
        settings' pre-grasp distance) back along the approach of ``push_pose`` (4x4
        world_T_tcp where the push starts), a contact-watched straight approach to it, a
        straight push of the TCP by ``distance`` m (at most the settings'
        ``max_push_distance``) along ``direction`` (world; its horizontal part is used and
        must be most of it), a straight rise and a planned return to park. The pads are held
        ``opening`` m apart (0 = closed, unlike a grasp where 0 is the full stroke). During
        the push only contacts with the basket or the table stop the arm (touching objects
        is the point); after such a stop the hand rises from where it stopped (not along the
        planned rise, which starts at the planned end of the push). Everything moves through
        the joint servos, nothing is placed. Outcome ``pushed`` with the objects that moved
        more than MOVED_THRESHOLD in ``touched_objects``; ``unreachable`` when no motion is
        planned, collisions as for grasps. ValueError for invalid input or without an arm
        (floating hand), before anything moves."""
        started = time.perf_counter()
        if self.cell.arm is None:
            raise ValueError('push mode needs the arm: this cell runs the floating hand '
                             '(floating_hand true), which has no arm to push with')
        pose = validate_grasp_pose(push_pose)
        vector = self._validate_push_direction(direction)
        distance = self._validate_push_distance(distance)
        if isinstance(opening, bool) or not isinstance(opening, (int, float, np.floating)) \
                or not np.isfinite(opening) or opening < 0:
            raise ValueError(f'push opening must be a finite number >= 0 m (0 = closed), '
                             f'got {opening!r}')
        width = self.cell.hand.validate_opening(float(opening)) if opening else \
            self.cell.hand.min_opening
        descent = self._validate_pre_grasp_distance(descent)
        cell = self.cell
        motion = cell.motion
        clock = time.perf_counter()
        motion.update_world()
        plan = motion.planner.plan_push(pose, width, descent, vector * float(distance),
                                        descent, start=cell.arm.joints())
        times = {'plan': time.perf_counter() - clock}
        return self._run_plan(plan, times, started, check_only, 'the push',
                              lambda record: self._arm_push(plan, width, record, times))

    def _run_plan(self, plan, times: Dict[str, float], started: float, check_only: bool,
                  what: str, run) -> GraspExecutionResult:
        """The result of a motion ``plan`` of ``what`` ('' for a pick): unreachable when it
        is infeasible, reachable with ``check_only``, else ``run(record)`` executes it and
        the durations, simulated time, motion ``times`` and the executed record are
        filled in (``started``: perf_counter s at the request)."""
        if not plan.feasible:
            return GraspExecutionResult(
                GraspOutcome.UNREACHABLE, False, [],
                f'no motion plan{" for " + what if what else ""} ({plan.failure.value}): '
                f'{plan.reason}', time.perf_counter() - started, phase=GraspPhase.REACHABILITY,
                plan_failure=plan.failure.value, motion_times=times)
        if check_only:
            return GraspExecutionResult(GraspOutcome.SUCCESS, True, [],
                                        f'{"push " if what else ""}planned (check only, '
                                        'nothing moved)', time.perf_counter() - started,
                                        phase=GraspPhase.REACHABILITY, motion_times=times)
        record = ExecutedMotion()
        self._clock = 0.0
        result = run(record)
        result.duration = time.perf_counter() - started
        result.simulated_time = self._clock
        result.motion_times = times
        result.executed = record
        return result

    def _arm_push(self, plan, width: float, record: ExecutedMotion,
                  times: Dict[str, float]) -> GraspExecutionResult:
        cell = self.cell
        dt = cell.settings.time_step
        before = {b: cell.object_pose(b)[:3, 3].copy() for b in cell.objects
                  if not cell.removed[b]}
        cell.hand_body.command_opening(width, cell.hand.grip_force)
        transit = self._follow(plan.segments['transit'], record)
        times['transit'] = transit.steps * dt
        if transit.contact:
            return self._contact_abort(transit, GraspOutcome.COLLISION_IN_TRANSIT,
                                       GraspPhase.TRANSIT, 'on the way to the push start '
                                       f'({transit.fraction * 100:.0f} % of the path)', record)
        approach = self._follow(plan.segments['approach'], record)
        times['approach'] = approach.steps * dt
        if approach.contact:
            return self._contact_abort(approach, GraspOutcome.COLLISION_ON_APPROACH,
                                       GraspPhase.APPROACH, 'on the way down to the push '
                                       f'start ({approach.fraction * 100:.0f} %)', record)
        pushed = self._follow(plan.segments['push'], record,
                              ignore=frozenset(cell.objects))
        times['push'] = pushed.steps * dt
        note = ''
        if pushed.contact:       # the basket or the table: stop pushing, go back up
            note = (f'; stopped at {pushed.fraction * 100:.0f} % of the push: contact force '
                    f'{pushed.force:.1f} N with {", ".join(pushed.touched)}')
            # the planned rise starts at the planned end of the push, beyond what was hit:
            # rise from where the hand stopped instead (_return_to_park goes straight up
            # from the measured pose first)
            first = len(record.segments)
            self._return_to_park(record)
            times['retreat'] = sum(end - begin for name, begin, end
                                   in record.segments[first:] if name == 'retreat')
        else:
            retreat = self._follow(plan.segments['retreat'], record, watch=False)
            times['retreat'] = retreat.steps * dt
            self._return_to_park(record)
        cell.settle(240)
        moved = []
        for body, position in before.items():
            shift = float(np.linalg.norm(cell.object_pose(body)[:3, 3] - position))
            if shift > MOVED_THRESHOLD:
                moved.append((cell.objects[body], shift))
        moved.sort(key=lambda item: -item[1])
        detail = ', '.join(f'{name} {shift * 1000:.0f} mm' for name, shift in moved) \
            or f'nothing moved more than {MOVED_THRESHOLD * 1000:.0f} mm'
        outcome = GraspOutcome.COLLISION_ON_APPROACH if pushed.contact and not moved \
            else GraspOutcome.PUSHED
        return GraspExecutionResult(outcome, True, [], f'pushed: {detail}{note}', 0.0,
                                    touched_objects=[name for name, _ in moved],
                                    phase=GraspPhase.PUSH)

    # --- with the arm: planned motion, nothing placed ----------------------------------
    def _execute_with_arm(self, pose: np.ndarray, width: float, distance: float,
                          check_only: bool, started: float) -> GraspExecutionResult:
        """Plan the whole pick in the ground-truth world, then execute it: transit, approach
        (contact-watched), close, lift, hold, verdict, transfer to the drop-off with the
        held object, release by opening, return to park (all by the joint servos)."""
        cell, motion = self.cell, self.cell.motion
        s = cell.settings
        clock = time.perf_counter()
        motion.update_world()
        drop_off = motion.drop_off_position()
        plan = motion.planner.plan_pick(pose, width, distance, s.lift_height,
                                        start=cell.arm.joints(), drop_off=drop_off,
                                        with_return=False)
        times = {'plan': time.perf_counter() - clock}
        return self._run_plan(plan, times, started, check_only, '',
                              lambda record: self._arm_attempt(plan, width, drop_off, record,
                                                               times))

    def _follow(self, trajectory, record, watch: bool = True, ignore=frozenset()):
        outcome = self.cell.motion.follow(trajectory, record, self._clock, watch, ignore)
        self._clock += outcome.steps * self.cell.settings.time_step
        return outcome

    def _arm_attempt(self, plan, width: float, drop_off, record: ExecutedMotion,
                     times: Dict[str, float]) -> GraspExecutionResult:
        cell = self.cell
        s, dt = cell.settings, cell.settings.time_step
        hand = cell.hand_body
        heights = {b: cell.object_pose(b)[2, 3] for b in cell.objects if not cell.removed[b]}
        hand.command_opening(width, cell.hand.grip_force)       # opens while moving
        transit = self._follow(plan.segments['transit'], record)
        times['transit'] = transit.steps * dt
        if transit.contact:
            return self._contact_abort(transit, GraspOutcome.COLLISION_IN_TRANSIT,
                                       GraspPhase.TRANSIT, 'on the way to the pre-grasp pose '
                                       f'({transit.fraction * 100:.0f} % of the path)', record)
        approach_segment = plan.segments['approach']
        approach = self._follow(approach_segment, record)
        times['approach'] = approach.steps * dt
        if approach.contact:
            start = cell.motion.planner.tcp_pose(approach_segment.positions[0])
            distance = float(np.linalg.norm(plan.grasp_pose[:3, 3] - start[:3, 3]))
            return self._contact_abort(approach, GraspOutcome.COLLISION_ON_APPROACH,
                                       GraspPhase.APPROACH, 'during the approach, '
                                       f'{(1 - approach.fraction) * distance * 1000:.0f} mm '
                                       'before the grasp pose', record)
        reason = self._missed(plan.grasp_pose)
        if reason:
            force, touched = self._contact_force()
            if force > 0.5:
                return self._arm_abort(GraspOutcome.COLLISION_ON_APPROACH, GraspPhase.APPROACH,
                                       reason + f', pressing on {", ".join(touched)}', touched,
                                       record)
            return self._arm_abort(GraspOutcome.UNREACHABLE, GraspPhase.APPROACH, reason, [],
                                   record)
        # close with the grip force, the arm holding the grasp pose
        hand.close()
        hold_joints = approach_segment.end
        cell.arm.command(hold_joints)
        max_close = int(np.ceil(width / 2.0 / cell.hand.closing_speed / dt)) + 60
        still, steps = 0, 0
        for step in range(max_close):
            self._step()
            steps += 1
            if np.all(np.abs(hand.finger_velocities()) < 2e-3) and step > 8:
                still += 1
                if still >= 6:
                    break
            else:
                still = 0
        self._record_still(record, steps)
        times['close'] = steps * dt
        final_opening = hand.opening()
        neg, pos = self._finger_contacts()
        between = neg | pos
        if not (neg and pos):
            touching = neg | pos
            names = ', '.join(cell.objects[b] for b in touching)
            detail = ('nothing between the fingers' if not touching else
                      f'only one finger touches {names}')
            result = self._arm_abort(
                GraspOutcome.EMPTY_GRASP, GraspPhase.CLOSE,
                f'the hand closed to {final_opening * 1000:.1f} mm: {detail}',
                sorted(cell.objects[b] for b in touching), record)
            result.final_opening = final_opening
            return result
        # lift and hold
        lift = self._follow(plan.segments['lift'], record, watch=False)
        hold_steps = int(round(s.hold_time / dt))
        self._step(hold_steps)
        self._record_still(record, hold_steps)
        times['lift'] = (lift.steps + hold_steps) * dt
        threshold = s.held_lift_fraction * s.lift_height
        rises = {b: cell.object_pose(b)[2, 3] - z for b, z in heights.items()}
        lifted = sorted(b for b, rise in rises.items() if rise > threshold)
        result = self._verdict(lifted, rises, between, final_opening)
        result.final_opening = final_opening
        result.touched_objects = sorted(cell.objects[b] for b in between)
        # carry the lifted objects out of the basket and release them
        clock = self._clock
        carried = set(lifted) | set(between)
        transfer_ok = self._transfer(lifted if result.outcome.removes_objects else [],
                                     plan, drop_off, record, carried)
        if result.outcome.removes_objects:
            removed = [b for b in lifted if not cell.object_in_basket(b)]
            for body in removed:
                cell.mark_removed(body)
            result.removed_objects = [cell.objects[b] for b in removed]
            if not removed:
                result = GraspExecutionResult(
                    GraspOutcome.SLIPPED, True, [], f'{", ".join(result.held_objects)} was '
                    'lifted but fell back into the basket during the transfer', 0.0,
                    phase=GraspPhase.TRANSFER, final_opening=final_opening,
                    touched_objects=result.touched_objects)
        if transfer_ok is not None:
            result.message += f'; {transfer_ok}'
        times['transfer'] = self._clock - clock
        cell.settle(480)
        return result

    def _verdict(self, lifted, rises, between, final_opening) -> GraspExecutionResult:
        cell, s = self.cell, self.cell.settings
        neg, pos = self._finger_contacts()
        in_hand = self._hand_objects()
        held = [b for b in lifted if b in in_hand or b in (neg | pos)]
        names = [cell.objects[b] for b in lifted]
        rise = max((rises[b] for b in lifted), default=0.0)
        if not lifted:
            grasped = ', '.join(cell.objects[b] for b in between)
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
        result.lifted_height = float(rise)
        return result

    def _transfer(self, held: List[int], plan, drop_off, record: ExecutedMotion,
                  carried: set) -> Optional[str]:
        """Carry ``held`` (body ids) to the drop-off, open the hand there, return to park.
        With nothing held, open the hand and return. Returns a note when the motion had to
        leave the plan (a contact in transit, a replanned path), else None."""
        cell, motion = self.cell, self.cell.motion
        dt = cell.settings.time_step
        note = None
        planner = motion.planner
        if held:
            motion.update_world(exclude=list(carried))
            box = motion.held_box(held, cell.hand_body.tcp_pose())
            if box is not None:
                planner.attach_held_object(box)
            try:
                drop_joints = planner.drop_off_joints(drop_off, near=cell.arm.joints())
            except PlanningError:
                drop_joints = plan.segments['transfer'].end
            try:
                transfer = planner.plan_joint_path(cell.arm.joints(), [drop_joints],
                                                   'transfer')
            except PlanningError as error:
                note = f'transfer replanned without the held object ({error})'
                planner.detach_held_object()
                try:
                    transfer = planner.plan_joint_path(cell.arm.joints(), [drop_joints],
                                                       'transfer', margins=False)
                except PlanningError:
                    transfer = plan.segments['transfer']
            finally:
                planner.detach_held_object()
            moved = self._follow(transfer, record, ignore=frozenset(carried))
            if moved.contact:
                note = (f'contact force {moved.force:.1f} N with {", ".join(moved.touched)} '
                        'during the transfer')
        # release by opening the hand, wait for the object to drop
        cell.hand_body.command_opening(cell.hand.max_opening, cell.hand.grip_force)
        release_steps = int(np.ceil(0.6 / dt))
        self._step(release_steps)
        self._record_still(record, release_steps)
        self._return_to_park(record, ignore=frozenset(carried))
        return note

    def _return_to_park(self, record: ExecutedMotion, ignore=frozenset()) -> None:
        """Back to the park configuration by a planned path (straight up first when the hand
        is low); a blocked plan falls back to the straight joint-space line."""
        cell, motion = self.cell, self.cell.motion
        planner = motion.planner
        motion.update_world(exclude=list(ignore))
        joints = cell.arm.joints()
        tcp = planner.tcp_pose(joints)
        if tcp[2, 3] < cell.settings.table_height + 0.2:     # in or near the basket
            up = tcp.copy()
            up[2, 3] = tcp[2, 3] + 0.1
            try:
                retreat = planner.plan_straight(joints, tcp, up, cell.settings.lift_speed,
                                                'retreat')
                self._follow(retreat, record, watch=False)
                joints = cell.arm.joints()
            except PlanningError:
                pass
        try:
            back = planner.plan_joint_path(joints, [np.asarray(PARK_JOINTS)], 'return',
                                           margins=False)
        except PlanningError:
            motion.update_world(with_objects=False)    # stuck in the pile: only the boxes
            try:
                back = planner.plan_joint_path(joints, [np.asarray(PARK_JOINTS)], 'return',
                                               margins=False)
            except PlanningError:     # touching the basket or table: back the way it came
                self._follow(planner.retrace(record.positions, 'retrace'), record,
                             watch=False)
                back = planner.plan_joint_path(cell.arm.joints(), [np.asarray(PARK_JOINTS)],
                                               'return', margins=False)
        self._follow(back, record, watch=False)

    def _arm_abort(self, outcome: GraspOutcome, phase: GraspPhase, reason: str,
                   touched: List[str], record: ExecutedMotion) -> GraspExecutionResult:
        """End an attempt early: open the hand, back to park, let the pile settle."""
        cell = self.cell
        cell.hand_body.command_opening(cell.hand.max_opening, cell.hand.grip_force)
        steps = int(np.ceil(0.3 / cell.settings.time_step))
        self._step(steps)
        self._record_still(record, steps)
        self._return_to_park(record)
        cell.settle(240)
        return GraspExecutionResult(outcome, True, [], reason, 0.0, touched_objects=list(touched),
                                    phase=phase)

    def _contact_abort(self, followed, outcome: GraspOutcome, phase: GraspPhase, where: str,
                       record: ExecutedMotion) -> GraspExecutionResult:
        """_arm_abort after a contact-watched segment ``followed`` (a FollowResult) stopped:
        the message says the force, what was touched and ``where``."""
        return self._arm_abort(outcome, phase, f'contact force {followed.force:.1f} N with '
                               f'{", ".join(followed.touched)} {where}', followed.touched,
                               record)

    def _record_still(self, record: ExecutedMotion, steps: int) -> None:
        """Account for ``steps`` physics steps with the arm holding still."""
        self._clock += steps * self.cell.settings.time_step
        record.add(self._clock, self.cell.arm.joints(), np.zeros(7))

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

    def _validate_push_direction(self, direction) -> np.ndarray:
        """The unit horizontal push direction (world) from ``direction`` (3 numbers, any
        scale); ValueError when it is not finite, has no horizontal part or is mostly
        vertical (the push is designed horizontal, only its horizontal part is used)."""
        try:
            vector = np.asarray(direction, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f'push direction must be 3 numbers, got {direction!r}') from None
        if vector.shape != (3,) or not np.all(np.isfinite(vector)):
            raise ValueError(f'push direction must be 3 finite numbers, got {direction!r}')
        scale = float(np.max(np.abs(vector)))
        if scale == 0.0:
            raise ValueError('push direction is the zero vector')
        vector = vector / scale                 # no overflow in the norm below
        length = float(np.linalg.norm(vector))
        horizontal = np.array([vector[0], vector[1], 0.0])
        if float(np.linalg.norm(horizontal)) < MIN_HORIZONTAL_FRACTION * length:
            raise ValueError(
                f'push direction {direction!r} is (almost) vertical: a push moves the hand '
                f'horizontally, at least {MIN_HORIZONTAL_FRACTION:.0%} of the direction must '
                f'be horizontal')
        unit = horizontal / float(np.linalg.norm(horizontal))
        if not np.all(np.isfinite(unit)):
            raise ValueError(f'push direction {direction!r} gives no finite unit vector')
        return unit

    def _validate_push_distance(self, distance) -> float:
        """The push length in m; ValueError unless a finite number in (0, the settings'
        max_push_distance]."""
        limit = self.cell.settings.max_push_distance
        if isinstance(distance, bool) or not isinstance(distance, (int, float, np.floating)) \
                or not np.isfinite(distance) or not 0.0 < distance <= limit:
            raise ValueError(f'push distance must be a number in (0, {limit:g}] m '
                             f'(robot_driver parameter max_push_distance), got {distance!r}')
        return float(distance)

    def _validate_pre_grasp_distance(self, distance: Optional[float]) -> float:
        if distance is None or distance == 0:
            return self.cell.settings.pre_grasp_distance
        if not np.isfinite(distance) or distance < 0 or distance > 0.5:
            raise ValueError(f'pre-grasp distance must be in [0, 0.5] m, got {distance}')
        return float(distance)

    def plan_motion(self, pre: np.ndarray, grasp: np.ndarray, lifted: np.ndarray
                    ) -> Tuple[Optional[dict], str]:
        """The floating hand's motion of a grasp from the 4x4 world poses ``pre``
        (pre-grasp), ``grasp`` and ``lifted`` ({'kind': 'floating', poses}, ''). With the
        arm, motion is planned by :meth:`_execute_with_arm` instead."""
        if self.cell.arm is not None:
            raise RuntimeError('the arm moves by planned motion (_execute_with_arm)')
        return {'kind': 'floating', 'pre': pre, 'grasp': grasp, 'lifted': lifted}, ''

    def _place_robot(self, motion: dict, width: float) -> None:
        """Floating-hand mode only (data generation): the hand is placed at the pre-grasp."""
        self.cell.hand_body.set_tcp_pose(motion['pre'])
        self.cell.hand_body.set_opening(width)

    def _command_robot(self, motion: dict, segment: str, fraction: float) -> None:
        """Floating hand: constraint target at ``fraction`` (0..1) of the 'approach' or
        'lift' segment."""
        fraction = float(np.clip(fraction, 0.0, 1.0))
        start, end = (('pre', 'grasp') if segment == 'approach' else ('grasp', 'lifted'))
        target = motion[start].copy()
        target[:3, 3] = (1 - fraction) * motion[start][:3, 3] + fraction * motion[end][:3, 3]
        self.cell.hand_body.drive_to(target)

    def _park_robot(self) -> None:
        """Floating hand: put it out of the cameras' view, fully open."""
        self.cell.hand_body.command_opening(self.cell.hand.max_opening, self.cell.hand.grip_force)
        self.cell.hand_body.set_tcp_pose(make_transform(rot_x(np.pi), PARK_POSITION))
        self.cell.hand_body.set_opening(self.cell.hand.max_opening)

    def _missed(self, target: np.ndarray) -> str:
        """'' when the TCP is within the reach tolerances of the 4x4 world pose ``target``,
        else how far from it the hand stopped (for the message)."""
        s = self.cell.settings
        reached = self.cell.hand_body.tcp_pose()
        position_error = float(np.linalg.norm(reached[:3, 3] - target[:3, 3]))
        cos = (np.trace(reached[:3, :3].T @ target[:3, :3]) - 1.0) / 2.0
        angle_error = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        if position_error > s.reach_position_tolerance \
                or angle_error > s.reach_orientation_tolerance:
            return (f'the hand stopped {position_error * 1000:.1f} mm / '
                    f'{np.degrees(angle_error):.1f} deg from the grasp pose')
        return ''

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
        reason = self._missed(motion['grasp'])
        if reason:
            force, touched = self._contact_force()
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
        names = [self.cell.objects[b] for b in lifted]
        result = self._verdict(lifted, rises, between, final_opening)
        result.simulated_time = steps * dt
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
