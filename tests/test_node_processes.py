"""Node-level behaviour through the real node processes (issues 12 and 15).

- the HAF node keeps planning after a reply without grasps (a flat plane);
- concurrent plan_grasps calls: every one is answered within its time budget, served or
  refused as busy with a message, and a later request is served;
- SIGINT / SIGTERM end every node within 2 s with exit 0 and no traceback, also the HAF
  planner mid-plan and the executive mid-goal (whose goal is aborted with a result);
- default-constructed requests mean the nodes' parameters; invalid goals are rejected;
- late subscribers get the markers and the camera pose (transient local);
- a parameter changed at run time takes effect; an unknown start-up name is warned about.
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import List

import numpy as np
import pytest

from conftest import call_service, spin_until_done
from test_haf_planner import box_scene

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CONFIG = Path(sys.prefix) / 'share' / 'bin_picking' / 'config'
NODES = ('robot_driver', 'basket_detector', 'haf_grasp_planner', 'locomo_grasp_planner',
         'executive')
EXIT_WITHIN = 2.0   # s from the signal to the process's exit (issue 15.4)


def node_args(name: str, *parameters: str) -> List[str]:
    arguments = ['--ros-args', '--params-file', str(CONFIG / f'{name}.yaml')]
    for parameter in parameters:
        arguments += ['-p', parameter]
    return arguments


@pytest.fixture
def client_node(ros_context, ros_executor):
    from rclpy.node import Node
    node = Node('node_process_test_client', context=ros_context)
    ros_executor.add_node(node)
    yield node
    node.destroy_node()


def plan_request(points, budget: float = 0.0, region: float = 0.3):
    """PlanGrasps request on ``points`` (world frame) in a ``region`` m square at the origin."""
    from bin_picking_interfaces.srv import PlanGrasps

    from bin_picking.ros_conversions import make_header, xyz_to_cloud
    request = PlanGrasps.Request()
    request.cloud = xyz_to_cloud(np.asarray(points, dtype=np.float32), make_header('world'))
    request.search_region_pose.orientation.w = 1.0
    request.search_region_size.x = region
    request.search_region_size.y = region
    request.search_region_size.z = 0.4
    request.max_tilt = math.radians(5)
    request.max_grasps = 5
    request.time_budget = float(budget)
    return request


def good_request(planner: str, budget: float = 0.0):
    """A request the planner serves with grasps: a box for HAF, LoCoMo's table scene."""
    # small clouds (2.6k / 5k points): 8 requests at once fit the default UDP socket buffer
    # (212 kB here); bigger bursts lose fragments that Fast DDS resends only after seconds
    if planner.startswith('haf'):
        return plan_request(box_scene((0.06, 0.13, 0.08), floor_half=0.12, spacing=0.006),
                            budget)
    from bin_picking.locomo_grasping import synthetic
    request = plan_request(synthetic.table_scene(spacing=0.006, noise=0.0005, seed=2)['points'],
                           budget)
    request.search_region_size.x = request.search_region_size.y = 0.0
    request.search_region_size.z = 0.0
    request.max_tilt = math.radians(20)
    return request


def flat_plane(count: int = 20000) -> np.ndarray:
    """``count`` points on z = 0 over a 0.3 m square: nothing to grasp."""
    rng = np.random.default_rng(1)
    return np.column_stack([rng.uniform(-0.15, 0.15, (count, 2)), np.zeros(count)])


def wait_for_service(node, executor, name: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while name not in dict(node.get_service_names_and_types()):
        executor.spin_once(timeout_sec=0.1)
        assert time.monotonic() < deadline, f'{name} never appeared'


def assert_clean_exit(process, started: float, signal_name: str) -> None:
    """Exit code 0 within EXIT_WITHIN s of ``started`` and no traceback in the output."""
    try:
        code = process.process.wait(timeout=10.0)
    except Exception:
        pytest.fail(f'{process.log_path.name} ignored {signal_name}:\n{process.output()}')
    took = time.monotonic() - started
    output = process.output()
    assert code == 0, f'{process.log_path.name}: exit {code} after {signal_name}\n{output}'
    assert 'Traceback' not in output, output
    assert took < EXIT_WITHIN, f'{process.log_path.name} took {took:.2f} s to exit'
    print(f'{process.log_path.name}: exit 0 {took:.2f} s after {signal_name}')


def test_haf_keeps_planning_after_a_reply_without_grasps(start_node, client_node,
                                                         ros_executor):
    from bin_picking_interfaces.srv import PlanGrasps
    start_node('haf_grasp_planner', node_args('haf_grasp_planner'))
    name = '/haf_grasp_planner/plan_grasps'
    good = plan_request(box_scene((0.06, 0.13, 0.08)))
    for _ in range(2):
        reply = call_service(client_node, ros_executor, PlanGrasps, name,
                             plan_request(flat_plane()), timeout=60.0)
        assert not reply.success and len(reply.grasps) == 0
        assert 'severity' not in reply.message, reply.message
        reply = call_service(client_node, ros_executor, PlanGrasps, name, good, timeout=60.0)
        assert reply.success, reply.message
        assert len(reply.grasps) > 0


@pytest.mark.parametrize('planner', ['haf_grasp_planner', 'locomo_grasp_planner'])
def test_concurrent_requests_are_all_answered_within_their_budget(planner, start_node,
                                                                  client_node, ros_executor):
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking_interfaces.srv import PlanGrasps
    # HAF searches 48 rolls here: plans of about a second, like LoCoMo's
    extra = ['roll_count:=48'] if planner.startswith('haf') else []
    process = start_node(planner, node_args(planner, 'request_queue_length:=2', *extra))
    name = f'/{planner}/plan_grasps'
    wait_for_service(client_node, ros_executor, name)
    # a budget of about three plans: one after the other, 8 requests would take far longer
    # (the cores do not bound their time by the budget exactly: issue 12.4)
    budget, slack = 3.0, 2.0     # slack: conversions, DDS and a loaded 2-core machine
    warm = call_service(client_node, ros_executor, PlanGrasps, name,
                        good_request(planner, budget))
    assert warm.success, warm.message
    clients = [client_node.create_client(PlanGrasps, name, qos_profile=SERVICE_CLIENT_QOS)
               for _ in range(8)]
    for client in clients:
        # one cheap call each (an empty cloud, refused at once): the server has matched
        # this client, so the timing below is the node's, not DDS discovery's
        assert client.wait_for_service(timeout_sec=10.0)
        refused = spin_until_done(ros_executor, client.call_async(PlanGrasps.Request()), 30.0)
        assert not refused.success
    sent = time.monotonic()
    requests = [good_request(planner, budget) for _ in clients]
    futures = [client.call_async(request) for client, request in zip(clients, requests)]
    answered = {}
    while len(answered) < len(futures) and time.monotonic() - sent < budget + 20.0:
        ros_executor.spin_once(timeout_sec=0.02)
        for index, future in enumerate(futures):
            if future.done() and index not in answered:
                answered[index] = (time.monotonic() - sent, future.result())
    assert len(answered) == 8, f'{8 - len(answered)} of 8 requests never answered'
    served = [reply for _, reply in answered.values() if reply.success]
    busy = [reply for _, reply in answered.values() if not reply.success]
    assert served, [reply.message for reply in busy]
    for reply in busy:
        assert reply.message.startswith('busy:'), reply.message
    # how many are served depends on how fast the plans are here; the rest are refused
    late = {index: round(took, 2) for index, (took, _) in answered.items()
            if took > budget + slack}
    assert not late, f'answered after the {budget} s budget (+{slack} s): {late}; ' + \
        ', '.join(f'{took:.2f} s' for took, _ in sorted(answered.values(), key=lambda a: a[0]))
    times = sorted(took for took, _ in answered.values())
    print(f'{planner}: {len(served)} served, {len(busy)} busy; answered after '
          + ', '.join(f'{took:.2f}' for took in times) + ' s')
    after = call_service(client_node, ros_executor, PlanGrasps, name, good_request(planner))
    assert after.success, after.message

    # a viewer that subscribes now still gets the markers of the last plan
    received = []
    latched = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    client_node.create_subscription(MarkerArray, f'/{planner}/markers', received.append,
                                    latched)
    deadline = time.monotonic() + 10.0
    while not received and time.monotonic() < deadline:
        ros_executor.spin_once(timeout_sec=0.05)
    assert received and len(received[0].markers) > 1
    assert process.process.poll() is None, process.output()


def _send_goal(node, executor, goal, timeout: float = 30.0):
    """(ActionClient, goal handle) of a sent EmptyBasket goal (handle None: not answered)."""
    from rclpy.action import ActionClient

    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking_interfaces.action import EmptyBasket
    client = ActionClient(node, EmptyBasket, '/executive/empty_basket',
                          goal_service_qos_profile=SERVICE_CLIENT_QOS,
                          result_service_qos_profile=SERVICE_CLIENT_QOS,
                          cancel_service_qos_profile=SERVICE_CLIENT_QOS)
    deadline = time.monotonic() + 60.0
    while not client.server_is_ready():
        executor.spin_once(timeout_sec=0.1)
        assert time.monotonic() < deadline, 'the executive action server never appeared'
    return client, spin_until_done(executor, client.send_goal_async(goal), timeout)


def test_sigint_ends_every_node_cleanly_also_mid_plan_and_mid_goal(start_node, client_node,
                                                                   ros_executor, tmp_path):
    from action_msgs.msg import GoalStatus

    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking_interfaces.action import EmptyBasket
    from bin_picking_interfaces.srv import PlanGrasps, ResetScene
    processes = {name: start_node(name, node_args(name)) for name in NODES[:4]}
    processes['executive'] = start_node('executive', node_args(
        'executive', f'log_directory:={tmp_path}', 'service_wait:=2.0'))
    reply = call_service(client_node, ros_executor, ResetScene, '/robot_driver/reset_scene',
                         ResetScene.Request(seed=3, object_count=3, object_set='cube'),
                         timeout=120.0)
    assert reply.success, reply.message
    wait_for_service(client_node, ros_executor, '/haf_grasp_planner/plan_grasps')
    _, handle = _send_goal(client_node, ros_executor, EmptyBasket.Goal(planner='locomo'))
    assert handle.accepted
    result_future = handle.get_result_async()
    deadline = time.monotonic() + 1.5        # into the run: a capture, detection or plan
    while time.monotonic() < deadline and not result_future.done():
        ros_executor.spin_once(timeout_sec=0.05)
    assert not result_future.done(), result_future.result().result.message
    started = time.monotonic()
    os.killpg(processes['executive'].process.pid, signal.SIGINT)
    result = spin_until_done(ros_executor, result_future, 5.0)
    assert result.status == GoalStatus.STATUS_ABORTED, result.result.message
    assert result.result.stop_reason == 'error'
    assert 'shutting down' in result.result.message, result.result.message
    assert_clean_exit(processes['executive'], started, 'SIGINT')
    assert Path(result.result.log_file).is_file()

    # the HAF planner mid-plan: 72 rolls x 3 tilts (set at run time) keep it busy for
    # seconds; with no queue, a second request is refused as busy: the first is planning
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    integer = ParameterType.PARAMETER_INTEGER
    changed = call_service(client_node, ros_executor, SetParameters,
                           '/haf_grasp_planner/set_parameters', SetParameters.Request(
                               parameters=[ParameterMsg(name=name, value=ParameterValue(
                                   type=integer, integer_value=value)) for name, value in
                                   (('roll_count', 72), ('request_queue_length', 0))]))
    assert all(r.successful for r in changed.results), [r.reason for r in changed.results]
    slow = plan_request(box_scene((0.06, 0.13, 0.08), floor_half=0.12, spacing=0.006),
                        budget=30.0)
    slow.max_tilt = math.radians(40)
    planning = client_node.create_client(PlanGrasps, '/haf_grasp_planner/plan_grasps',
                                         qos_profile=SERVICE_CLIENT_QOS)
    assert planning.wait_for_service(timeout_sec=10.0)
    first = planning.call_async(slow)
    time.sleep(0.5)
    second = call_service(client_node, ros_executor, PlanGrasps,
                          '/haf_grasp_planner/plan_grasps', slow)
    assert not second.success and second.message.startswith('busy:'), second.message
    assert not first.done()
    started = time.monotonic()
    for name in NODES[:4]:                # what Ctrl-C to a launch's process group does
        os.killpg(processes[name].process.pid, signal.SIGINT)
    for name in NODES[:4]:
        assert_clean_exit(processes[name], started, 'SIGINT')


def test_sigterm_ends_every_node_cleanly(start_node, client_node, ros_executor, tmp_path):
    from rcl_interfaces.srv import ListParameters

    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking_interfaces.srv import PlanGrasps
    processes = {name: start_node(name, node_args(name)) for name in NODES
                 if name != 'haf_grasp_planner'}
    # HAF searching 72 rolls x 3 tilts: a plan of seconds, under way at the signal
    processes['haf_grasp_planner'] = start_node('haf_grasp_planner', node_args(
        'haf_grasp_planner', 'roll_count:=72'))
    for name in NODES:      # every node up and answering
        call_service(client_node, ros_executor, ListParameters, f'/{name}/list_parameters',
                     ListParameters.Request(), timeout=90.0)
    slow = plan_request(box_scene((0.06, 0.13, 0.08), floor_half=0.12, spacing=0.006),
                        budget=30.0)
    slow.max_tilt = math.radians(40)
    planning = client_node.create_client(PlanGrasps, '/haf_grasp_planner/plan_grasps',
                                         qos_profile=SERVICE_CLIENT_QOS)
    assert planning.wait_for_service(timeout_sec=10.0)
    # one plan takes 0.8 s on an idle machine: four in the queue (1 planning + 3 waiting)
    # keep the node busy well past the signal on a fast machine as on a loaded one
    futures = [planning.call_async(slow) for _ in range(4)]
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        ros_executor.spin_once(timeout_sec=0.05)
    assert not all(f.done() for f in futures), [f.result().message for f in futures]
    started = time.monotonic()
    for name in NODES:
        os.killpg(processes[name].process.pid, signal.SIGTERM)
    for name in NODES:
        assert_clean_exit(processes[name], started, 'SIGTERM')


def test_default_requests_mean_the_parameters_and_invalid_goals_are_rejected(
        start_node, client_node, ros_executor, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

    from bin_picking_interfaces.action import EmptyBasket
    from bin_picking_interfaces.srv import Capture, DetectBasket, ExecuteGrasp, PlanGrasps
    from bin_picking_interfaces.srv import ResetScene, SceneState
    driver = start_node('robot_driver', node_args('robot_driver'))
    start_node('basket_detector', node_args('basket_detector'))
    locomo = start_node('locomo_grasp_planner', node_args('locomo_grasp_planner',
                                                          'num_hypothesis:=5'))
    executive = start_node('executive', node_args('executive', f'log_directory:={tmp_path}',
                                                  'service_wait:=1.0'))
    reply = call_service(client_node, ros_executor, ResetScene, '/robot_driver/reset_scene',
                         ResetScene.Request(), timeout=120.0)
    assert reply.success, reply.message
    configured = [line for line in (CONFIG / 'robot_driver.yaml').read_text().splitlines()
                  if line.strip().startswith('object_count:')][0]
    assert len(reply.object_names) == int(configured.split(':')[1].split('#')[0])
    reply = call_service(client_node, ros_executor, Capture, '/robot_driver/capture',
                         Capture.Request())
    assert reply.success and reply.cloud.width > 1000, reply.message
    reply = call_service(client_node, ros_executor, SceneState, '/robot_driver/scene_state',
                         SceneState.Request())
    assert reply.success, reply.message
    reply = call_service(client_node, ros_executor, ExecuteGrasp,
                         '/robot_driver/execute_grasp', ExecuteGrasp.Request())
    # the default pose (the world origin, at the arm's base) is answered: out of reach
    assert reply.outcome == 'unreachable' and not reply.reachable, reply.message
    assert reply.message and not reply.held_objects
    reply = call_service(client_node, ros_executor, DetectBasket,
                         '/basket_detector/detect_basket', DetectBasket.Request())
    assert not reply.success and reply.message      # no default cloud: refused, with a reason
    reply = call_service(client_node, ros_executor, PlanGrasps,
                         '/locomo_grasp_planner/plan_grasps', PlanGrasps.Request())
    assert not reply.success and reply.message and not reply.message.startswith('busy')

    # the camera pose, published at start and after each reset, reaches a late viewer
    poses = []
    latched = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    client_node.create_subscription(PoseStamped, '/robot_driver/camera_pose', poses.append,
                                    latched)
    deadline = time.monotonic() + 10.0
    while not poses and time.monotonic() < deadline:
        ros_executor.spin_once(timeout_sec=0.05)
    assert poses and poses[0].header.frame_id == 'world'
    assert poses[0].pose.position.z > 0.5      # above the basket, looking down

    # invalid goals are rejected when they arrive, each with its reason logged
    for goal in (EmptyBasket.Goal(planner='foo'), EmptyBasket.Goal(time_limit=float('nan')),
                 EmptyBasket.Goal(time_limit=-1.0), EmptyBasket.Goal(time_limit=float('inf')),
                 EmptyBasket.Goal(fallback=7)):
        _, handle = _send_goal(client_node, ros_executor, goal)
        assert not handle.accepted, goal
    output = executive.output()
    assert "goal rejected: unknown planner 'foo'" in output, output
    assert output.count('goal rejected: time_limit') == 3, output
    assert 'goal rejected: unknown fallback value 7' in output, output

    # {} is the executive's parameters: accepted and run (canceled here)
    _, handle = _send_goal(client_node, ros_executor, EmptyBasket.Goal())
    assert handle.accepted
    spin_until_done(ros_executor, handle.cancel_goal_async(), 10.0)
    result = spin_until_done(ros_executor, handle.get_result_async(), 120.0)
    assert result.result.stop_reason in ('canceled', 'emptied'), result.result.message

    # run-time parameters: a dynamic one changes, a fixed one is refused with the reason
    def set_parameter(name: str, value) -> object:
        kind = ParameterType.PARAMETER_INTEGER if isinstance(value, int) \
            else ParameterType.PARAMETER_STRING
        message = ParameterMsg(name=name, value=ParameterValue(
            type=kind, integer_value=value if isinstance(value, int) else 0,
            string_value=value if isinstance(value, str) else ''))
        return call_service(client_node, ros_executor, SetParameters,
                            '/locomo_grasp_planner/set_parameters',
                            SetParameters.Request(parameters=[message])).results[0]

    result = set_parameter('max_grasps', 3)
    assert result.successful, result.reason
    request = good_request('locomo')
    request.max_grasps = 0                      # the planner's own (now changed) setting
    reply = call_service(client_node, ros_executor, PlanGrasps,
                         '/locomo_grasp_planner/plan_grasps', request)
    assert reply.success and 0 < len(reply.grasps) <= 3, reply.message
    result = set_parameter('hand_profile', 'sensorhand')
    assert not result.successful and 'fixed at start-up' in result.reason, result.reason
    result = set_parameter('num_hypotheses', 0)
    assert not result.successful
    assert "'num_hypothesis' given at start-up is not a parameter" in locomo.output()
    assert "did you mean 'num_hypotheses'" in locomo.output()
    assert driver.process.poll() is None and executive.process.poll() is None
