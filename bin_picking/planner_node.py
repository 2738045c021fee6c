"""The one ROS 2 node shape of every grasp planner: ``~/plan_grasps`` and ``~/markers``.

A planner node subclasses :class:`GraspPlannerNode` with its node name, its settings type
(declared as ROS parameters, defaults from ``config/<node>.yaml``) and a factory that builds
its core (a :class:`bin_picking.planning.GraspPlanner`). The callback converts the request
with ``ros_conversions.plan_request_from_msg``, plans, converts the grasps back (in the
cloud's frame) and publishes the markers of ``bin_picking.grasp_markers``.

Replies: ``success`` is true when grasps were found; an empty result says why in
``message``; an unusable request (a PlanningError) is refused with ``success=false`` and the
reason (``guarded_service``). Imports rclpy: node modules only.
"""
from __future__ import annotations

import time
from typing import Callable

from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from bin_picking.grasp_markers import plan_markers
from bin_picking.node_support import guarded_service
from bin_picking.planning import GraspPlanner, PlanResult
from bin_picking.ros_conversions import grasp_to_msg, plan_request_from_msg
from bin_picking.ros_parameters import declare_settings


class GraspPlannerNode(Node):
    """A grasp planner core served as ``~/plan_grasps`` (PlanGrasps) with ``~/markers``."""

    marker_grasps = 5           # top grasps drawn
    haf_weight_sum = 64.0       # eq. 6 maximum, for HAF's grid bars

    def __init__(self, node_name: str, settings_type: type,
                 make_core: Callable[[object], GraspPlanner], **node_options) -> None:
        super().__init__(node_name, **node_options)
        self.settings = declare_settings(self, settings_type)
        self.planner = make_core(self.settings)
        self.marker_publisher = self.create_publisher(MarkerArray, '~/markers', 1)
        callback = guarded_service(self, 'plan_grasps')(self.plan_grasps)
        from bin_picking_interfaces.srv import PlanGrasps
        self.service = self.create_service(PlanGrasps, '~/plan_grasps', callback)

    def plan_grasps(self, request, response):
        """PlanGrasps callback: cloud + region -> ranked grasps (frame of the cloud)."""
        started = time.perf_counter()
        plan_request = plan_request_from_msg(request)
        header = request.cloud.header
        try:
            result = self.planner.plan(plan_request)
        except ValueError:
            self.marker_publisher.publish(plan_markers(PlanResult(self.planner.name), header,
                                                       self.planner.hand, 0))
            raise
        response.grasps = [grasp_to_msg(grasp, header) for grasp in result.grasps]
        response.planning_time = float(result.planning_time)
        response.success = bool(result.grasps)
        response.message = result.message
        self.marker_publisher.publish(plan_markers(result, header, self.planner.hand,
                                                   self.marker_grasps, self.haf_weight_sum))
        elapsed = time.perf_counter() - started
        if result.grasps:
            self.get_logger().info(f'plan_grasps: {result.message} in {elapsed:.3f} s')
        else:
            self.get_logger().warning(f'plan_grasps: {result.message} in {elapsed:.3f} s')
        return response
