"""ROS 2 node ``locomo_grasp_planner``: serves ``~/plan_grasps`` (PlanGrasps) with the LoCoMo
core and publishes ``~/markers`` (MarkerArray) for RViz.

Thin by design (see VGN's vgn_server.py): parameters come from
config/locomo_grasp_planner.yaml through ``declare_settings``; messages are converted with
``bin_picking.ros_conversions``; the planning is ``LocomoPlanner.plan``. Bad requests (empty
cloud, too few points for a finger patch, no computable normals, a flat cloud, a region
without points) are answered with success=false and a message, and the node keeps serving.

Markers (in the cloud's frame): ``locomo_points`` - the down-sampled cloud coloured by the
LoCoMo probability of eq. 3 against the flat pad (red low, yellow, green high, as in the
paper's Fig. 1); ``locomo_grasps`` - the top grasps as arrows (pre-grasp -> TCP);
``locomo_fingers`` - their open finger boxes; ``locomo_contacts`` - the finger contacts.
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
from bin_picking.hand_geometry import OrientedBox
from bin_picking.hand_check import HandCheck
from bin_picking.node_support import LATCHED_QOS, SERVICE_QOS, RequestQueue
from bin_picking.node_support import guarded_service, queued_service, spin_node
from bin_picking.ros_conversions import (cloud_to_xyz, grasp_to_msg, matrix_to_pose,
                                         msg_to_basket, pose_to_matrix, vector3_to_array)
from bin_picking.ros_parameters import declare_settings

from .planner import GraspRequest, LocomoPlanner, LocomoSettings, NODE_NAME, PlanResult

MARKER_GRASPS = 5          # grasps drawn
MARKER_POINTS = 20000      # at most this many coloured points (every k-th beyond)


def probability_colour(value: float) -> ColorRGBA:
    """Red (0) -> yellow (0.5) -> green (1), the paper's Fig. 1 colour map."""
    value = float(np.clip(value, 0.0, 1.0))
    return ColorRGBA(r=float(min(1.0, 2.0 - 2.0 * value)), g=float(min(1.0, 2.0 * value)),
                     b=0.0, a=1.0)


def request_from_msg(request) -> tuple:
    """(points (N, 3) m, GraspRequest) of a PlanGrasps request; ValueError when malformed."""
    points = cloud_to_xyz(request.cloud, skip_nans=True, dtype=np.float64)
    size = vector3_to_array(request.search_region_size)
    region = None
    if np.any(size != 0):
        if not np.all(np.isfinite(size)) or np.any(size < 0):
            raise PlanningError(f'search region size must be finite and >= 0, got '
                                f'{size.tolist()}')
        try:
            pose = pose_to_matrix(request.search_region_pose)
        except ValueError as error:
            raise PlanningError(f'search region pose is invalid: {error}') from error
        region = OrientedBox('search_region', tuple(pose[:3, 3]), tuple(size / 2.0),
                             tuple(map(tuple, pose[:3, :3])))
    approach = vector3_to_array(request.approach_vector)
    if not np.all(np.isfinite(approach)):
        raise PlanningError(f'approach vector is not finite: {approach.tolist()}')
    for name in ('max_tilt', 'gripper_opening', 'time_budget'):
        if not np.isfinite(getattr(request, name)):
            raise PlanningError(f'{name} is not finite')
    if request.gripper_opening < 0 or request.time_budget < 0:
        raise PlanningError('gripper_opening and time_budget must be >= 0')
    basket = msg_to_basket(request.basket) if request.has_basket else None
    return points, GraspRequest(
        search_region=region, approach=approach if np.linalg.norm(approach) > 0 else None,
        max_tilt=float(request.max_tilt), gripper_opening=float(request.gripper_opening) or None,
        max_grasps=int(request.max_grasps) or None,
        time_budget=float(request.time_budget) or None, basket=basket)


class LocomoGraspPlannerNode(Node):
    """The LoCoMo planner as a service (see the module docstring).

    One request is planned at a time; up to ``request_queue_length`` wait behind it, more
    are refused as busy at once, and a waiting request whose time budget runs out is refused
    then (``bin_picking.node_support.RequestQueue``). The service runs in a reentrant group
    on a multi-threaded executor, so refusals and parameter changes are answered during a
    plan. Search settings marked dynamic change at run time (``ros2 param set``).
    """

    EXECUTOR_THREADS = 12   # 1 planning + at most 8 waiting + refusals, parameter services

    def __init__(self, **node_options) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.settings = declare_settings(self, LocomoSettings, NODE_NAME,
                                         on_change=self._take_settings)
        self.hand_check = HandCheck(self, self.settings.hand_profile)
        self.planner = LocomoPlanner(self.settings)
        self.requests = RequestQueue(self.settings.request_queue_length)
        self.marker_publisher = self.create_publisher(MarkerArray, '~/markers', LATCHED_QOS)
        callback = guarded_service(self, 'plan_grasps')(queued_service(
            self.requests, lambda: self.settings.time_budget)(self.plan_grasps))
        from bin_picking_interfaces.srv import PlanGrasps
        self.service = self.create_service(PlanGrasps, '~/plan_grasps', callback,
                                           qos_profile=SERVICE_QOS,
                                           callback_group=ReentrantCallbackGroup())
        self.get_logger().info(
            f'LoCoMo planner ready: hand {self.planner.hand.name}, rho '
            f'{self.settings.rho * 1000:.0f} mm, {self.settings.finger_angles} finger poses '
            f'per point, friction angle {np.degrees(self.settings.friction_angle):.0f} deg')

    def _take_settings(self, settings: LocomoSettings) -> None:
        """Run-time parameter change: a planner with the new settings (same hand); a plan
        under way finishes with the old one. ValueError refuses the change."""
        planner = LocomoPlanner(settings, hand=self.planner.hand)
        self.settings, self.planner = settings, planner
        self.requests.queue_length = settings.request_queue_length

    def plan_grasps(self, request, response):
        """PlanGrasps callback: cloud + region -> ranked grasps (frame of the cloud)."""
        started = time.perf_counter()
        points, plan_request = request_from_msg(request)
        header = request.cloud.header
        try:
            result = self.planner.plan(points, plan_request)
        except PlanningError:
            self.marker_publisher.publish(MarkerArray(markers=[
                Marker(header=header, action=Marker.DELETEALL)]))
            raise
        response.grasps = [grasp_to_msg(grasp, header) for grasp in result.grasps]
        response.planning_time = float(result.stage_times.get('total', 0.0))
        response.success = True
        stages = ', '.join(f'{k} {v * 1000:.0f} ms' for k, v in result.stage_times.items())
        response.message = (f'{len(result.grasps)} grasps from '
                            f'{result.stats.get("collision_free", 0)} collision-free '
                            f'hypotheses ({stages})')
        self.marker_publisher.publish(self.markers(result, header))
        self.get_logger().info(f'plan_grasps: {response.message}; '
                               f'{time.perf_counter() - started:.3f} s with conversions')
        return response

    def markers(self, result: PlanResult, header) -> MarkerArray:
        """Points coloured by contact probability and the top grasps (cloud frame)."""
        markers: List[Marker] = [Marker(header=header, action=Marker.DELETEALL)]
        cloud = Marker(header=header, ns='locomo_points', id=0, type=Marker.POINTS,
                       action=Marker.ADD)
        cloud.scale.x = cloud.scale.y = 0.003
        cloud.pose.orientation.w = 1.0
        step = max(1, int(np.ceil(len(result.points) / MARKER_POINTS)))
        for point, value in zip(result.points[::step], result.point_probability[::step]):
            cloud.points.append(_point(point))
            cloud.colors.append(probability_colour(value))
        markers.append(cloud)
        hand = self.planner.hand
        for rank, grasp in enumerate(result.grasps[:MARKER_GRASPS]):
            shade = 1.0 - 0.6 * rank / MARKER_GRASPS
            arrow = Marker(header=header, ns='locomo_grasps', id=rank, type=Marker.ARROW,
                           action=Marker.ADD)
            arrow.points = [_point(grasp.pre_grasp_pose()[:3, 3]), _point(grasp.position)]
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.006, 0.012, 0.015
            arrow.pose.orientation.w = 1.0
            arrow.color = ColorRGBA(r=0.1, g=0.4 * shade, b=shade, a=1.0)
            markers.append(arrow)
            for side, box in enumerate(hand.finger_boxes(grasp.opening_width)):
                world_box = box.transformed(grasp.pose)
                cube = Marker(header=header, ns='locomo_fingers', id=2 * rank + side,
                              type=Marker.CUBE, action=Marker.ADD)
                pose = np.eye(4)
                pose[:3, :3] = np.asarray(world_box.rotation)
                pose[:3, 3] = world_box.centre
                cube.pose = matrix_to_pose(pose)
                cube.scale.x, cube.scale.y, cube.scale.z = (2 * h for h in box.half_extents)
                cube.color = ColorRGBA(r=0.2, g=0.2, b=shade, a=0.6)
                markers.append(cube)
            contacts = Marker(header=header, ns='locomo_contacts', id=rank,
                              type=Marker.SPHERE_LIST, action=Marker.ADD)
            contacts.scale.x = contacts.scale.y = contacts.scale.z = 0.008
            contacts.pose.orientation.w = 1.0
            contacts.color = ColorRGBA(r=1.0, g=0.6, b=0.0, a=1.0)
            contacts.points = [_point(p) for p in np.asarray(grasp.finger_points)]
            markers.append(contacts)
        return MarkerArray(markers=markers)


def _point(values) -> Point:
    x, y, z = (float(v) for v in values)
    return Point(x=x, y=y, z=z)


def main(args=None) -> int:
    """Entry point of ``ros2 run bin_picking locomo_grasp_planner``."""
    return spin_node(LocomoGraspPlannerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
