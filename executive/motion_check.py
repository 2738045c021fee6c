"""The executive's reachability check is the motion plan itself (issue 13).

:class:`MotionCheck` plans the whole pick (transit from the park pose, straight approach,
lift, transfer to the drop-off) with the same planner the driver executes with
(:class:`bin_picking.motion_planning.ArmMotionPlanner`), but in the world the executive
perceived: the detected basket, the table under it (or the detector's support height in
table-top scenes) and the observed object cloud. A grasp is feasible when the whole path
is found; otherwise the structured reason is one of
:class:`~bin_picking.outcomes.FeasibilityRejection` ``NO_IK``, ``COLLISION_AT_GRASP``,
``NO_PATH``.

World frame, metres, radians. No rclpy.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import numpy as np

from bin_picking.hand_geometry import HandGeometry
from bin_picking.motion_planning import (PARK_JOINTS, ArmMotionPlanner, MotionSettings,
                                         MotionWorld, PlanFailure, PickPlan, table_slab)
from bin_picking.outcomes import FeasibilityRejection

TABLE_EXTENT = (2.0, 2.0)     # m, the table slab assumed under the basket / the objects
REJECTION_OF = {
    PlanFailure.NO_IK: FeasibilityRejection.NO_IK,
    PlanFailure.COLLISION_AT_GRASP: FeasibilityRejection.COLLISION_AT_GRASP,
    PlanFailure.NO_PATH: FeasibilityRejection.NO_PATH,
}
_PLANNERS: Dict[Tuple, ArmMotionPlanner] = {}   # one loaded arm model per hand and settings


def shared_planner(hand: HandGeometry, settings: MotionSettings) -> ArmMotionPlanner:
    """An ArmMotionPlanner for ``hand`` and ``settings``, loaded once per process."""
    key = (hand, settings)
    if key not in _PLANNERS:
        _PLANNERS[key] = ArmMotionPlanner(hand, settings)
    return _PLANNERS[key]


def perceived_world(perception) -> MotionWorld:
    """The obstacles of one perception: its basket, the table below it (the basket's lowest
    floor corner, or the support height in table-top scenes) and its object cloud."""
    basket = getattr(perception, 'basket', None)
    points = getattr(perception, 'object_points', None)
    table = None
    if basket is not None:
        lowest = min(float(np.min(box.corners()[:, 2])) for box in basket.boxes())
        table = table_slab(lowest, basket.pose[:2, 3], TABLE_EXTENT)
    else:
        height = getattr(perception, 'support_height', None)
        if height is not None and np.isfinite(height):
            centre = np.zeros(2)
            if points is not None and len(points):
                centre = np.nanmedian(np.asarray(points, dtype=float)[:, :2], axis=0)
            table = table_slab(float(height), centre, TABLE_EXTENT)
    return MotionWorld(basket=basket, table=table, points=points)


class MotionCheck:
    """``check(pose, opening, distance) -> (feasible, message, rejection)`` by planning the
    pick in the perceived world (call :meth:`set_perception` when the perception changes).
    """

    def __init__(self, hand: HandGeometry, settings: MotionSettings, lift_height: float,
                 start: Tuple[float, ...] = PARK_JOINTS) -> None:
        self.planner = shared_planner(hand, settings)
        self.lift_height = float(lift_height)
        self.start = np.asarray(start, dtype=float)
        self._perception = None
        self.last_plan: Optional[PickPlan] = None
        self.plan_times = []            # s wall of every plan asked for

    def set_perception(self, perception) -> None:
        """Use the obstacles of ``perception`` (rebuilt only when it is a new one)."""
        if perception is not self._perception:
            self.planner.set_world(perceived_world(perception))
            self._perception = perception

    def __call__(self, pose: np.ndarray, opening: float, distance: float
                 ) -> Tuple[bool, str, Optional[FeasibilityRejection]]:
        plan = self.planner.plan_pick(pose, opening, distance, self.lift_height,
                                      start=self.start, with_return=False)
        self.last_plan = plan
        self.plan_times.append(plan.planning_time)
        if plan.feasible:
            return True, f'planned in {plan.planning_time * 1000:.0f} ms', None
        return False, f'{plan.failure.value}: {plan.reason}', REJECTION_OF[plan.failure]

    def push(self, candidate) -> Tuple[bool, str, Optional[FeasibilityRejection]]:
        """Plan a recovery push (a :class:`bin_picking.executive.recovery.PushCandidate`)
        from the park pose in the perceived world: transit, descent, push, rise."""
        plan = self.planner.plan_push(candidate.pose, candidate.opening, candidate.descent,
                                      np.asarray(candidate.direction) * candidate.distance,
                                      candidate.descent, start=self.start)
        self.last_plan = plan
        self.plan_times.append(plan.planning_time)
        if plan.feasible:
            return True, f'push planned in {plan.planning_time * 1000:.0f} ms', None
        return False, f'{plan.failure.value}: {plan.reason}', REJECTION_OF[plan.failure]
