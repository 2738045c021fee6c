"""ROS 2 node ``basket_detector``: serves ``~/detect_basket`` (DetectBasket) with the pure core
``bin_picking.basket_detector.detection`` and publishes the object cloud (``~/objects``,
PointCloud2) and the fitted basket (``~/basket_markers``, MarkerArray) for RViz.

Thin by design: parameters come from config/basket_detector.yaml through
``declare_settings``; messages are converted with ``bin_picking.ros_conversions``. Bad
requests (empty cloud, a cloud in another frame than ``frame_id`` or without one, a cloud
outside the input bounds (in millimetres, garbage values, a wrong ``is_bigendian``: said so),
no basket in view, an ambiguous table) are answered with success=false and a message saying
which, and the node keeps serving.
"""
from __future__ import annotations

import time
from typing import List, Optional

import numpy as np
from geometry_msgs.msg import Point, Vector3
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from bin_picking.basket_detector.detection import BasketDetectorSettings, CloudBoundsError
from bin_picking.basket_detector.detection import NODE_NAME, detect_basket
from bin_picking.basket_detector.support import validated_points
from bin_picking.basket_model import BasketModel
from bin_picking.node_support import LATCHED_QOS, SERVICE_QOS, guarded_service, spin_node
from bin_picking.ros_conversions import basket_to_msg, cloud_to_xyz, make_header
from bin_picking.ros_conversions import matrix_to_pose, xyz_to_cloud
from bin_picking.ros_parameters import declare_settings
from bin_picking.transforms import make_transform

BASKET_COLOUR = ColorRGBA(r=0.2, g=0.45, b=0.7, a=0.45)
RIM_COLOUR = ColorRGBA(r=1.0, g=0.8, b=0.1, a=1.0)
TABLE_COLOUR = ColorRGBA(r=0.6, g=0.45, b=0.3, a=0.35)


def basket_markers(basket: Optional[BasketModel], header: Header,
                   table_normal: Optional[np.ndarray] = None,
                   table_centre: Optional[np.ndarray] = None) -> MarkerArray:
    """MarkerArray of a fitted basket: one cube per floor/wall box and the inner rim as a
    line strip (frame of ``header``, m). Without a basket it clears the display and, given a
    table plane (unit normal, a point on it), shows a 1 m square of it (table-top mode)."""
    markers: List[Marker] = [Marker(header=header, ns='basket', action=Marker.DELETEALL)]
    if basket is not None:
        for index, box in enumerate(basket.boxes()):
            pose = make_transform(np.asarray(box.rotation), box.centre)
            markers.append(Marker(
                header=header, ns='basket_boxes', id=index, type=Marker.CUBE,
                action=Marker.ADD, pose=matrix_to_pose(pose),
                scale=Vector3(x=2 * box.half_extents[0], y=2 * box.half_extents[1],
                              z=2 * box.half_extents[2]), color=BASKET_COLOUR))
        corners = basket.rim_corners()
        rim = Marker(header=header, ns='basket_rim', id=0, type=Marker.LINE_STRIP,
                     action=Marker.ADD, scale=Vector3(x=0.004, y=0.0, z=0.0), color=RIM_COLOUR)
        rim.pose.orientation.w = 1.0
        rim.points = [Point(x=float(c[0]), y=float(c[1]), z=float(c[2]))
                      for c in np.vstack([corners, corners[:1]])]
        markers.append(rim)
    elif table_normal is not None and table_centre is not None:
        z_axis = np.asarray(table_normal, dtype=float)
        z_axis = z_axis / np.linalg.norm(z_axis)
        x_axis = np.cross([0.0, 1.0, 0.0], z_axis)
        x_axis /= np.linalg.norm(x_axis)
        pose = make_transform(np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis]),
                              table_centre)
        markers.append(Marker(header=header, ns='table', id=0, type=Marker.CUBE,
                              action=Marker.ADD, pose=matrix_to_pose(pose),
                              scale=Vector3(x=1.0, y=1.0, z=0.002), color=TABLE_COLOUR))
    return MarkerArray(markers=markers)


def byte_order_hint(cloud: PointCloud2, settings: BasketDetectorSettings) -> str:
    """'' or, when the cloud read in the other byte order is within the detector's input
    bounds, a sentence saying that ``is_bigendian`` looks wrong."""
    flipped = PointCloud2(header=cloud.header, height=cloud.height, width=cloud.width,
                          fields=cloud.fields, is_bigendian=not cloud.is_bigendian,
                          point_step=cloud.point_step, row_step=cloud.row_step,
                          data=cloud.data, is_dense=cloud.is_dense)
    try:
        validated_points(cloud_to_xyz(flipped, skip_nans=False), settings)
    except ValueError:
        return ''
    return (f'; read as {"little" if cloud.is_bigendian else "big"}-endian the same bytes are '
            f'a plausible cloud: is_bigendian = {cloud.is_bigendian} looks wrong')


class BasketDetectorNode(Node):
    """The basket detector as a service (see the module docstring)."""

    def __init__(self, **node_options) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.settings: BasketDetectorSettings = declare_settings(
            self, BasketDetectorSettings, NODE_NAME)
        # transient local: a viewer started later sees the last detection
        self.object_publisher = self.create_publisher(PointCloud2, '~/objects', LATCHED_QOS)
        self.marker_publisher = self.create_publisher(MarkerArray, '~/basket_markers',
                                                      LATCHED_QOS)
        from bin_picking_interfaces.srv import DetectBasket
        callback = guarded_service(self, 'detect_basket')(self.detect_basket)
        self.service = self.create_service(DetectBasket, '~/detect_basket', callback,
                                           qos_profile=SERVICE_QOS)
        s = self.settings
        mode = ('table-top mode (support plane only)' if s.table_top else
                f'known dimensions {s.inner_length} x {s.inner_width} x {s.wall_height} m'
                if s.known_dimensions else 'dimensions estimated')
        self.get_logger().info(f'basket detector ready: {mode}, frame {s.frame_id!r}')

    def detect_basket(self, request, response):
        """DetectBasket callback: scene cloud -> basket, object cloud, support height."""
        started = time.perf_counter()
        header = request.cloud.header
        if header.frame_id != self.settings.frame_id:
            given = f'frame {header.frame_id!r}' if header.frame_id else 'no frame_id'
            raise ValueError(f'the cloud has {given}, the detector needs frame '
                             f'{self.settings.frame_id!r} (world, z up); transform it first')
        points = cloud_to_xyz(request.cloud, skip_nans=False)
        try:
            detection = detect_basket(points, self.settings)
        except CloudBoundsError as error:
            raise ValueError(f'{error}{byte_order_hint(request.cloud, self.settings)}') from error
        out_header = make_header(header.frame_id, header.stamp)
        objects = np.ascontiguousarray(points[detection.object_mask])
        response.object_cloud = xyz_to_cloud(objects, out_header)
        response.basket_found = detection.basket_found
        if detection.basket is not None:
            response.basket = basket_to_msg(detection.basket, out_header)
        else:
            response.basket.header = out_header
            response.basket.pose.orientation.w = 1.0
        response.support_height = float(detection.support_height)
        response.success = True
        response.message = detection.message
        self.object_publisher.publish(response.object_cloud)
        table_normal = table_centre = None
        if detection.basket is None and detection.support is not None:
            table_normal = detection.support.normal
            centre = objects.mean(axis=0) if objects.shape[0] else points[
                np.isfinite(points).all(axis=1)].mean(axis=0)
            table_centre = np.array([centre[0], centre[1], detection.support_height])
        self.marker_publisher.publish(basket_markers(detection.basket, out_header, table_normal,
                                                     table_centre))
        self.get_logger().info(f'{detection.message} ({points.shape[0]} points, '
                               f'{time.perf_counter() - started:.3f} s)')
        return response


def main(args=None) -> int:
    """Entry point of ``ros2 run bin_picking basket_detector``."""
    return spin_node(BasketDetectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
