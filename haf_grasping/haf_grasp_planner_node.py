"""ROS 2 node ``haf_grasp_planner``: serves ``~/plan_grasps`` (PlanGrasps) with the HAF core
and publishes ``~/markers`` (MarkerArray) for RViz.

Thin by design (see VGN's vgn_server.py): parameters come from config/haf_grasp_planner.yaml
through ``declare_settings``; messages are converted with ``bin_picking.ros_conversions``; the
planning is ``HafPlanner.plan``. Bad requests (empty cloud, region without points, NaN region,
a gripper wider than the hand) are answered with success=false and a message, and the node
keeps serving.

Markers (in the cloud's frame): ``haf_gcg`` - the grasp classification grid of the best
grasp's roll/tilt as bars (Fig. 7): one vertical bar per positive vertex, its length the eq. 6
weight, green; ``haf_gcg_negative`` - the evaluated negative vertices as small red points;
``haf_grasps`` - the top grasps as arrows along the approach (pre-grasp -> TCP) and
``haf_fingers`` - their finger points.
"""
from __future__ import annotations

import time
from typing import List

import numpy as np
from geometry_msgs.msg import Point
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from bin_picking.grasp import PlanningError
from bin_picking.haf_grasping.planner import (NEIGHBOUR_WEIGHT_SUM, HafPlanner, HafSettings,
                                              NODE_NAME, PlanRequest, PlanResult)
from bin_picking.hand_check import HandCheck
from bin_picking.node_support import LATCHED_QOS, SERVICE_QOS, RequestQueue
from bin_picking.node_support import guarded_service, queued_service, spin_node
from bin_picking.ros_conversions import (cloud_to_xyz, grasp_to_msg, msg_to_basket,
                                         pose_to_matrix, vector3_to_array)
from bin_picking.ros_parameters import declare_settings

BAR_LENGTH = 0.05  # m, bar of a vertex whose neighbours all are grasps (eq. 6 maximum)


class HafGraspPlannerNode(Node):
    """The HAF planner as a service (see the module docstring).

    One request is planned at a time; up to ``request_queue_length`` wait behind it, more
    are refused as busy at once, and a waiting request whose time budget runs out is refused
    then (``bin_picking.node_support.RequestQueue``). The service runs in a reentrant group
    on a multi-threaded executor, so refusals and parameter changes are answered during a
    plan. Search settings marked dynamic change at run time (``ros2 param set``).
    """

    EXECUTOR_THREADS = 12   # 1 planning + at most 8 waiting + refusals, parameter services

    def __init__(self, **node_options) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.settings = declare_settings(self, HafSettings, NODE_NAME,
                                         on_change=self._take_settings)
        self.hand_check = HandCheck(self, self.settings.hand_profile)
        self.planner = HafPlanner(self.settings)
        self.requests = RequestQueue(self.settings.request_queue_length)
        self.marker_publisher = self.create_publisher(MarkerArray, '~/markers', LATCHED_QOS)
        callback = guarded_service(self, 'plan_grasps')(queued_service(
            self.requests, lambda: self.settings.time_budget)(self.plan_grasps))
        from bin_picking_interfaces.srv import PlanGrasps
        self.service = self.create_service(PlanGrasps, '~/plan_grasps', callback,
                                           qos_profile=SERVICE_QOS,
                                           callback_group=ReentrantCallbackGroup())
        self.get_logger().info(
            f'HAF planner ready: hand {self.planner.hand.name}, model with '
            f'{len(self.planner.model.support_vectors)} support vectors, '
            f'{self.settings.roll_count} rolls x tilts {list(self.settings.tilts_deg)} deg')

    def _take_settings(self, settings: HafSettings) -> None:
        """Run-time parameter change: a planner with the new settings (same model and hand);
        a plan under way finishes with the old one. ValueError refuses the change."""
        planner = HafPlanner(settings, model=self.planner.model, hand=self.planner.hand)
        self.settings, self.planner = settings, planner
        self.requests.queue_length = settings.request_queue_length

    def plan_grasps(self, request, response):
        """PlanGrasps callback: cloud + region -> ranked grasps (frame of the cloud)."""
        started = time.perf_counter()
        points = cloud_to_xyz(request.cloud, skip_nans=True, dtype=np.float64)
        try:
            region_pose = pose_to_matrix(request.search_region_pose)
        except ValueError as error:
            raise PlanningError(f'search region pose is invalid: {error}') from error
        basket = msg_to_basket(request.basket) if request.has_basket else None
        plan_request = PlanRequest(
            points=points, region_pose=region_pose,
            region_size=tuple(vector3_to_array(request.search_region_size)),
            approach_vector=tuple(vector3_to_array(request.approach_vector)),
            max_tilt=float(request.max_tilt), gripper_opening=float(request.gripper_opening),
            max_grasps=int(request.max_grasps), time_budget=float(request.time_budget),
            basket=basket)
        result = self.planner.plan(plan_request)
        header = request.cloud.header
        response.grasps = [grasp_to_msg(grasp, header) for grasp in result.grasps]
        response.planning_time = float(result.timings.get('total', 0.0))
        response.success = bool(result.grasps)
        response.message = result.message
        self.marker_publisher.publish(self.markers(result, header))
        # one call site per severity: rclpy refuses a severity change at one call site
        # ("Logger severity cannot be changed between calls."), which once turned every
        # reply after a no-grasp one into a refusal
        summary = f'plan_grasps: {result.message} in {time.perf_counter() - started:.3f} s'
        if result.grasps:
            self.get_logger().info(summary)
        else:
            self.get_logger().warning(summary)
        return response

    def markers(self, result: PlanResult, header) -> MarkerArray:
        """The classification grid of the best grasp's orientation and the top grasps."""
        markers: List[Marker] = [Marker(header=header, action=Marker.DELETEALL)]
        if result.grasps:
            grid = result.grids[result.grasps[0].details['grid_index']]
        elif result.grids:
            grid = max(result.grids, key=lambda g: float(g.weight.sum()))
        else:
            return MarkerArray(markers=markers)
        xy = grid.grid.vertex_xy(grid.vertex_i, grid.vertex_j)
        top = (grid.grid.heights + grid.support_g)
        z = np.maximum.reduce([top[grid.vertex_i - 1, grid.vertex_j - 1],
                               top[grid.vertex_i - 1, grid.vertex_j],
                               top[grid.vertex_i, grid.vertex_j - 1],
                               top[grid.vertex_i, grid.vertex_j]])
        base_g = np.column_stack([xy, z])
        base = grid.pivot + base_g @ grid.world_r_g.T
        up = grid.world_r_g[:, 2]  # z_G: against the approach
        positive = grid.weight > 0
        bars = Marker(header=header, ns='haf_gcg', id=0, type=Marker.LINE_LIST,
                      action=Marker.ADD)
        bars.scale.x = 0.004
        bars.pose.orientation.w = 1.0
        for start, weight in zip(base[positive], grid.weight[positive]):
            end = start + up * BAR_LENGTH * weight / NEIGHBOUR_WEIGHT_SUM
            bars.points += [_point(start), _point(end)]
            colour = ColorRGBA(r=0.1, g=0.3 + 0.7 * weight / NEIGHBOUR_WEIGHT_SUM, b=0.1, a=1.0)
            bars.colors += [colour, colour]
        markers.append(bars)
        negative = Marker(header=header, ns='haf_gcg_negative', id=0, type=Marker.POINTS,
                          action=Marker.ADD)
        negative.scale.x = negative.scale.y = 0.003
        negative.pose.orientation.w = 1.0
        negative.color = ColorRGBA(r=0.9, g=0.1, b=0.1, a=0.8)
        negative.points = [_point(p) for p in base[~positive]]
        markers.append(negative)
        for rank, grasp in enumerate(result.grasps[:self.settings.marker_grasps]):
            arrow = Marker(header=header, ns='haf_grasps', id=rank, type=Marker.ARROW,
                           action=Marker.ADD)
            arrow.points = [_point(grasp.pre_grasp_pose()[:3, 3]), _point(grasp.position)]
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.006, 0.012, 0.015
            arrow.pose.orientation.w = 1.0
            shade = 1.0 - 0.6 * rank / max(1, self.settings.marker_grasps)
            arrow.color = ColorRGBA(r=0.1, g=0.4 * shade, b=shade, a=1.0)
            fingers = Marker(header=header, ns='haf_fingers', id=rank, type=Marker.SPHERE_LIST,
                             action=Marker.ADD)
            fingers.scale.x = fingers.scale.y = fingers.scale.z = 0.012
            fingers.pose.orientation.w = 1.0
            fingers.color = ColorRGBA(r=1.0, g=0.6, b=0.0, a=1.0)
            fingers.points = [_point(p) for p in np.asarray(grasp.finger_points)]
            markers += [arrow, fingers]
        return MarkerArray(markers=markers)


def _point(values) -> Point:
    x, y, z = (float(v) for v in values)
    return Point(x=x, y=y, z=z)


def main(args=None) -> int:
    """Entry point of ``ros2 run bin_picking haf_grasp_planner``."""
    return spin_node(HafGraspPlannerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
