"""The one ROS 2 node shape of every grasp planner: ``~/plan_grasps`` and ``~/markers``.

A planner node subclasses :class:`GraspPlannerNode` with its node name, its settings type
(declared as ROS parameters, defaults from ``config/<node>.yaml``) and :meth:`make_core`,
which builds its core (a :class:`bin_picking.planning.GraspPlanner`). The callback converts
the request with ``ros_conversions.plan_request_from_msg``, plans, converts the grasps back
(in the cloud's frame) and publishes the markers of ``bin_picking.grasp_markers``
(transient-local, so a late RViz sees the last plan).

Replies: ``success`` is true when grasps were found; an empty result says why in
``message``; an unusable request (a PlanningError) is refused with ``success=false`` and the
reason (``guarded_service``). One request is planned at a time; up to
``request_queue_length`` wait behind it, more are refused as busy at once, and a waiting
request whose time budget runs out is refused then (``node_support.RequestQueue``). The
service runs in a reentrant group on a multi-threaded executor, so refusals and parameter
changes are answered during a plan; settings marked dynamic change at run time
(``ros2 param set``) and the core is rebuilt with them. A hand that disagrees with the
driver's is reported at start (``bin_picking.hand_check``). Imports rclpy: node modules
only.
"""
from __future__ import annotations

import time
from typing import Optional

from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from bin_picking.grasp_markers import plan_markers
from bin_picking.hand_check import HandCheck
from bin_picking.node_support import LATCHED_QOS, RequestQueue, SERVICE_QOS
from bin_picking.node_support import guarded_service, queued_service
from bin_picking.planning import GraspPlanner, PlanResult
from bin_picking.ros_conversions import grasp_to_msg, plan_request_from_msg
from bin_picking.ros_parameters import declare_settings


class GraspPlannerNode(Node):
    """A grasp planner core served as ``~/plan_grasps`` (PlanGrasps) with ``~/markers``."""

    EXECUTOR_THREADS = 12   # 1 planning + at most 8 waiting + refusals, parameter services
    haf_weight_sum = 64.0   # eq. 6 maximum, for HAF's grid bars

    def __init__(self, node_name: str, settings_type: type, **node_options) -> None:
        super().__init__(node_name, **node_options)
        # defaults from config/<node_name>.yaml whatever the node is renamed to at run time
        self.settings = declare_settings(self, settings_type, node_name,
                                         on_change=self._take_settings)
        self.hand_check = HandCheck(self, self.settings.hand_profile)
        self.planner = self.make_core(self.settings, None)
        self.requests = RequestQueue(self.settings.request_queue_length)
        self.marker_publisher = self.create_publisher(MarkerArray, '~/markers', LATCHED_QOS)
        callback = guarded_service(self, 'plan_grasps')(queued_service(
            self.requests, lambda: self.settings.time_budget)(self.plan_grasps))
        from bin_picking_interfaces.srv import PlanGrasps
        self.service = self.create_service(PlanGrasps, '~/plan_grasps', callback,
                                           qos_profile=SERVICE_QOS,
                                           callback_group=ReentrantCallbackGroup())

    def make_core(self, settings, previous: Optional[GraspPlanner]) -> GraspPlanner:
        """The planner core for ``settings``; ``previous`` (None at start) lends what need not
        be rebuilt on a parameter change (model, hand). ValueError refuses the settings."""
        raise NotImplementedError

    def marker_grasps(self) -> int:
        """How many of the best grasps the markers show."""
        return 5

    def _take_settings(self, settings) -> None:
        """Run-time parameter change: a core with the new settings; a plan under way finishes
        with the old one. ValueError refuses the change."""
        planner = self.make_core(settings, self.planner)
        self.settings, self.planner = settings, planner
        self.requests.queue_length = settings.request_queue_length

    def plan_grasps(self, request, response):
        """PlanGrasps callback: cloud + region -> ranked grasps (frame of the cloud)."""
        started = time.perf_counter()
        plan_request = plan_request_from_msg(request)
        header = request.cloud.header
        planner = self.planner
        try:
            result = planner.plan(plan_request)
        except ValueError:
            self.marker_publisher.publish(plan_markers(PlanResult(planner.name), header,
                                                       planner.hand, 0))
            raise
        response.grasps = [grasp_to_msg(grasp, header) for grasp in result.grasps]
        response.planning_time = float(result.planning_time)
        response.success = bool(result.grasps)
        response.message = result.message
        self.marker_publisher.publish(plan_markers(result, header, planner.hand,
                                                   self.marker_grasps(), self.haf_weight_sum))
        # one call site per severity: rclpy refuses a severity change at one call site
        # ("Logger severity cannot be changed between calls."), which once turned every
        # reply after a no-grasp one into a refusal
        summary = f'plan_grasps: {result.message} in {time.perf_counter() - started:.3f} s'
        if result.grasps:
            self.get_logger().info(summary)
        else:
            self.get_logger().warning(summary)
        return response
