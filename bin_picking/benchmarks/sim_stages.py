"""The executive's empty-the-basket loop bound to the simulated cell, with no ROS graph.

:class:`SimStages` provides the loop's stage callables (``perceive``, ``plan``, ``check``,
``execute``, ``identify``, ``truth``) on top of a :class:`~bin_picking.robot_driver.sim_cell.
SimCell`, the basket detector core and one planner adapter, exactly as the executive node
does over ROS services: capture -> basket detection (or table-plane removal) -> planner ->
python-fcl feasibility with reachability asked of the cell (``check_only``) -> execution.
The loop itself is :class:`bin_picking.executive.loop.EmptyBasketLoop`, not re-implemented.
World frame, metres, seconds. No rclpy.
"""
from __future__ import annotations

import time
from typing import Dict, List

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.executive.feasibility import CollisionScene, feasibility_from_settings
from bin_picking.executive.feasibility import PerceptionFeasibility
from bin_picking.executive.in_process import InProcessStages
from bin_picking.executive.loop import EmptyBasketLoop, Perception
from bin_picking.executive.loop import PerceptionFailure, RunRequest, RunResult
from bin_picking.executive.records import AttemptLog
from bin_picking.executive.settings import ExecutiveSettings
from bin_picking.grasp import PlanningError
from bin_picking.planning import CombinedPlanner, GraspPlanner, object_request, PlanResult
from bin_picking.transforms import make_transform


class SimStages(InProcessStages):
    """Stage callables of the loop on one SimCell, detector settings and planner adapter.

    Capture, reachability, execution and ground truth are the executive's own in-process
    stages (:class:`bin_picking.executive.in_process.InProcessStages`); this class adds the
    detector settings of the protocol (basket or table-top mode), turns a failed detection
    into the loop's PerceptionFailure, passes the camera position as the planners'
    viewpoint, and times every planning call in :attr:`plan_calls` (planner, seconds,
    number of grasps, message), including the calls after which the loop stopped.
    """

    def __init__(self, cell, detector_settings, planner: GraspPlanner,
                 settings: ExecutiveSettings) -> None:
        members = planner.members if isinstance(planner, CombinedPlanner) else [planner]
        super().__init__(cell, settings, {member.name: member for member in members})
        self.detector_settings = detector_settings
        self.planner = planner
        self.plan_calls: List[Dict] = []
        self.attempt_records: List[Dict] = []

    def perceive(self) -> Perception:
        """Capture the scene and cut out the object points (basket detector core)."""
        from bin_picking.basket_detector.detection import detect_basket
        started = time.perf_counter()
        capture = self.cell.capture()
        try:
            detection = detect_basket(capture.points, self.detector_settings)
        except ValueError as error:
            raise PerceptionFailure(f'basket detection failed: {error}') from error
        perception = Perception(object_points=capture.points[detection.object_mask],
                                basket=detection.basket,
                                support_height=float(detection.support_height),
                                duration=time.perf_counter() - started,
                                message=detection.message,
                                viewpoint=capture.camera_pose[:3, 3].copy())
        return perception

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        """The planner's grasps on the perception's object cloud; a PlanningError becomes an
        empty result with its message (the loop then stops with ``no_grasps``)."""
        request = object_request(perception.object_points, self.cell.hand, perception.basket,
                                 perception.support_height, perception.viewpoint)
        started = time.perf_counter()
        try:
            result = self.planners[planner].plan(request)
        except PlanningError as error:
            result = PlanResult(planner, [], str(error))
        elapsed = time.perf_counter() - started
        self.plan_calls.append(dict(planner=planner, seconds=elapsed,
                                    grasps=len(result.grasps), message=result.message,
                                    points=int(len(perception.object_points))))
        result.planning_time = elapsed
        return result

    # --- one run ----------------------------------------------------------------------------
    def run(self, request: RunRequest, log: AttemptLog, table_obstacle: bool = False
            ) -> RunResult:
        """One run of the executive's loop on the current scene.

        ``table_obstacle``: on a table (no basket) the executive's collision check knows
        only the object cloud (the detector removed the table); with this flag the table
        top becomes an obstacle box too (see :func:`table_slab`).
        """
        reachable = self.reachable if self.settings.check_reachability else None
        check = feasibility_from_settings(self.settings, self.cell.hand, reachable)
        if table_obstacle:
            check = TableAwareFeasibility(check.checker, check.octree_resolution,
                                          check.hand_padding, check.cloud_contact_tolerance)
        loop = EmptyBasketLoop(
            self.settings, self.perceive, self.plan, check, self.execute,
            log, identify=self.identify, truth=self.truth)
        result = loop.run(request)
        self.attempt_records = loop.attempt_records
        return result


def make_request(planner: str, max_attempts: int, max_consecutive_failures: int,
                 time_limit: float) -> RunRequest:
    """A RunRequest for one planner with no fallback (the benchmark compares planners)."""
    return RunRequest(planner=planner, allow_fallback=False, max_attempts=int(max_attempts),
                      max_consecutive_failures=int(max_consecutive_failures),
                      time_limit=float(time_limit))


def table_slab(support_height: float, centre_xy=(0.0, 0.0), size: float = 3.0
               ) -> BasketModel:
    """The table as the executive's obstacle: a BasketModel whose floor box is a 5 cm slab
    with its top at ``support_height`` (m), ``size`` m wide, and whose walls are 2 mm low
    and ``size / 2`` m away (they never meet the hand)."""
    pose = make_transform(translation=(centre_xy[0], centre_xy[1], support_height))
    return BasketModel(pose=pose, inner_length=size, inner_width=size, wall_height=0.002,
                       wall_thickness=0.01, floor_thickness=0.05)


class TableAwareFeasibility(PerceptionFeasibility):
    """The executive's feasibility check with the table top as an obstacle when the
    perception has no basket (table-top scenes); unchanged with a basket."""

    def scene_for(self, perception) -> CollisionScene:
        """The collision scene of ``perception`` with the table slab as its 'basket'."""
        if perception.basket is not None:
            return super().scene_for(perception)
        if self._scene is None or perception is not self._perception:
            points = np.asarray(perception.object_points, dtype=float).reshape(-1, 3)
            centre = points[:, :2].mean(axis=0) if len(points) else (0.0, 0.0)
            started = time.perf_counter()
            self._scene = CollisionScene(self.checker.hand,
                                         table_slab(float(perception.support_height), centre),
                                         perception.object_points, self.octree_resolution,
                                         self.hand_padding, self.cloud_contact_tolerance)
            self._perception = perception
            self.scene_build_time = time.perf_counter() - started
        return self._scene
