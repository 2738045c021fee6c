"""ROS 2 node ``executive``: the empty-the-basket loop against the other four nodes.

Thin node: it declares ExecutiveSettings (defaults in config/executive.yaml), serves the
action ``~/empty_basket`` (bin_picking_interfaces/action/EmptyBasket) and turns the loop's
stages into service calls:

- perceive: robot_driver ``~/capture`` then basket_detector ``~/detect_basket``;
- plan: haf_grasp_planner / locomo_grasp_planner ``~/plan_grasps`` (search region = the
  basket's inner volume, basket as obstacle);
- check: python-fcl collisions in the core, reachability through the driver's
  ``~/execute_grasp`` with ``check_only=true``;
- execute: ``~/execute_grasp``; ground truth for the records: ``~/scene_state``.

A service that is not there or does not answer in time becomes the loop's
PlannerUnavailable / DriverFailure / PerceptionFailure: the goal reports it in feedback,
falls back to the other planner when allowed, and aborts with a clear message when the
driver is gone. A planner that refuses a request as busy counts as unavailable for that plan.
The node keeps serving goals either way.

Goals are checked when they arrive: an unknown planner or fallback value, or a time limit
that is negative, NaN or infinite, is rejected with the reason logged; a goal that arrives
while a run is in progress or the node is shutting down is rejected too. Feedback comes per
grasp attempt (``attempt`` 1, 2, ...) and per event (``event`` set, ``event_number`` 1, 2,
... and ``attempt`` 0). On SIGINT/SIGTERM a running goal is aborted with a result (the
stage under way is given up) before the node exits. The limits and search settings marked
dynamic can change at run time; they apply from the next goal.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from bin_picking.executive.feasibility import feasibility_from_settings
from bin_picking.executive.loop import DriverFailure, EmptyBasketLoop, ExecutionResult
from bin_picking.executive.loop import Perception, PerceptionFailure, PlannerUnavailable
from bin_picking.executive.loop import RunRequest, StageError
from bin_picking.executive.records import AttemptLog, default_log_directory
from bin_picking.executive.records import format_summary_text, write_summary
from bin_picking.executive.recorder import ExecutiveRecording
from bin_picking.executive.recovery import PushCandidate, recovery_stages
from bin_picking.executive.settings import ExecutiveSettings, NODE_NAME
from bin_picking.grasp import GraspCandidate
from bin_picking.hand_check import driver_node_of_service, HandCheck
from bin_picking.hand_geometry import hand_profile
from bin_picking.node_support import BUSY_PREFIX, counted_work, SERVICE_CLIENT_QOS, spin_node
from bin_picking.outcomes import GraspOutcome, GraspPhase
from bin_picking.planning import PlanResult, region_pose_and_size, search_region
from bin_picking.ros_conversions import array_to_vector3, basket_to_msg, cloud_to_xyz, grasp_to_msg
from bin_picking.ros_conversions import make_header
from bin_picking.ros_conversions import matrix_to_pose, matrix_to_pose_stamped
from bin_picking.ros_conversions import msg_to_basket, msg_to_grasp, pose_to_matrix
from bin_picking.ros_parameters import declare_settings
from bin_picking_interfaces.action import EmptyBasket
from bin_picking_interfaces.srv import Capture, DetectBasket, ExecuteGrasp, PlanGrasps
from bin_picking_interfaces.srv import SceneState

WORLD_FRAME = 'world'
VANISH_POLL = 0.25     # s between checks that a called service is still in the graph
VANISH_GRACE = 1.0     # s a service may be missing from the graph before a call is given up
KNOWN_DOWN_WAIT = 0.3  # s to wait for a service that was absent at its last call
RESULT_FLUSH = 0.2     # s between a goal's end and the node's exit (the result is on its way)


class ShuttingDown(StageError):
    """The executive received SIGINT/SIGTERM: the stage under way is given up."""


@dataclass
class RosPerception(Perception):
    """A Perception that keeps the detector's object cloud message for the planners."""

    object_cloud: Optional[PointCloud2] = None


class ServiceCaller:
    """Blocking service calls from an action thread, with an availability wait and a
    reply timeout; failures raise the given StageError type with a sentence."""

    def __init__(self, node: Node, service_type, name: str, group,
                 stopping: Optional[threading.Event] = None) -> None:
        self.name = name
        self.client = node.create_client(service_type, name, qos_profile=SERVICE_CLIENT_QOS,
                                         callback_group=group)
        self.known_down = False     # absent at the last call: do not wait long again
        self.stopping = stopping or threading.Event()   # set: give up at once (shutdown)

    def call(self, request, timeout: float, wait: float, error_type=StageError):
        """The response, or ``error_type`` when the service is absent or silent.

        A service found absent is waited for only ``KNOWN_DOWN_WAIT`` s at the next calls
        (a planner that is down does not cost ``wait`` s per plan), until it is back.
        """
        if self.known_down:
            wait = min(wait, KNOWN_DOWN_WAIT)
        waited_until = time.monotonic() + wait
        while not self.client.wait_for_service(
                timeout_sec=min(VANISH_POLL, max(0.0, waited_until - time.monotonic()))):
            self._check_stopping()
            if time.monotonic() >= waited_until:
                self.known_down = True
                raise error_type(f'{self.name} is not available (waited {wait:.1f} s)')
        self.known_down = False
        future = self.client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        deadline = time.monotonic() + timeout
        gone_since = None
        while not done.wait(min(VANISH_POLL, max(0.0, deadline - time.monotonic()))):
            if self.stopping.is_set():
                self.client.remove_pending_request(future)
                self._check_stopping()
            now = time.monotonic()
            if now >= deadline:
                self.client.remove_pending_request(future)
                raise error_type(f'{self.name} did not answer within {timeout:.1f} s')
            # a server that died mid-call never answers: notice it is gone from the graph
            if self.client.service_is_ready():
                gone_since = None
            elif gone_since is None:
                gone_since = now
            elif now - gone_since > VANISH_GRACE:
                self.client.remove_pending_request(future)
                raise error_type(f'{self.name} went away while serving the request (its '
                                 'node stopped or crashed)')
        if future.exception() is not None:
            raise error_type(f'{self.name} failed: {future.exception()!r}')
        response = future.result()
        if response is None:
            raise error_type(f'{self.name} returned no response')
        return response

    def _check_stopping(self) -> None:
        if self.stopping.is_set():
            raise ShuttingDown(f'the executive is shutting down (SIGINT/SIGTERM): gave up '
                               f'waiting for {self.name}')


class ExecutiveNode(Node):
    """Serves ``~/empty_basket``; one goal at a time."""

    EXECUTOR_THREADS = 4

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.settings: ExecutiveSettings = declare_settings(self, ExecutiveSettings, NODE_NAME,
                                                            on_change=self._take_settings)
        self.hand_check = HandCheck(self, self.settings.hand_profile,
                                    driver_node_of_service(self.settings.capture_service))
        self.hand = hand_profile(self.settings.hand_profile)
        group = ReentrantCallbackGroup()
        s = self.settings
        self._stopping = threading.Event()
        self._goal_ended = 0.0      # time.monotonic() when the last goal returned its result

        def caller(service_type, name: str) -> ServiceCaller:
            return ServiceCaller(self, service_type, name, group, self._stopping)

        self.capture = caller(Capture, s.capture_service)
        self.execute_grasp = caller(ExecuteGrasp, s.execute_service)
        self.detect = caller(DetectBasket, s.detect_basket_service)
        self.planners = {'haf': caller(PlanGrasps, s.haf_service),
                         'locomo': caller(PlanGrasps, s.locomo_service)}
        self.scene_state = caller(SceneState, s.scene_state_service) \
            if s.scene_state_service else None
        self.recording = ExecutiveRecording(
            self, s.record_file, {'haf': s.haf_service, 'locomo': s.locomo_service},
            s.detect_basket_service, group)
        self._busy = threading.Lock()
        self._action = ActionServer(self, EmptyBasket, '~/empty_basket',
                                    execute_callback=self._run_goal,
                                    goal_callback=self._on_goal,
                                    cancel_callback=lambda _: CancelResponse.ACCEPT,
                                    callback_group=ReentrantCallbackGroup())
        self.get_logger().info(f'ready: action {self.get_fully_qualified_name()}/empty_basket, '
                               f'default planner {s.planner}')

    # --- parameters and shutdown ---------------------------------------------------------
    def _take_settings(self, settings: ExecutiveSettings) -> None:
        """Run-time parameter change (dynamic fields only): used from the next goal."""
        self.settings = settings

    def request_shutdown(self) -> None:
        """SIGINT/SIGTERM (called by spin_node): refuse new goals, give up the running
        goal's stage under way so that the goal is aborted with a result."""
        self._stopping.set()

    def shutdown_ready(self) -> bool:
        """No goal running, and the last result had RESULT_FLUSH s to leave."""
        return not self._busy.locked() and time.monotonic() - self._goal_ended > RESULT_FLUSH

    def destroy_node(self) -> None:
        """Destroy the action server too (rclpy leaves it to garbage collection: after a
        fast exit its services stayed in the graph for the whole DDS lease), then the node."""
        self._action.destroy()
        super().destroy_node()

    # --- action plumbing ------------------------------------------------------------------
    def _request_of(self, goal) -> RunRequest:
        """The goal validated against the settings; ValueError says what is wrong."""
        fallback = {EmptyBasket.Goal.FALLBACK_PARAMETER: None,
                    EmptyBasket.Goal.FALLBACK_ALLOW: True,
                    EmptyBasket.Goal.FALLBACK_FORBID: False}
        if not math.isfinite(goal.time_limit) or goal.time_limit < 0.0:
            raise ValueError(f'time_limit {goal.time_limit} s must be a finite number >= 0 '
                             '(0 = the executive\'s parameter)')
        if goal.fallback not in fallback:
            raise ValueError(f'unknown fallback value {goal.fallback}: use 0 (the parameter), '
                             '1 (allow) or 2 (forbid)')
        return RunRequest.from_goal(
            self.settings, planner=goal.planner, allow_fallback=fallback[goal.fallback],
            max_attempts=goal.max_attempts,
            max_consecutive_failures=goal.max_consecutive_failures,
            time_limit=goal.time_limit)

    def _on_goal(self, goal) -> GoalResponse:
        if self._stopping.is_set():
            self.get_logger().warning('goal rejected: the executive is shutting down')
            return GoalResponse.REJECT
        if self._busy.locked():
            self.get_logger().warning('goal rejected: a run is in progress')
            return GoalResponse.REJECT
        try:
            self._request_of(goal)
        except ValueError as error:
            self.get_logger().warning(f'goal rejected: {error}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _run_goal(self, goal_handle) -> EmptyBasket.Result:
        result = EmptyBasket.Result()
        if not self._busy.acquire(blocking=False):
            goal_handle.abort()
            result.stop_reason, result.message = 'error', 'another run is in progress'
            return result
        try:
            with counted_work():
                return self._run_locked(goal_handle, result)
        finally:
            self._goal_ended = time.monotonic()
            self._busy.release()

    def _run_locked(self, goal_handle, result: EmptyBasket.Result) -> EmptyBasket.Result:
        goal = goal_handle.request
        try:
            request = self._request_of(goal)
        except ValueError as error:   # the settings changed since the goal was accepted
            goal_handle.abort()
            result.stop_reason, result.message = 'error', f'invalid goal: {error}'
            self.get_logger().warning(result.message)
            return result
        directory = default_log_directory(self.settings.log_directory)
        log = AttemptLog.new_run(directory)
        recording = self.recording.start_run()
        self.get_logger().info(f'run started: planner {request.planner}, log {log.path}'
                               + (f', recording {recording}' if recording else ''))

        events = [0]

        def feedback(values: Dict) -> None:
            event = str(values.get('event', ''))
            done = int(values['attempt'])
            if event:
                events[0] += 1
            message = EmptyBasket.Feedback(
                attempt=0 if event else done, event=event,
                event_number=events[0] if event else 0, attempts_done=done,
                planner=str(values['planner']), score=float(values['score']),
                outcome='' if event else str(values['outcome']),
                reason=str(values['reason']), object_name=str(values['object_name']),
                objects_seen_left=int(max(0, values['objects_seen_left'])),
                elapsed=float(values['elapsed']))
            goal_handle.publish_feedback(message)
            self.recording.attempt(message)
            if event:
                self.get_logger().info(
                    f'event {message.event_number} {event} [{message.planner or "-"}]: '
                    f'{message.reason} (after {done} attempts)')
            else:
                self.get_logger().info(
                    f'attempt {message.attempt} [{message.planner or "-"}] {message.outcome}: '
                    f'{message.reason} (objects seen left {message.objects_seen_left})')

        reachable = self._reachable if self.settings.check_reachability else None
        feasibility = feasibility_from_settings(self.settings, self.hand, reachable)
        recovery = recovery_stages(self.settings, self.hand, feasibility, self._execute_push,
                                   self._push_reachable) \
            if self.settings.max_recoveries > 0 else None
        loop = EmptyBasketLoop(
            self.settings, self._perceive, self._plan, feasibility, self._execute, log,
            feedback=feedback,
            should_stop=lambda: goal_handle.is_cancel_requested or self._stopping.is_set(),
            identify=self._identify if self.scene_state else None,
            truth=self._truth if self.scene_state else None, recovery=recovery)
        try:
            run = loop.run(request)
        except BaseException:
            self.recording.end_run()
            raise
        finally:
            log.close()
        summary = run.summary
        paths = write_summary(summary, log.path.parent, log.path.stem)
        text = format_summary_text(summary)
        self.get_logger().info(f'run ended ({run.stop_reason}): {run.message}\n{text}\n'
                               f'summary: {paths["text"]}')
        result.basket_emptied = bool(summary.basket_emptied)
        result.message = run.message
        result.stop_reason = run.stop_reason
        result.objects_initial = int(max(0, summary.objects_initial))
        result.objects_removed = int(max(0, summary.objects_removed))
        result.grasp_attempts = int(summary.grasp_attempts)
        result.grasp_failures = int(summary.grasp_failures)
        result.first_try_successes = int(summary.first_try_successes)
        result.log_file = run.log_file
        result.total_time = float(summary.total_time)
        if recording:
            counts = self.recording.end_run(result)
            self.get_logger().info(f'recorded {sum(counts.values())} messages on '
                                   f'{len(counts)} topics into {recording}')
        if self._stopping.is_set() and not goal_handle.is_cancel_requested:
            if run.stop_reason in ('canceled', 'error'):
                result.stop_reason = 'error'
                result.message = ('aborted: the executive is shutting down (SIGINT/SIGTERM); '
                                  + run.message)
            goal_handle.abort()
        elif run.stop_reason == 'canceled' and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif run.stop_reason == 'error':
            goal_handle.abort()
        else:
            goal_handle.succeed()
        return result

    # --- the loop's stages as service calls ----------------------------------------------
    def _perceive(self) -> Perception:
        s = self.settings
        started = time.perf_counter()
        capture = self.capture.call(Capture.Request(camera=''), s.driver_timeout,
                                    s.service_wait, DriverFailure)
        if not capture.success:
            raise PerceptionFailure(f'capture failed: {capture.message}')
        captured = time.perf_counter()
        detection = self.detect.call(DetectBasket.Request(cloud=capture.cloud),
                                     s.detect_timeout, s.service_wait, PerceptionFailure)
        if not detection.success:
            raise PerceptionFailure(f'basket detection failed: {detection.message}')
        detected = time.perf_counter()
        self.recording.perception(capture, detection)
        try:
            basket = msg_to_basket(detection.basket) if detection.basket_found else None
            points = cloud_to_xyz(detection.object_cloud)
        except ValueError as error:
            raise PerceptionFailure(f'basket detector reply is unusable: {error}') from error
        finished = time.perf_counter()
        return RosPerception(object_points=points, basket=basket,
                             support_height=float(detection.support_height),
                             duration=finished - started, message=detection.message,
                             stage_times=dict(capture=captured - started,
                                              detect=detected - captured,
                                              convert=finished - detected,
                                              cloud_points=float(capture.cloud.width
                                                                 * capture.cloud.height)),
                             object_cloud=detection.object_cloud)

    def _plan(self, planner: str, perception: RosPerception) -> PlanResult:
        s = self.settings
        request = PlanGrasps.Request(cloud=perception.object_cloud)
        if perception.basket is not None:
            basket = perception.basket
            region_pose, region_size = region_pose_and_size(search_region(basket))
            request.search_region_pose = matrix_to_pose(region_pose)
            request.search_region_size = array_to_vector3(region_size)
            request.has_basket = True
            request.basket = basket_to_msg(basket, make_header(WORLD_FRAME))
        request.approach_vector.z = -1.0
        request.max_tilt = float(s.max_tilt)
        request.gripper_opening = float(self.hand.max_opening)
        request.max_grasps = int(s.max_grasps)
        response = self.planners[planner].call(request, s.planner_timeout, s.service_wait,
                                               PlannerUnavailable)
        self.recording.plan(response)
        if not response.success and response.message.startswith(BUSY_PREFIX):
            raise PlannerUnavailable(f'{self.planners[planner].name} refused the request: '
                                     f'{response.message}')
        if not response.success:
            return PlanResult(planner, [], response.message,
                              planning_time=float(response.planning_time))
        grasps: List[GraspCandidate] = []
        refused = 0
        for message in response.grasps:
            try:
                grasp = msg_to_grasp(message)
            except ValueError:
                refused += 1
                continue
            if not grasp.planner:
                grasp.planner = planner
            grasps.append(grasp)
        note = response.message + (f' ({refused} malformed grasps ignored)' if refused else '')
        return PlanResult(planner, grasps, note, planning_time=float(response.planning_time))

    def _grasp_request(self, pose: np.ndarray, opening: float, distance: float,
                       check_only: bool) -> ExecuteGrasp.Request:
        return ExecuteGrasp.Request(
            grasp_pose=matrix_to_pose_stamped(pose, make_header(WORLD_FRAME)),
            opening_width=float(opening), pre_grasp_distance=float(distance),
            check_only=check_only)

    def _reachable(self, pose: np.ndarray, opening: float, distance: float):
        s = self.settings
        response = self.execute_grasp.call(self._grasp_request(pose, opening, distance, True),
                                           s.driver_timeout, s.service_wait, DriverFailure)
        if not response.success:
            return False, response.message
        return bool(response.reachable), response.message

    def _execute(self, grasp: GraspCandidate) -> ExecutionResult:
        s = self.settings
        opening = grasp.opening_width if grasp.opening_width > 0 else self.hand.max_opening
        opening = min(float(opening), self.hand.max_opening)
        started = time.perf_counter()
        request = self._grasp_request(grasp.pose, opening, grasp.pre_grasp_distance, False)
        self.recording.executed(grasp_to_msg(grasp, make_header(WORLD_FRAME)),
                                request.grasp_pose)
        response = self.execute_grasp.call(request, s.execute_timeout, s.service_wait,
                                           DriverFailure)
        duration = float(response.execution_time) or time.perf_counter() - started
        outcome, phase = _outcome_and_phase(response)
        if not response.success:
            return ExecutionResult(outcome, [], response.message, duration,
                                   bool(response.reachable), phase=phase)
        return ExecutionResult(outcome, list(response.held_objects), response.message,
                               duration, bool(response.reachable),
                               list(response.touched_objects), phase)

    def _push_request(self, push: PushCandidate, check_only: bool) -> ExecuteGrasp.Request:
        request = self._grasp_request(push.pose, push.opening, push.descent, check_only)
        request.mode = ExecuteGrasp.Request.MODE_PUSH
        request.push_direction = array_to_vector3(np.asarray(push.direction, dtype=float))
        request.push_distance = float(push.distance)
        return request

    def _push_reachable(self, push: PushCandidate):
        s = self.settings
        response = self.execute_grasp.call(self._push_request(push, True), s.driver_timeout,
                                           s.service_wait, DriverFailure)
        if not response.success:
            return False, response.message
        return bool(response.reachable), response.message

    def _execute_push(self, push: PushCandidate) -> ExecutionResult:
        """A recovery push by the driver (ExecuteGrasp with mode push)."""
        s = self.settings
        started = time.perf_counter()
        response = self.execute_grasp.call(self._push_request(push, False),
                                           s.execute_timeout, s.service_wait, DriverFailure)
        duration = float(response.execution_time) or time.perf_counter() - started
        outcome, phase = _outcome_and_phase(response)
        return ExecutionResult(outcome, [], response.message, duration,
                               bool(response.reachable), list(response.touched_objects), phase,
                               plan_failure=str(response.plan_failure))

    def _scene(self):
        s = self.settings
        response = self.scene_state.call(SceneState.Request(), s.driver_timeout,
                                         min(s.service_wait, 2.0), StageError)
        if not response.success:
            raise StageError(f'scene_state failed: {response.message}')
        return response

    def _truth(self) -> Optional[Dict]:
        state = self._scene()
        return dict(objects_in_basket=int(state.objects_in_basket),
                    objects_removed=int(state.objects_removed),
                    objects=[o.name for o in state.objects if o.in_basket])

    def _identify(self, grasp: GraspCandidate, result: ExecutionResult) -> str:
        """Name of the object (ground truth, evaluation only) nearest to the grasp's TCP."""
        state = self._scene()
        best, name = np.inf, ''
        for item in state.objects:
            if not item.in_basket:
                continue
            try:
                position = pose_to_matrix(item.pose)[:3, 3]
            except ValueError:
                continue
            distance = float(np.linalg.norm(position - grasp.position))
            if distance < best:
                best, name = distance, item.name
        return name


def _outcome_and_phase(response) -> Tuple[GraspOutcome, Optional[GraspPhase]]:
    """The outcome and phase of an ExecuteGrasp reply (grasp or push); an empty outcome is
    invalid_request. DriverFailure for a value this executive does not know."""
    try:
        outcome = GraspOutcome(response.outcome or GraspOutcome.INVALID_REQUEST)
        phase = GraspPhase(response.phase) if response.phase else None
    except ValueError as error:
        raise DriverFailure(f'the driver replied with an unknown outcome or phase: '
                            f'{error}') from error
    return outcome, phase


def main(args: Optional[list] = None) -> int:
    """Entry point ``executive``: spin the node on a multi-threaded executor."""
    return spin_node(ExecutiveNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
