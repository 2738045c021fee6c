"""Client of the whole graph: wait for every service, reset the scene, send EmptyBasket.

``python -m bin_picking.executive.send_goal --planner locomo --objects 3 --seed 0``
(ros2cli is not available from PyPI, so the start script uses this). Prints one line per
feedback message, then the run summary (the HAF paper's Tables II and III).

Exit codes: 0 basket emptied; 1 run ended without emptying the basket; 2 goal aborted,
rejected or canceled; 3 the graph did not come up; 130 interrupted (the goal is canceled).
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from bin_picking.node_support import SERVICE_CLIENT_QOS

DRIVER = '/robot_driver'
DETECTOR = '/basket_detector/detect_basket'
PLANNER_SERVICES = {'haf': '/haf_grasp_planner/plan_grasps',
                    'locomo': '/locomo_grasp_planner/plan_grasps'}
ACTION = '/executive/empty_basket'


def required_services(planner: str) -> List[Tuple[str, str]]:
    """(service name, type name) pairs the run needs for ``planner`` (haf, locomo, both)."""
    services = [(f'{DRIVER}/reset_scene', 'ResetScene'), (f'{DRIVER}/capture', 'Capture'),
                (f'{DRIVER}/execute_grasp', 'ExecuteGrasp'),
                (f'{DRIVER}/scene_state', 'SceneState'), (DETECTOR, 'DetectBasket')]
    planners = ['haf', 'locomo'] if planner == 'both' else [planner]
    return services + [(PLANNER_SERVICES[p], 'PlanGrasps') for p in planners]


def parse_arguments(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    parser = argparse.ArgumentParser(prog='send_goal', description=__doc__.splitlines()[0])
    parser.add_argument('--planner', choices=('haf', 'locomo', 'both'), default='both')
    parser.add_argument('--objects', type=int, default=-1,
                        help="objects in the pile (default: the driver's parameter)")
    parser.add_argument('--object-set', default='', help="object set (default: the driver's)")
    parser.add_argument('--seed', type=int, default=0, help='scene seed')
    parser.add_argument('--no-reset', action='store_true', help='keep the current scene')
    parser.add_argument('--no-fallback', action='store_true',
                        help='do not use the other planner when the chosen one is down')
    parser.add_argument('--max-attempts', type=int, default=0, help="0 = executive's")
    parser.add_argument('--max-consecutive-failures', type=int, default=0,
                        help="0 = executive's")
    parser.add_argument('--time-limit', type=float, default=0.0, help="s, 0 = executive's")
    parser.add_argument('--wait', type=float, default=120.0,
                        help='s to wait for every service and the action server')
    parser.add_argument('--optional', default='',
                        help='comma-separated planners not to wait for (e.g. haf)')
    return parser.parse_args(argv)


class GoalClient(Node):
    """Waits for the graph, resets the scene and runs one EmptyBasket goal."""

    def __init__(self) -> None:
        super().__init__('empty_basket_client')
        from bin_picking_interfaces.action import EmptyBasket
        self.action = ActionClient(self, EmptyBasket, ACTION,
                                   goal_service_qos_profile=SERVICE_CLIENT_QOS,
                                   result_service_qos_profile=SERVICE_CLIENT_QOS,
                                   cancel_service_qos_profile=SERVICE_CLIENT_QOS)

    def wait_for_graph(self, services: List[Tuple[str, str]], timeout: float,
                       planners_any: Sequence[str] = (), grace: float = 15.0) -> List[str]:
        """Names of the services (and the action) still missing after ``timeout`` s.

        ``planners_any``: planner services of which one is enough (the goal allows a
        fallback): once everything else and one of them answer, the others get ``grace``
        more seconds and are then left out (reported, not missing).
        """
        import bin_picking_interfaces.srv as srv
        clients = {name: self.create_client(getattr(srv, kind), name,
                                            qos_profile=SERVICE_CLIENT_QOS)
                   for name, kind in services}
        deadline = time.monotonic() + timeout
        grace_deadline = None
        missing = list(clients)
        while True:
            missing = [name for name, client in clients.items() if not client.service_is_ready()]
            if not self.action.server_is_ready():
                missing.append(ACTION)
            if not missing:
                break
            now = time.monotonic()
            if planners_any and set(missing) < set(planners_any):   # one planner is up
                if grace_deadline is None:
                    grace_deadline = now + grace
                elif now > grace_deadline:
                    _print('[send_goal] not answering, the run goes on without: '
                           + ', '.join(missing))
                    missing = []
                    break
            if now > deadline:
                break
            time.sleep(0.2)
        for client in clients.values():
            self.destroy_client(client)
        return missing

    def call(self, kind: str, name: str, request, timeout: float):
        """Blocking service call (the node spins in another thread)."""
        import bin_picking_interfaces.srv as srv
        client = self.create_client(getattr(srv, kind), name, qos_profile=SERVICE_CLIENT_QOS)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise RuntimeError(f'{name} is not available')
            future = client.call_async(request)
            done = threading.Event()
            future.add_done_callback(lambda _: done.set())
            if not done.wait(timeout):
                raise RuntimeError(f'{name} did not answer within {timeout:.0f} s')
            return future.result()
        finally:
            self.destroy_client(client)


def _print(text: str) -> None:
    print(text, flush=True)


def run(args: argparse.Namespace, client: GoalClient) -> int:
    """The client's work once rclpy spins; returns the exit code."""
    from bin_picking_interfaces.action import EmptyBasket
    from bin_picking_interfaces.srv import ResetScene, SceneState
    optional = {p.strip() for p in args.optional.split(',') if p.strip()}
    services = [(n, k) for n, k in required_services(args.planner)
                if not any(n == PLANNER_SERVICES.get(p) for p in optional)]
    started = time.monotonic()
    planners = ['haf', 'locomo'] if args.planner == 'both' else [args.planner]
    any_of = [PLANNER_SERVICES[p] for p in planners] if args.planner == 'both' \
        and not args.no_fallback else []
    missing = client.wait_for_graph(services, args.wait, any_of)
    if missing:
        _print(f'[send_goal] the graph is not complete after {args.wait:.0f} s; missing: '
               + ', '.join(missing))
        return 3
    state = client.call('SceneState', f'{DRIVER}/scene_state', SceneState.Request(), 30.0)
    _print(f'[send_goal] every service answers ({time.monotonic() - started:.1f} s); '
           f'driver reports {len(state.objects)} objects')
    if not args.no_reset:
        request = ResetScene.Request(seed=int(args.seed), object_count=int(args.objects),
                                     object_set=args.object_set)
        reply = client.call('ResetScene', f'{DRIVER}/reset_scene', request, 120.0)
        if not reply.success:
            _print(f'[send_goal] reset_scene refused: {reply.message}')
            return 2
        _print(f'[send_goal] scene reset (seed {args.seed}): {len(reply.object_names)} objects '
               f'settled in {reply.settle_time:.2f} s: {", ".join(reply.object_names)}')
    fallback = (EmptyBasket.Goal.FALLBACK_FORBID if args.no_fallback
                else EmptyBasket.Goal.FALLBACK_PARAMETER)
    goal = EmptyBasket.Goal(planner=args.planner, fallback=fallback,
                            max_attempts=max(0, args.max_attempts),
                            max_consecutive_failures=max(0, args.max_consecutive_failures),
                            time_limit=max(0.0, args.time_limit))

    def on_feedback(message) -> None:
        f = message.feedback
        if f.event:
            _print(f'[feedback] event {f.event_number} {f.event} planner {f.planner or "-"}: '
                   f'{f.reason} | after {f.attempts_done} attempts | objects seen left '
                   f'{f.objects_seen_left} | {f.elapsed:.1f} s')
        else:
            _print(f'[feedback] attempt {f.attempt} planner {f.planner or "-"} score '
                   f'{f.score:.3f} {f.outcome}: {f.reason} | object {f.object_name or "?"} | '
                   f'objects seen left {f.objects_seen_left} | {f.elapsed:.1f} s')

    send = client.action.send_goal_async(goal, feedback_callback=on_feedback)
    while not send.done():
        time.sleep(0.05)
    handle = send.result()
    if handle is None or not handle.accepted:
        _print('[send_goal] the executive rejected the goal')
        return 2
    client.goal_handle = handle
    result_future = handle.get_result_async()
    while not result_future.done():
        time.sleep(0.1)
    wrapped = result_future.result()
    result = wrapped.result
    _print(f'[send_goal] run ended: {result.stop_reason}: {result.message}')
    _print(f'[send_goal] objects removed {result.objects_removed}/{result.objects_initial}, '
           f'attempts {result.grasp_attempts}, failures {result.grasp_failures}, first-try '
           f'successes {result.first_try_successes}, {result.total_time:.1f} s')
    _print(f'[send_goal] attempt log: {result.log_file}')
    if result.log_file:
        summary = Path(result.log_file).with_name(Path(result.log_file).stem + '_summary.txt')
        if summary.exists():
            _print(summary.read_text().rstrip())
    from action_msgs.msg import GoalStatus
    if wrapped.status != GoalStatus.STATUS_SUCCEEDED:
        return 2
    return 0 if result.basket_emptied else 1


CANCEL_WAIT = 10.0   # s to wait for the canceled run's result after Ctrl-C


def _terminate(signum, frame) -> None:
    raise KeyboardInterrupt


def _cancel_and_report(goal_handle, timeout: float) -> None:
    """Cancel the goal and print its result if it arrives within ``timeout`` s."""
    cancel = goal_handle.cancel_goal_async()
    result_future = goal_handle.get_result_async()
    deadline = time.monotonic() + timeout
    while not result_future.done() and time.monotonic() < deadline:
        time.sleep(0.05)
    if result_future.done() and result_future.result() is not None:
        result = result_future.result().result
        _print(f'[send_goal] run ended: {result.stop_reason}: {result.message}; attempt '
               f'log: {result.log_file}')
    elif not cancel.done():
        _print('[send_goal] the executive did not confirm the cancel')


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point: ``python -m bin_picking.executive.send_goal [options]``."""
    args = parse_arguments(list(sys.argv[1:] if argv is None else argv))
    # a background job of a script starts with SIGINT ignored: take Ctrl-C and SIGTERM back
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminate)
    rclpy.init()
    client = GoalClient()
    client.goal_handle = None
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(client)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    code = 2
    try:
        code = run(args, client)
    except KeyboardInterrupt:
        code = 130
        if client.goal_handle is not None:
            _print('[send_goal] interrupted: canceling the goal (it stops after the current '
                   'motion)')
            try:
                _cancel_and_report(client.goal_handle, CANCEL_WAIT)
            except KeyboardInterrupt:
                pass
        else:
            _print('[send_goal] interrupted')
    except RuntimeError as error:
        _print(f'[send_goal] {error}')
        code = 2
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=2.0)
        client.action.destroy()
        client.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
