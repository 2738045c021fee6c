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
from typing import Dict, List, Optional

import numpy as np

from bin_picking.benchmarks.planners import ObjectCloud, PlannerAdapter
from bin_picking.executive.feasibility import feasibility_from_settings
from bin_picking.executive.loop import EmptyBasketLoop, ExecutionResult, Perception
from bin_picking.executive.loop import PerceptionFailure, PlanResult, RunRequest, RunResult
from bin_picking.executive.records import AttemptLog
from bin_picking.executive.settings import ExecutiveSettings
from bin_picking.grasp import GraspCandidate, PlanningError


class SimStages:
    """Stage callables of the loop on one SimCell, detector settings and planner.

    Every planning call is timed and kept in :attr:`plan_calls` (planner, seconds, number of
    grasps, message), including the calls after which the loop stopped.
    """

    def __init__(self, cell, detector_settings, planner: PlannerAdapter,
                 settings: ExecutiveSettings) -> None:
        self.cell = cell
        self.detector_settings = detector_settings
        self.planner = planner
        self.settings = settings
        self.plan_calls: List[Dict] = []
        self.perceptions = 0

    # --- stages ---------------------------------------------------------------------------
    def perceive(self) -> Perception:
        """Capture the scene and cut out the object points (basket detector core)."""
        from bin_picking.basket_detector.detection import detect_basket
        started = time.perf_counter()
        capture = self.cell.capture()
        try:
            detection = detect_basket(capture.points, self.detector_settings)
        except ValueError as error:
            raise PerceptionFailure(f'basket detection failed: {error}') from error
        self.perceptions += 1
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

    def reachable(self, pose: np.ndarray, opening: float, distance: float):
        """(reachable, message) from the cell's inverse kinematics; nothing moves."""
        outcome = self.cell.execute_grasp(pose, float(opening), float(distance),
                                          check_only=True)
        return bool(outcome.reachable), outcome.message

    def execute(self, grasp: GraspCandidate) -> ExecutionResult:
        """Execute ``grasp`` in the cell (opening clamped to the stroke)."""
        opening = grasp.opening_width if grasp.opening_width > 0 else self.cell.hand.max_opening
        opening = float(min(opening, self.cell.hand.max_opening))
        try:
            outcome = self.cell.execute_grasp(grasp.pose, opening, grasp.pre_grasp_distance)
        except ValueError as error:
            return ExecutionResult('invalid_request', [], str(error), 0.0, False)
        return ExecutionResult(outcome.outcome, list(outcome.held_objects), outcome.message,
                               float(outcome.duration), bool(outcome.reachable))

    def identify(self, grasp: GraspCandidate, result: ExecutionResult) -> str:
        """Ground truth (evaluation only): the object in the basket nearest to the TCP."""
        best, name = np.inf, ''
        for item in self.cell.scene_state().objects:
            if not item.in_basket:
                continue
            distance = float(np.linalg.norm(item.pose[:3, 3] - grasp.position))
            if distance < best:
                best, name = distance, item.name
        return name

    def truth(self) -> Dict:
        """Ground-truth counts for the loop's summary."""
        state = self.cell.scene_state()
        return dict(objects_in_basket=int(state.objects_in_basket),
                    objects_removed=int(state.objects_removed),
                    objects=[o.name for o in state.objects if o.in_basket])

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


def first_object_name(records: List[Dict]) -> Optional[str]:
    """The object the first attempt aimed at (or held), None without attempts."""
    for record in records:
        if record.get('type') == 'attempt':
            return record.get('object_name') or None
    return None
