"""The locomo_grasp_planner node in-process: plans on a cloud, refuses bad requests with a
message and keeps serving, publishes the contact-probability and grasp markers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.locomo_grasping import synthetic
from conftest import call_service

pytestmark = pytest.mark.ros


@pytest.fixture
def planner_node(ros_context, ros_executor):
    from bin_picking.locomo_grasping.locomo_grasp_planner_node import LocomoGraspPlannerNode
    node = LocomoGraspPlannerNode(context=ros_context)
    ros_executor.add_node(node)
    yield node
    node.destroy_node()


def _request(points, frame='world', **fields):
    from bin_picking_interfaces.srv import PlanGrasps

    from bin_picking.ros_conversions import make_header, xyz_to_cloud
    request = PlanGrasps.Request()
    request.cloud = xyz_to_cloud(np.asarray(points, dtype=np.float32), make_header(frame))
    request.search_region_pose.orientation.w = 1.0
    request.max_tilt = math.radians(20)
    request.max_grasps = 4
    for name, value in fields.items():
        setattr(request, name, value)
    return request


def test_node_plans_refuses_bad_input_and_keeps_serving(planner_node, ros_context,
                                                        ros_executor):
    from bin_picking_interfaces.srv import PlanGrasps
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    client = Node('locomo_test_client', context=ros_context)
    ros_executor.add_node(client)
    received = []
    client.create_subscription(MarkerArray, '/locomo_grasp_planner/markers', received.append,
                               1)
    name = '/locomo_grasp_planner/plan_grasps'
    scene = synthetic.table_scene(noise=0.0005, seed=2)
    try:
        reply = call_service(client, ros_executor, PlanGrasps, name, _request(scene['points']))
        assert reply.success, reply.message
        assert 0 < len(reply.grasps) <= 4
        best = reply.grasps[0]
        assert best.header.frame_id == 'world' and best.planner == 'locomo'
        assert len(best.finger_contact_probability) == 2
        assert all(0 < c <= 1 for c in best.finger_contact_probability)
        assert best.tilt <= math.radians(20) + 1e-6 and best.approach.z < -0.9
        assert best.pre_grasp_pose.position.z > best.pose.position.z
        gap = np.array([best.finger_points[1].x - best.finger_points[0].x,
                        best.finger_points[1].y - best.finger_points[0].y])
        assert 0.03 < np.linalg.norm(gap) < 0.06            # across the box or cylinder
        assert reply.planning_time > 0
        scores = [g.score for g in reply.grasps]
        assert scores == sorted(scores, reverse=True)

        # the markers: coloured points and the grasps
        deadline = 50
        while not received and deadline:
            ros_executor.spin_once(timeout_sec=0.1)
            deadline -= 1
        assert received, 'no MarkerArray on ~/markers'
        namespaces = {m.ns for m in received[-1].markers}
        assert {'locomo_points', 'locomo_grasps', 'locomo_fingers'} <= namespaces
        cloud_marker = next(m for m in received[-1].markers if m.ns == 'locomo_points')
        assert len(cloud_marker.points) == len(cloud_marker.colors) > 1000
        greens = [c.g for c in cloud_marker.colors]
        assert max(greens) > 0.9 and min(greens) < 0.5

        # bad requests: an answer with a message, never a crash
        bad = {
            'empty': _request(np.zeros((0, 3))),
            'few points': _request(synthetic.plane(0.02, 0.02, 0.004)),
            'flat': _request(synthetic.plane(0.3, 0.3, 0.004)),
            'no normals': _request(np.random.default_rng(0).uniform(0, 1, (300, 3))),
        }
        expected = {'empty': 'empty', 'few points': 'too few points', 'flat': 'one plane',
                    'no normals': 'no normals computable'}
        for label, request in bad.items():
            reply = call_service(client, ros_executor, PlanGrasps, name, request)
            assert not reply.success, label
            assert expected[label] in reply.message, (label, reply.message)
            assert len(reply.grasps) == 0

        region = _request(scene['points'])
        region.search_region_pose.position.x = 5.0
        region.search_region_size.x = region.search_region_size.y = 0.1
        region.search_region_size.z = 0.1
        reply = call_service(client, ros_executor, PlanGrasps, name, region)
        assert not reply.success and 'search region' in reply.message

        nan_tilt = _request(scene['points'])
        nan_tilt.max_tilt = float('nan')
        reply = call_service(client, ros_executor, PlanGrasps, name, nan_tilt)
        assert not reply.success and 'max_tilt' in reply.message

        # still serving, and the request's limits are applied
        reply = call_service(client, ros_executor, PlanGrasps, name,
                             _request(scene['points'], max_grasps=1))
        assert reply.success and len(reply.grasps) == 1
    finally:
        client.destroy_node()
