"""The empty-the-basket loop on the real cores in one process, without ROS.

The same stages the executive node turns into service calls, wired directly to
``SimCell`` (capture, execute_grasp with check_only for reachability, scene_state), the
basket detector core and the planner cores. For benchmarks (many runs, no graph start-up)
and for debugging the loop on realistic scenes. Nothing here imports rclpy.

``python -m bin_picking.executive.in_process --planner locomo --objects 3 --seed 1``
"""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np

from bin_picking.executive.feasibility import feasibility_from_settings
from bin_picking.executive.loop import EmptyBasketLoop, ExecutionResult, Perception
from bin_picking.executive.loop import RunRequest, RunResult
from bin_picking.executive.records import AttemptLog, format_summary_text, write_summary
from bin_picking.executive.settings import ExecutiveSettings, load_executive_settings
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.outcomes import GraspOutcome, GraspPhase
from bin_picking.planning import GraspPlanner, make_planner, object_request, PlanResult
from bin_picking.planning import PlannerNotAvailable

LOGGER = logging.getLogger(__name__)


class InProcessStages:
    """perceive / plan / execute / reachable / identify / truth on a SimCell."""

    def __init__(self, cell, settings: ExecutiveSettings, planners: Dict[str, GraspPlanner]):
        from bin_picking.basket_detector.detection import load_detector_settings
        self.cell = cell
        self.settings = settings
        self.detector_settings = load_detector_settings()
        self.planners = planners

    def perceive(self) -> Perception:
        from bin_picking.basket_detector.detection import detect_basket
        started = time.perf_counter()
        capture = self.cell.capture()
        detection = detect_basket(capture.points, self.detector_settings)
        points = np.asarray(capture.points)[detection.object_mask]
        return Perception(points, detection.basket, float(detection.support_height),
                          duration=time.perf_counter() - started, message=detection.message)

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        request = object_request(perception.object_points, self.cell.hand, perception.basket,
                                 perception.support_height,
                                 max_grasps=self.settings.max_grasps)
        try:
            return self.planners[planner].plan(request)
        except PlanningError as error:
            return PlanResult(planner, [], str(error))

    def reachable(self, pose: np.ndarray, opening: float, distance: float):
        outcome = self.cell.execute_grasp(pose, opening, distance, check_only=True)
        return bool(outcome.reachable), outcome.message

    def execute(self, grasp: GraspCandidate) -> ExecutionResult:
        opening = min(grasp.opening_width or self.cell.hand.max_opening,
                      self.cell.hand.max_opening)
        try:
            outcome = self.cell.execute_grasp(grasp.pose, opening, grasp.pre_grasp_distance)
        except ValueError as error:
            return ExecutionResult(GraspOutcome.INVALID_REQUEST, [], str(error), 0.0, False,
                                   phase=GraspPhase.VALIDATION)
        return ExecutionResult(outcome.outcome, list(outcome.held_objects), outcome.message,
                               outcome.duration, outcome.reachable,
                               list(outcome.touched_objects), outcome.phase)

    def identify(self, grasp: GraspCandidate, result: ExecutionResult) -> str:
        best, name = np.inf, ''
        for item in self.cell.scene_state().objects:
            if item.in_basket:
                distance = float(np.linalg.norm(item.pose[:3, 3] - grasp.position))
                if distance < best:
                    best, name = distance, item.name
        return name

    def truth(self) -> Dict:
        state = self.cell.scene_state()
        return dict(objects_in_basket=int(state.objects_in_basket),
                    objects_removed=int(state.objects_removed),
                    objects=[o.name for o in state.objects if o.in_basket])


def run_in_process(cell, request: RunRequest, log_directory: Path,
                   settings: Optional[ExecutiveSettings] = None,
                   feedback: Optional[Callable[[Dict], None]] = None,
                   substitutes: Optional[Dict[str, str]] = None) -> RunResult:
    """One empty-the-basket run on ``cell`` (already reset); writes the log and summary.

    ``substitutes`` maps a planner name to the core that serves it (e.g. ``{'haf':
    'baseline'}`` runs the geometric baseline in HAF's place, for comparisons).
    """
    substitutes = dict(substitutes or {})
    settings = settings or load_executive_settings()
    names = ['haf', 'locomo'] if request.planner == 'both' else [request.planner]
    if request.allow_fallback:
        names = ['haf', 'locomo']
    planners: Dict[str, GraspPlanner] = {}
    for name in names:
        try:
            planners[name] = make_planner(substitutes.get(name, name), cell.hand)
        except PlannerNotAvailable as error:  # a core that cannot start is unavailable
            LOGGER.warning('planner %s is not available in process: %s', name, error)
            if name == request.planner or request.planner == 'both' and \
                    not request.allow_fallback:
                raise RuntimeError(f'planner {name} is not available: {error}') from error
    stages = InProcessStages(cell, settings, planners)

    def plan(planner: str, perception: Perception) -> PlanResult:
        from bin_picking.executive.loop import PlannerUnavailable
        if planner not in planners:
            raise PlannerUnavailable(f'planner {planner} is not available in process')
        return stages.plan(planner, perception)

    log = AttemptLog.new_run(log_directory)
    loop = EmptyBasketLoop(settings, stages.perceive, plan,
                           feasibility_from_settings(settings, cell.hand, stages.reachable
                                                     if settings.check_reachability else None),
                           stages.execute, log, feedback=feedback, identify=stages.identify,
                           truth=stages.truth)
    try:
        result = loop.run(request)
    finally:
        log.close()
    write_summary(result.summary, log.path.parent, log.path.stem)
    return result


def main(argv=None) -> int:
    """Command line: runs in process (seeds seed .. seed + runs - 1), printed like the start
    script prints them, then Tables II and III over all runs."""
    parser = argparse.ArgumentParser(prog='bin_picking.executive.in_process')
    parser.add_argument('--planner', choices=('haf', 'locomo', 'both'), default='locomo')
    parser.add_argument('--objects', type=int, default=3)
    parser.add_argument('--object-set', default='')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--runs', type=int, default=1, help='scenes, seeds seed, seed + 1, ...')
    parser.add_argument('--max-attempts', type=int, default=0)
    parser.add_argument('--log-dir', default='bin_picking_runs')
    parser.add_argument('--quiet', action='store_true', help='no feedback lines')
    parser.add_argument('--baseline-as', choices=('haf', 'locomo'), default=None,
                        help='serve this planner with the geometric baseline core')
    args = parser.parse_args(argv)
    from bin_picking.executive.records import format_table_ii, format_table_iii
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    settings = load_executive_settings()

    def show(values: Dict) -> None:
        if not args.quiet:
            print(f'[feedback] attempt {values["attempt"]} {values["planner"] or "-"} '
                  f'{values["outcome"]}: {values["reason"]} | {values["object_name"] or "?"} '
                  f'| seen left {values["objects_seen_left"]} | {values["elapsed"]:.1f} s',
                  flush=True)
    summaries = []
    with SimCell(load_cell_settings()) as cell:
        for seed in range(args.seed, args.seed + max(1, args.runs)):
            cell.reset(seed, args.objects, args.object_set or None)
            result = run_in_process(
                cell, RunRequest.from_goal(settings, args.planner,
                                           max_attempts=args.max_attempts),
                Path(args.log_dir), settings, show,
                {args.baseline_as: 'baseline'} if args.baseline_as else None)
            summaries.append(result.summary)
            print(f'[run] seed {seed}: {result.summary.objects_removed}/'
                  f'{result.summary.objects_initial} removed, {result.stop_reason}, '
                  f'{result.summary.total_time:.1f} s', flush=True)
    if len(summaries) == 1:
        print(format_summary_text(summaries[0]))
    else:
        print('Table II (HAF paper form)\n' + format_table_ii(summaries))
        print('\nTable III (grasp failures per object)\n' + format_table_iii(summaries))
    return 0 if all(s.basket_emptied for s in summaries) else 1


if __name__ == '__main__':
    raise SystemExit(main())
