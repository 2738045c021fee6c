"""RViz markers of planning results (message types only, no rclpy), one module for every node.

All markers are in the frame of the header they are given (the cloud's). Namespaces:

- ``<planner>_grasps``: the top grasps as arrows from the pre-grasp to the TCP (blue, darker
  for lower ranks); ``<planner>_fingers``: their open finger boxes;
  ``<planner>_contacts``: their finger contact points (orange spheres);
- ``haf_gcg``: HAF's grasp classification grid (Fig. 7) of the best grasp's roll/tilt, one
  vertical bar per positive vertex, its length the eq. 6 weight (green);
  ``haf_gcg_negative``: the evaluated negative vertices (small red points);
- ``locomo_points``: LoCoMo's down-sampled cloud coloured by contact probability (red low,
  yellow, green high: the paper's Fig. 1).

Every array starts with a DELETEALL marker, so a late result replaces an earlier one whole.
"""
from __future__ import annotations

from typing import List

import numpy as np
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from bin_picking.hand_geometry import HandGeometry
from bin_picking.planning import PlanResult
from bin_picking.ros_conversions import array_to_point, matrix_to_pose

GCG_BAR_LENGTH = 0.05      # m, bar of a HAF vertex whose neighbours all are grasps
MAX_CLOUD_MARKER_POINTS = 20000   # LoCoMo points drawn at most (every k-th beyond)


def probability_colour(value: float) -> ColorRGBA:
    """Red (0) -> yellow (0.5) -> green (1), the LoCoMo paper's Fig. 1 colour map."""
    value = float(np.clip(value, 0.0, 1.0))
    return ColorRGBA(r=float(min(1.0, 2.0 - 2.0 * value)), g=float(min(1.0, 2.0 * value)),
                     b=0.0, a=1.0)


def grasp_markers(result: PlanResult, header: Header, hand: HandGeometry,
                  count: int) -> List[Marker]:
    """Arrows, open finger boxes and contact points of the ``count`` best grasps."""
    markers: List[Marker] = []
    prefix = result.planner or 'grasp'
    for rank, grasp in enumerate(result.grasps[:count]):
        shade = 1.0 - 0.6 * rank / max(1, count)
        arrow = Marker(header=header, ns=f'{prefix}_grasps', id=rank, type=Marker.ARROW,
                       action=Marker.ADD)
        arrow.points = [array_to_point(grasp.pre_grasp_pose()[:3, 3]),
                        array_to_point(grasp.position)]
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.006, 0.012, 0.015
        arrow.pose.orientation.w = 1.0
        arrow.color = ColorRGBA(r=0.1, g=0.4 * shade, b=shade, a=1.0)
        markers.append(arrow)
        for side, box in enumerate(hand.finger_boxes(grasp.opening_width)):
            world_box = box.transformed(grasp.pose)
            cube = Marker(header=header, ns=f'{prefix}_fingers', id=2 * rank + side,
                          type=Marker.CUBE, action=Marker.ADD)
            pose = np.eye(4)
            pose[:3, :3] = np.asarray(world_box.rotation)
            pose[:3, 3] = world_box.centre
            cube.pose = matrix_to_pose(pose)
            cube.scale.x, cube.scale.y, cube.scale.z = (2 * h for h in box.half_extents)
            cube.color = ColorRGBA(r=0.2, g=0.2, b=shade, a=0.6)
            markers.append(cube)
        contacts = Marker(header=header, ns=f'{prefix}_contacts', id=rank,
                          type=Marker.SPHERE_LIST, action=Marker.ADD)
        contacts.scale.x = contacts.scale.y = contacts.scale.z = 0.008
        contacts.pose.orientation.w = 1.0
        contacts.color = ColorRGBA(r=1.0, g=0.6, b=0.0, a=1.0)
        contacts.points = [array_to_point(p) for p in np.asarray(grasp.finger_points)]
        markers.append(contacts)
    return markers


def haf_grid_markers(result: PlanResult, header: Header, weight_sum: float) -> List[Marker]:
    """HAF's grasp classification grid of the best grasp's roll/tilt (or of the grid with
    the most weight when nothing was found); ``weight_sum``: the eq. 6 maximum."""
    grids = result.extras.get('grids') or []
    if not grids:
        return []
    if result.grasps and 'grid_index' in result.grasps[0].details:
        grid = grids[result.grasps[0].details['grid_index']]
    else:
        grid = max(grids, key=lambda g: float(g.weight.sum()))
    xy = grid.grid.vertex_xy(grid.vertex_i, grid.vertex_j)
    top = grid.grid.heights + grid.support_g
    vi, vj = grid.vertex_i, grid.vertex_j
    z = np.maximum.reduce([top[vi - 1, vj - 1], top[vi - 1, vj], top[vi, vj - 1], top[vi, vj]])
    base = grid.pivot + np.column_stack([xy, z]) @ grid.world_r_g.T
    up = grid.world_r_g[:, 2]  # z_G: against the approach
    positive = grid.weight > 0
    bars = Marker(header=header, ns='haf_gcg', id=0, type=Marker.LINE_LIST, action=Marker.ADD)
    bars.scale.x = 0.004
    bars.pose.orientation.w = 1.0
    for start, weight in zip(base[positive], grid.weight[positive]):
        end = start + up * GCG_BAR_LENGTH * weight / weight_sum
        bars.points += [array_to_point(start), array_to_point(end)]
        colour = ColorRGBA(r=0.1, g=0.3 + 0.7 * weight / weight_sum, b=0.1, a=1.0)
        bars.colors += [colour, colour]
    negative = Marker(header=header, ns='haf_gcg_negative', id=0, type=Marker.POINTS,
                      action=Marker.ADD)
    negative.scale.x = negative.scale.y = 0.003
    negative.pose.orientation.w = 1.0
    negative.color = ColorRGBA(r=0.9, g=0.1, b=0.1, a=0.8)
    negative.points = [array_to_point(p) for p in base[~positive]]
    return [bars, negative]


def contact_probability_markers(result: PlanResult, header: Header) -> List[Marker]:
    """LoCoMo's down-sampled cloud coloured by contact probability (at most
    MAX_CLOUD_MARKER_POINTS points)."""
    points = np.asarray(result.extras.get('points', np.zeros((0, 3))))
    probability = np.asarray(result.extras.get('point_probability', np.zeros(0)))
    if not len(points):
        return []
    cloud = Marker(header=header, ns='locomo_points', id=0, type=Marker.POINTS,
                   action=Marker.ADD)
    cloud.scale.x = cloud.scale.y = 0.003
    cloud.pose.orientation.w = 1.0
    step = max(1, int(np.ceil(len(points) / MAX_CLOUD_MARKER_POINTS)))
    for point, value in zip(points[::step], probability[::step]):
        cloud.points.append(array_to_point(point))
        cloud.colors.append(probability_colour(value))
    return [cloud]


def plan_markers(result: PlanResult, header: Header, hand: HandGeometry, count: int,
                 haf_weight_sum: float = 64.0) -> MarkerArray:
    """Everything a planner node shows for one result: DELETEALL, the planner's own picture
    (HAF grid or LoCoMo probabilities, when present) and the ``count`` best grasps."""
    markers: List[Marker] = [Marker(header=header, action=Marker.DELETEALL)]
    markers += haf_grid_markers(result, header, haf_weight_sum)
    markers += contact_probability_markers(result, header)
    markers += grasp_markers(result, header, hand, count)
    return MarkerArray(markers=markers)
