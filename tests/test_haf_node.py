"""The haf_grasp_planner node in-process: plans on a cloud, refuses bad requests with a
message and keeps serving, publishes the RViz markers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import call_service
from test_haf_planner import box_scene

pytestmark = pytest.mark.ros


@pytest.fixture
def planner_node(ros_context, ros_executor):
    from bin_picking.haf_grasping.haf_grasp_planner_node import HafGraspPlannerNode
    node = HafGraspPlannerNode(context=ros_context)
    ros_executor.add_node(node)
    yield node
    node.destroy_node()


def _request(points, frame='world'):
    from bin_picking_interfaces.srv import PlanGrasps

    from bin_picking.ros_conversions import make_header, xyz_to_cloud
    request = PlanGrasps.Request()
    request.cloud = xyz_to_cloud(np.asarray(points, dtype=np.float32), make_header(frame))
    request.search_region_pose.orientation.w = 1.0
    request.search_region_size.x = 0.3
    request.search_region_size.y = 0.3
    request.max_tilt = math.radians(5)
    request.max_grasps = 5
    return request


def test_node_plans_refuses_bad_input_and_keeps_serving(planner_node, ros_context,
                                                        ros_executor):
    from bin_picking_interfaces.srv import PlanGrasps
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    client = Node('haf_test_client', context=ros_context)
    ros_executor.add_node(client)
    received = []
    client.create_subscription(MarkerArray, '/haf_grasp_planner/markers', received.append, 1)
    name = '/haf_grasp_planner/plan_grasps'
    try:
        points = box_scene((0.06, 0.13, 0.08))
        reply = call_service(client, ros_executor, PlanGrasps, name, _request(points))
        assert reply.success, reply.message
        assert 0 < len(reply.grasps) <= 5
        best = reply.grasps[0]
        assert best.header.frame_id == 'world' and best.planner == 'haf'
        assert best.approach.z == pytest.approx(-1.0, abs=1e-6)
        assert abs(best.finger_points[1].x - best.finger_points[0].x) > 0.05  # across x
        assert reply.planning_time > 0

        bad = _request(np.zeros((0, 3)))
        reply = call_service(client, ros_executor, PlanGrasps, name, bad)
        assert not reply.success and 'valid points' in reply.message

        bad = _request(points)
        bad.search_region_pose.position.x = float('nan')
        reply = call_service(client, ros_executor, PlanGrasps, name, bad)
        assert not reply.success and 'search region pose' in reply.message

        bad = _request(points)
        bad.search_region_pose.position.x = 5.0
        reply = call_service(client, ros_executor, PlanGrasps, name, bad)
        assert not reply.success and 'holds 0 cloud points' in reply.message

        bad = _request(points)
        bad.gripper_opening = 0.3
        reply = call_service(client, ros_executor, PlanGrasps, name, bad)
        assert not reply.success and 'wider than' in reply.message

        reply = call_service(client, ros_executor, PlanGrasps, name, _request(points))
        assert reply.success, reply.message          # still serving
        for _ in range(40):
            ros_executor.spin_once(timeout_sec=0.05)
            if received and any(m.ns == 'haf_grasps' for m in received[-1].markers):
                break
        assert received, 'no MarkerArray on ~/markers'
        namespaces = {m.ns for m in received[-1].markers}
        assert {'haf_gcg', 'haf_grasps', 'haf_fingers'} <= namespaces
        bars = [m for m in received[-1].markers if m.ns == 'haf_gcg'][0]
        assert len(bars.points) >= 2 and len(bars.points) % 2 == 0
        assert all(m.header.frame_id == 'world' for m in received[-1].markers)
    finally:
        client.destroy_node()
