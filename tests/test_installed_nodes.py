"""Every node is installed for ``ros2 run`` and, started as its own process, answers.

"Answers" means: the node's parameter services reply (every rclpy node has them) with the
parameters it declared, each with a description, and its own main service or action appears.
The service calls use the generated types from this test process.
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
def test_node_starts_and_answers(executable, start_node, ros_context, ros_executor):
    from rcl_interfaces.srv import DescribeParameters, ListParameters
    from rclpy.node import Node

    from conftest import call_service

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
        _call_own_service(executable, client_node, ros_executor)
        assert process.process.poll() is None, process.output()
    finally:
        client_node.destroy_node()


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
