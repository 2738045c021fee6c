"""The ``basket_detector`` node in-process: ~/detect_basket on a synthetic scene cloud, the
published object cloud and markers, and bad requests answered with success=false while the
node keeps serving."""
from __future__ import annotations

import time

import numpy as np
import pytest

from bin_picking.basket_detector import synthetic
from conftest import call_service

pytestmark = pytest.mark.ros


@pytest.fixture
def detector(ros_context, ros_executor):
    """A basket_detector node (defaults from config/basket_detector.yaml) and a client node."""
    from rclpy.node import Node

    from bin_picking.basket_detector.basket_detector_node import BasketDetectorNode

    def start(**parameters):
        from rclpy.parameter import Parameter
        overrides = [Parameter(name, value=value) for name, value in parameters.items()]
        node = BasketDetectorNode(context=ros_context, parameter_overrides=overrides)
        ros_executor.add_node(node)
        return node

    client = Node('basket_detector_test_client', context=ros_context)
    ros_executor.add_node(client)
    yield start, client
    for node in list(ros_executor.get_nodes()):
        ros_executor.remove_node(node)
        node.destroy_node()


def _request(points: np.ndarray, frame: str = 'world'):
    from bin_picking_interfaces.srv import DetectBasket

    from bin_picking.ros_conversions import make_header, xyz_to_cloud
    return DetectBasket.Request(cloud=xyz_to_cloud(points, make_header(frame)))


def test_detect_basket_service_publishes_objects_and_markers(detector, ros_executor):
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import Marker, MarkerArray

    from bin_picking.ros_conversions import cloud_to_xyz, msg_to_basket
    from bin_picking_interfaces.srv import DetectBasket
    start, client = detector
    start()
    received = {}
    client.create_subscription(PointCloud2, '/basket_detector/objects',
                               lambda msg: received.setdefault('objects', msg), 1)
    client.create_subscription(MarkerArray, '/basket_detector/basket_markers',
                               lambda msg: received.setdefault('markers', msg), 1)
    scene = synthetic.random_scene(21, width=400, height=300)
    time.sleep(0.2)
    reply = call_service(client, ros_executor, DetectBasket, '/basket_detector/detect_basket',
                         _request(scene.points))
    assert reply.success, reply.message
    assert reply.basket_found
    assert reply.basket.header.frame_id == 'world'
    basket = msg_to_basket(reply.basket)
    truth = scene.basket
    assert np.linalg.norm(basket.pose[:3, 3] - truth.pose[:3, 3]) < 0.01
    assert abs(basket.inner_length - truth.inner_length) < 0.01
    assert abs(basket.wall_height - truth.wall_height) < 0.01
    assert reply.support_height == pytest.approx(basket.pose[2, 3])
    objects = cloud_to_xyz(reply.object_cloud)
    local = truth.to_local(objects)
    assert objects.shape[0] > 500
    assert np.all(local[:, 2] > 0.0)  # above the true floor
    deadline = time.monotonic() + 10.0
    while len(received) < 2 and time.monotonic() < deadline:
        ros_executor.spin_once(timeout_sec=0.05)
    assert received['objects'].width == reply.object_cloud.width
    cubes = [m for m in received['markers'].markers if m.type == Marker.CUBE]
    assert len(cubes) == 5  # floor and four walls


def test_bad_requests_are_refused_and_the_node_keeps_serving(detector, ros_executor):
    from bin_picking_interfaces.srv import DetectBasket
    start, client = detector
    start()
    name = '/basket_detector/detect_basket'
    empty = call_service(client, ros_executor, DetectBasket, name,
                         _request(np.zeros((0, 3), dtype=np.float32)))
    assert not empty.success and 'empty' in empty.message
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-0.5, 0.5, (30000, 2)),
                             rng.normal(0, 0.002, 30000)]).astype(np.float32)
    no_basket = call_service(client, ros_executor, DetectBasket, name, _request(floor))
    assert not no_basket.success and 'no basket in view' in no_basket.message
    scene = synthetic.random_scene(22, width=320, height=240)
    wrong_frame = call_service(client, ros_executor, DetectBasket, name,
                               _request(scene.points, frame='camera_optical'))
    assert not wrong_frame.success and 'camera_optical' in wrong_frame.message
    good = call_service(client, ros_executor, DetectBasket, name, _request(scene.points))
    assert good.success and good.basket_found, good.message


def test_table_top_mode_parameter(detector, ros_executor):
    from bin_picking_interfaces.srv import DetectBasket

    from bin_picking.ros_conversions import cloud_to_xyz
    start, client = detector
    start(table_top=True)
    rng = np.random.default_rng(3)
    table = np.column_stack([rng.uniform(-0.3, 0.3, (40000, 2)),
                             0.02 + rng.normal(0, 0.001, 40000)])
    box = np.column_stack([rng.uniform(-0.05, 0.05, (4000, 2)), np.full(4000, 0.08)])
    reply = call_service(client, ros_executor, DetectBasket, '/basket_detector/detect_basket',
                         _request(np.concatenate([table, box]).astype(np.float32)))
    assert reply.success, reply.message
    assert not reply.basket_found
    assert reply.support_height == pytest.approx(0.02, abs=0.002)
    objects = cloud_to_xyz(reply.object_cloud)
    assert objects.shape[0] == 4000
    assert np.allclose(objects[:, 2], 0.08)


def _hostile_requests():
    """(name, request, words the refusal must hold) for issue 12 items 4-6."""
    scene = synthetic.random_scene(23, width=320, height=240).points
    scene = scene[np.isfinite(scene).all(axis=1)]
    rng = np.random.default_rng(5)
    plane = np.column_stack([rng.uniform(-0.5, 0.5, (20000, 2)), np.zeros(20000)])
    signs = rng.random((20000, 3)) < 0.5
    swapped = _request(scene)
    swapped.cloud.is_bigendian = True  # the bytes are little-endian
    return [
        ('millimetres', _request(scene * 1000.0), ['max_extent', 'millimetres']),
        ('identical', _request(np.tile(np.float32([0.1, 0.2, 0.3]), (20000, 1))),
         ['identical']),
        ('flat plane', _request(plane.astype(np.float32)), ['no basket in view']),
        ('micrometres', _request(scene * 1e-6), ['min_extent', 'metres']),
        ('pm3e38', _request(np.where(signs, -3e38, 3e38).astype(np.float32)),
         ['garbage', 'is_bigendian']),
        ('is_bigendian', swapped, ['is_bigendian = True looks wrong']),
        ('camera frame', _request(scene, frame='camera_optical'), ["'camera_optical'",
                                                                   "'world'"]),
        ('no frame', _request(scene, frame=''), ['no frame_id', "'world'"]),
    ], _request(scene)


def test_hostile_clouds_through_the_node_process(start_node, ros_context, ros_executor):
    """The real ``basket_detector`` process: each hostile cloud is answered within 10 s with
    success=false and a message naming what is wrong; a good cloud is served afterwards."""
    from rclpy.node import Node

    from bin_picking_interfaces.srv import DetectBasket
    process = start_node('basket_detector')
    client = Node('hostile_detector_client', context=ros_context)
    ros_executor.add_node(client)
    name = '/basket_detector/detect_basket'
    hostile, good = _hostile_requests()
    try:
        for case, request, words in hostile:
            started = time.monotonic()
            reply = call_service(client, ros_executor, DetectBasket, name, request,
                                 timeout=60.0 if case == 'millimetres' else 10.0)
            assert time.monotonic() - started < (60.0 if case == 'millimetres' else 10.0)
            assert not reply.success, (case, reply.message)
            for word in words:
                assert word in reply.message, (case, reply.message)
            assert 'Error' not in reply.message and 'internal' not in reply.message, case
        served = call_service(client, ros_executor, DetectBasket, name, good)
        assert served.success and served.basket_found, served.message
        assert process.process.poll() is None, process.output()
    finally:
        client.destroy_node()
