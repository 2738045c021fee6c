"""Every node is installed for ``ros2 run`` and, started as its own process, answers.

"Answers" means: the node's parameter services reply (every rclpy node has them) with the
parameters it declared, each with a description, and its own main service or action appears
and is called: each service with a cheap request whose answer is known, the executive's
action with a one-attempt goal on a one-cube scene served by the driver, the detector and
LoCoMo (also started as processes). The calls use the generated types from this test process.
"""
import os
import sys
import time
from pathlib import Path

import pytest

from conftest import installed_executable

pytestmark = pytest.mark.ros

NODES = {
    'robot_driver': ('/robot_driver/scene_state', 'service'),
    'basket_detector': ('/basket_detector/detect_basket', 'service'),
    'haf_grasp_planner': ('/haf_grasp_planner/plan_grasps', 'service'),
    'locomo_grasp_planner': ('/locomo_grasp_planner/plan_grasps', 'service'),
    'executive': ('/executive/empty_basket/_action/send_goal', 'service'),
}


def test_ament_index_and_package_share_are_installed():
    prefix = Path(sys.prefix)
    assert (prefix / 'share/ament_index/resource_index/packages/bin_picking').is_file()
    assert (prefix / 'share/bin_picking/package.xml').is_file()
    assert (prefix / 'share/ament_index/resource_index/packages/bin_picking_interfaces'
            ).is_file()
    for node in NODES:
        assert (prefix / f'share/bin_picking/config/{node}.yaml').is_file(), node


@pytest.mark.parametrize('executable', sorted(NODES))
def test_node_executable_is_installed(executable):
    path = installed_executable(executable)
    assert path.is_file(), f'{path} missing'
    assert os.access(path, os.X_OK)
    assert path.read_text().startswith('#!')


@pytest.mark.parametrize('executable', sorted(NODES))
def test_node_starts_and_answers(executable, start_node, ros_context, ros_executor, tmp_path):
    from rcl_interfaces.srv import DescribeParameters, ListParameters
    from rclpy.node import Node

    from conftest import call_service

    if executable == 'executive':    # the nodes its goal needs, a one-cube scene
        for name, parameters in (('robot_driver', ['object_count:=1', 'object_set:=cube']),
                                 ('basket_detector', []), ('locomo_grasp_planner', [])):
            start_node(name, _ros_args(name, *parameters))
        process = start_node(executable, _ros_args(executable,
                                                   f'log_directory:={tmp_path}'))
    else:
        process = start_node(executable)
    client_node = Node(f'test_client_{executable}', context=ros_context)
    ros_executor.add_node(client_node)
    try:
        listed = call_service(client_node, ros_executor, ListParameters,
                              f'/{executable}/list_parameters', ListParameters.Request(),
                              timeout=60.0)
        names = [n for n in listed.result.names if n != 'use_sim_time']
        assert names, f'{executable} declares no parameters'
        described = call_service(client_node, ros_executor, DescribeParameters,
                                 f'/{executable}/describe_parameters',
                                 DescribeParameters.Request(names=names))
        undocumented = [d.name for d in described.descriptors if not d.description]
        assert not undocumented, f'{executable}: parameters without description {undocumented}'
        main_service, _ = NODES[executable]
        deadline = time.monotonic() + 30.0
        while main_service not in dict(client_node.get_service_names_and_types()):
            ros_executor.spin_once(timeout_sec=0.1)
            assert time.monotonic() < deadline, f'{main_service} never appeared'
        if executable == 'executive':
            _send_short_goal(client_node, ros_executor, tmp_path)
        else:
            _call_own_service(executable, client_node, ros_executor)
        assert process.process.poll() is None, process.output()
    finally:
        client_node.destroy_node()


def _ros_args(name, *parameters):
    """--ros-args with the node's installed config file and ``name:=value`` overrides."""
    arguments = ['--ros-args', '--params-file',
                 str(Path(sys.prefix) / 'share' / 'bin_picking' / 'config' / f'{name}.yaml')]
    for parameter in parameters:
        arguments += ['-p', parameter]
    return arguments


def _send_short_goal(node, executor, log_directory, timeout=300.0):
    """An EmptyBasket goal (LoCoMo, one attempt) through the action; the run must end on
    its own (not aborted), with at most one attempt, a known stop reason and its log."""
    from action_msgs.msg import GoalStatus
    from rclpy.action import ActionClient

    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking.outcomes import StopReason
    from bin_picking_interfaces.action import EmptyBasket
    client = ActionClient(node, EmptyBasket, '/executive/empty_basket',
                          goal_service_qos_profile=SERVICE_CLIENT_QOS,
                          result_service_qos_profile=SERVICE_CLIENT_QOS,
                          cancel_service_qos_profile=SERVICE_CLIENT_QOS)
    deadline = time.monotonic() + timeout
    try:
        while not client.server_is_ready():
            executor.spin_once(timeout_sec=0.1)
            assert time.monotonic() < deadline, 'the action server never became ready'
        send = client.send_goal_async(EmptyBasket.Goal(planner='locomo', allow_fallback=False,
                                                       max_attempts=1))
        while not send.done():
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, 'the goal was not answered'
        handle = send.result()
        assert handle.accepted
        reply = handle.get_result_async()
        while not reply.done():
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, f'no result within {timeout} s'
    finally:
        client.destroy()
    status, result = reply.result().status, reply.result().result
    assert status == GoalStatus.STATUS_SUCCEEDED, (status, result.message)
    assert result.stop_reason in set(StopReason) - {StopReason.ERROR}, result.message
    assert result.grasp_attempts <= 1 and result.objects_initial >= 1
    assert Path(result.log_file).is_file() and Path(result.log_file).parent == log_directory


def _call_own_service(executable, node, executor):
    """Call the node's own service with bin_picking_interfaces types: a cheap request whose
    answer is known (an empty cloud is refused with a message, ground truth is reported)."""
    from bin_picking_interfaces.srv import DetectBasket, PlanGrasps, SceneState

    from conftest import call_service

    if executable == 'robot_driver':
        reply = call_service(node, executor, SceneState, '/robot_driver/scene_state',
                             SceneState.Request(), timeout=60.0)
        assert reply.success, reply.message
    elif executable == 'basket_detector':
        reply = call_service(node, executor, DetectBasket, '/basket_detector/detect_basket',
                             DetectBasket.Request())
        assert not reply.success and reply.message
    elif executable.endswith('grasp_planner'):
        reply = call_service(node, executor, PlanGrasps, f'/{executable}/plan_grasps',
                             PlanGrasps.Request())
        assert not reply.success and reply.message
        assert len(reply.grasps) == 0
