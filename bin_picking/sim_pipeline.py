"""The empty-the-basket loop's stages bound to the simulated cell, in one process, no ROS.

The executive node turns each stage of its loop into a service call; :class:`SimPipeline`
provides the same stages directly on the cores, for the benchmarks, the tests and
debugging the loop on realistic scenes (many runs, no graph start-up):

- ``perceive``: ``SimCell.capture`` -> basket detector core (or table-plane removal) ->
  :class:`~bin_picking.executive.loop.Perception` with the camera position as viewpoint;
- ``plan``: one planner core per name, on the perception's object cloud and support;
- ``check``: the executive's python-fcl feasibility check, configured from the same
  :class:`~bin_picking.executive.settings.ExecutiveSettings` fields as the node (table
  obstacle, padding, variations), with reachability asked of the cell (``check_only``);
- ``execute``: ``SimCell.execute_grasp``, its outcome, phase and touched objects carried
  into the loop's :class:`~bin_picking.executive.loop.ExecutionResult`;
- ``identify`` / ``truth``: the cell's ground truth (evaluation only).

The loop itself is :class:`bin_picking.executive.loop.EmptyBasketLoop`, not a copy. The
executive package does not know the simulator; this module binds the two.

``python -m bin_picking.sim_pipeline --planner locomo --objects 3 --seed 1`` runs the loop
in process like the start script runs the ROS graph. World frame, metres, seconds.
"""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional

import numpy as np

from bin_picking.executive.feasibility import feasibility_from_settings, PerceptionFeasibility
from bin_picking.executive.loop import EmptyBasketLoop, ExecutionResult, Perception
from bin_picking.executive.loop import PerceptionFailure, PlannerUnavailable
from bin_picking.executive.loop import RunRequest, RunResult
from bin_picking.executive.records import AttemptLog, format_summary_text, write_summary
from bin_picking.executive.recovery import PushCandidate, recovery_stages
from bin_picking.executive.settings import ExecutiveSettings, load_executive_settings
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.outcomes import GraspOutcome, GraspPhase
from bin_picking.planning import CombinedPlanner, GraspPlanner, make_planner, object_request
from bin_picking.planning import PlannerNotAvailable, PlanResult

LOGGER = logging.getLogger(__name__)


class SimPipeline:
    """The loop's stages on one SimCell (``cell``, already reset), the executive's
    ``settings``, planner cores by name (``planners``) and the basket detector's settings
    (None: ``config/basket_detector.yaml``).

    Every planning call is timed in :attr:`plan_calls` (planner, seconds, grasps, message,
    points), including the calls after which the loop stopped; :meth:`run` keeps the
    loop's attempt records in :attr:`attempt_records`.
    """

    def __init__(self, cell, settings: ExecutiveSettings, planners: Mapping[str, GraspPlanner],
                 detector_settings=None) -> None:
        from bin_picking.basket_detector.detection import load_detector_settings
        self.cell = cell
        self.settings = settings
        # a combined planner ('both') serves the loop through its members: the loop asks
        # each by name and merges them itself
        self.planners: Dict[str, GraspPlanner] = {}
        for name, planner in planners.items():
            members = planner.members if isinstance(planner, CombinedPlanner) else [planner]
            self.planners.update({member.name if len(members) > 1 else name: member
                                  for member in members})
        self.detector_settings = detector_settings or load_detector_settings()
        self.plan_calls: List[Dict] = []
        self.attempt_records: List[Dict] = []

    # --- the stages --------------------------------------------------------------------------
    def perceive(self) -> Perception:
        """Capture the scene and cut out the object points (basket detector core); a failed
        detection is the loop's PerceptionFailure."""
        from bin_picking.basket_detector.detection import detect_basket
        started = time.perf_counter()
        capture = self.cell.capture()
        captured = time.perf_counter()
        try:
            detection = detect_basket(capture.points, self.detector_settings)
        except ValueError as error:
            raise PerceptionFailure(f'basket detection failed: {error}') from error
        finished = time.perf_counter()
        return Perception(object_points=capture.points[detection.object_mask],
                          basket=detection.basket,
                          support_height=float(detection.support_height),
                          duration=finished - started, message=detection.message,
                          stage_times=dict(capture=captured - started,
                                           detect=finished - captured),
                          viewpoint=capture.camera_pose[:3, 3].copy())

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        """The named planner's grasps on the perception's object cloud: the request the
        executive makes (:func:`bin_picking.planning.object_request`; ``max_grasps`` from the
        settings, 0 = the planner's own). A PlanningError (a request the planner cannot work
        with) becomes an empty result with its message; a planner not given to this
        pipeline is PlannerUnavailable. ``planning_time`` is the wall time of the call."""
        if planner not in self.planners:
            raise PlannerUnavailable(f'planner {planner} is not available in process')
        request = object_request(perception.object_points, self.cell.hand, perception.basket,
                                 perception.support_height, perception.viewpoint,
                                 max_grasps=self.settings.max_grasps)
        started = time.perf_counter()
        try:
            result = self.planners[planner].plan(request)
        except PlanningError as error:
            result = PlanResult(planner, [], str(error))
        result.planning_time = time.perf_counter() - started
        for grasp in result.grasps:
            grasp.planner = grasp.planner or planner
        self.plan_calls.append(dict(planner=planner, seconds=result.planning_time,
                                    grasps=len(result.grasps), message=result.message,
                                    points=int(len(perception.object_points))))
        return result

    def reachable(self, pose: np.ndarray, opening: float, distance: float):
        """Whether the arm reaches the grasp (4x4 world pose, opening and pre-grasp
        distance in m): the cell's ``execute_grasp`` with ``check_only``."""
        outcome = self.cell.execute_grasp(pose, opening, distance, check_only=True)
        return bool(outcome.reachable), outcome.message

    def execute(self, grasp: GraspCandidate) -> ExecutionResult:
        """Execute the grasp in the cell; a request the cell refuses is invalid_request."""
        hand = self.cell.hand
        opening = min(grasp.opening_width or hand.max_opening, hand.max_opening)
        try:
            outcome = self.cell.execute_grasp(grasp.pose, opening, grasp.pre_grasp_distance)
        except ValueError as error:
            return ExecutionResult(GraspOutcome.INVALID_REQUEST, [], str(error), 0.0, False,
                                   phase=GraspPhase.VALIDATION)
        return ExecutionResult(outcome.outcome, list(outcome.held_objects), outcome.message,
                               outcome.duration, outcome.reachable,
                               list(outcome.touched_objects), outcome.phase,
                               simulated_time=float(outcome.simulated_time),
                               motion_times=dict(outcome.motion_times),
                               plan_failure=str(outcome.plan_failure))

    def execute_push(self, push: PushCandidate) -> ExecutionResult:
        """Execute a recovery push in the cell (the arm, planned motion); a request the
        cell refuses is invalid_request."""
        try:
            outcome = self.cell.push(push.pose, push.direction, push.distance, push.opening,
                                     push.descent)
        except ValueError as error:
            return ExecutionResult(GraspOutcome.INVALID_REQUEST, [], str(error), 0.0, False,
                                   phase=GraspPhase.VALIDATION)
        return ExecutionResult(outcome.outcome, [], outcome.message, outcome.duration,
                               outcome.reachable, list(outcome.touched_objects), outcome.phase,
                               simulated_time=float(outcome.simulated_time),
                               motion_times=dict(outcome.motion_times),
                               plan_failure=str(outcome.plan_failure))

    def push_reachable(self, push: PushCandidate):
        """Whether the cell plans the push (``push`` with ``check_only``); a request the
        cell refuses (ValueError, as in :meth:`execute_push`) is not reachable, with the
        cell's reason."""
        try:
            outcome = self.cell.push(push.pose, push.direction, push.distance, push.opening,
                                     push.descent, check_only=True)
        except ValueError as error:
            return False, f'invalid push request: {error}'
        return bool(outcome.reachable), outcome.message

    def identify(self, grasp: GraspCandidate, result: ExecutionResult) -> str:
        """Name of the object still in the basket nearest to the grasp's TCP (ground
        truth, evaluation only)."""
        best, name = np.inf, ''
        for item in self.cell.scene_state().objects:
            if item.in_basket:
                distance = float(np.linalg.norm(item.pose[:3, 3] - grasp.position))
                if distance < best:
                    best, name = distance, item.name
        return name

    def truth(self) -> Dict:
        """Ground-truth counts for the run summary (objects in the basket, removed)."""
        state = self.cell.scene_state()
        return dict(objects_in_basket=int(state.objects_in_basket),
                    objects_removed=int(state.objects_removed),
                    objects=[o.name for o in state.objects if o.in_basket])

    def feasibility(self) -> PerceptionFeasibility:
        """The executive's feasibility check from its settings, reachability from the cell."""
        reachable = self.reachable if self.settings.check_reachability else None
        return feasibility_from_settings(self.settings, self.cell.hand, reachable)

    # --- one run -------------------------------------------------------------------------------
    def run(self, request: RunRequest, log: AttemptLog,
            feedback: Optional[Callable[[Dict], None]] = None) -> RunResult:
        """One run of the executive's loop on the current scene (records in ``log``)."""
        feasibility = self.feasibility()
        recovery = None
        if self.settings.max_recoveries > 0 and self.cell.arm is not None:
            recovery = recovery_stages(self.settings, self.cell.hand, feasibility,
                                       self.execute_push, self.push_reachable)
        loop = EmptyBasketLoop(self.settings, self.perceive, self.plan, feasibility,
                               self.execute, log, feedback=feedback, identify=self.identify,
                               truth=self.truth, recovery=recovery)
        result = loop.run(request)
        self.attempt_records = loop.attempt_records
        return result


def run_request(planner: str, max_attempts: int, max_consecutive_failures: int,
                time_limit: float) -> RunRequest:
    """A RunRequest for one planner with no fallback (the benchmarks compare planners)."""
    return RunRequest(planner=planner, allow_fallback=False, max_attempts=int(max_attempts),
                      max_consecutive_failures=int(max_consecutive_failures),
                      time_limit=float(time_limit))


def start_planners(names: List[str], hand, substitutes: Optional[Dict[str, str]] = None,
                   required: Optional[List[str]] = None,
                   overrides: Optional[Dict[str, Dict[str, object]]] = None
                   ) -> Dict[str, GraspPlanner]:
    """The planner cores of ``names`` for ``hand`` (``substitutes`` maps a name to the core
    that serves it, e.g. ``{'haf': 'baseline'}``; ``overrides`` a name to fields of its
    settings). A core that cannot start is logged and left out; RuntimeError when one of
    ``required`` cannot start."""
    planners: Dict[str, GraspPlanner] = {}
    for name in names:
        core = (substitutes or {}).get(name, name)
        try:
            planners[name] = make_planner(core, hand, overrides={core: (overrides or {}).get(
                name) or {}})
        except PlannerNotAvailable as error:
            if name in (required or []):
                raise RuntimeError(f'planner {name} is not available: {error}') from error
            LOGGER.warning('planner %s is not available, runs go on without it: %s',
                           name, error)
    return planners


def run_in_process(cell, request: RunRequest, log_directory: Path,
                   settings: Optional[ExecutiveSettings] = None,
                   feedback: Optional[Callable[[Dict], None]] = None,
                   substitutes: Optional[Dict[str, str]] = None) -> RunResult:
    """One empty-the-basket run on ``cell`` (already reset) as the executive node would do
    it (its settings, fallback); writes the log and the summary into ``log_directory``."""
    settings = settings or load_executive_settings()
    wanted = ['haf', 'locomo'] if request.planner == 'both' or request.allow_fallback \
        else [request.planner]
    required = [request.planner] if request.planner != 'both' else (
        [] if request.allow_fallback else ['haf', 'locomo'])
    pipeline = SimPipeline(cell, settings, start_planners(wanted, cell.hand, substitutes,
                                                          required))
    log = AttemptLog.new_run(log_directory)
    try:
        result = pipeline.run(request, log, feedback)
    finally:
        log.close()
    write_summary(result.summary, log.path.parent, log.path.stem)
    return result


def main(argv=None) -> int:
    """Command line: runs in process (seeds seed .. seed + runs - 1), printed like the start
    script prints them, then Tables II and III over all runs."""
    parser = argparse.ArgumentParser(prog='bin_picking.sim_pipeline')
    parser.add_argument('--planner', choices=('haf', 'locomo', 'both'), default='both')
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
    logging.basicConfig(level=logging.INFO, format='[%(levelname)s] %(message)s')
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
