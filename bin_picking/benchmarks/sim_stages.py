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

from bin_picking.benchmarks.planners import ObjectCloud, PlannerAdapter
from bin_picking.executive.feasibility import feasibility_from_settings
from bin_picking.executive.in_process import InProcessStages
from bin_picking.executive.loop import EmptyBasketLoop, Perception
from bin_picking.executive.loop import PerceptionFailure, PlanResult, RunRequest, RunResult
from bin_picking.executive.records import AttemptLog
from bin_picking.executive.settings import ExecutiveSettings
from bin_picking.grasp import PlanningError


class SimStages(InProcessStages):
    """Stage callables of the loop on one SimCell, detector settings and planner adapter.

    Capture, reachability, execution and ground truth are the executive's own in-process
    stages (:class:`bin_picking.executive.in_process.InProcessStages`); this class adds the
    detector settings of the protocol (basket or table-top mode), turns a failed detection
    into the loop's PerceptionFailure, passes the camera position as the planners'
    viewpoint, and times every planning call in :attr:`plan_calls` (planner, seconds,
    number of grasps, message), including the calls after which the loop stopped.
    """

    def __init__(self, cell, detector_settings, planner: PlannerAdapter,
                 settings: ExecutiveSettings) -> None:
        super().__init__(cell, settings, {planner.name: planner.plan})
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
                                message=detection.message)
        perception.source = capture.camera_pose[:3, 3].copy()   # the viewpoint
        return perception

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        """The planner's grasps on the perception's object cloud; a PlanningError becomes an
        empty result with its message (the loop then stops with ``no_grasps``)."""
        cloud = ObjectCloud(perception.object_points, perception.basket,
                            perception.support_height, perception.source)
        started = time.perf_counter()
        try:
            output = self.planner.plan(cloud)
            grasps, message = output.grasps, output.message
        except PlanningError as error:
            grasps, message = [], str(error)
        elapsed = time.perf_counter() - started
        self.plan_calls.append(dict(planner=self.planner.name, seconds=elapsed,
                                    grasps=len(grasps), message=message,
                                    points=int(len(perception.object_points))))
        return PlanResult(self.planner.name, grasps, elapsed, message)

    # --- one run ----------------------------------------------------------------------------
    def run(self, request: RunRequest, log: AttemptLog) -> RunResult:
        """One run of the executive's loop on the current scene."""
        reachable = self.reachable if self.settings.check_reachability else None
        loop = EmptyBasketLoop(
            self.settings, self.perceive, self.plan,
            feasibility_from_settings(self.settings, self.cell.hand, reachable), self.execute,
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
