"""The robot_driver node in-process: its four services with the generated types, the
published cloud and camera info, and bad requests answered without crashing the node."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import call_service, spin_until_done

pytestmark = pytest.mark.ros


@pytest.fixture
def driver(ros_context, ros_executor):
    """(driver node, client node) on the test's executor: the arm cell, 3 objects."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from bin_picking.robot_driver.robot_driver_node import RobotDriverNode

    node = RobotDriverNode(context=ros_context, parameter_overrides=[
        Parameter('floating_hand', value=False), Parameter('object_count', value=3)])
    client = Node('robot_driver_test_client', context=ros_context)
    ros_executor.add_node(node)
    ros_executor.add_node(client)
    yield node, client
    client.destroy_node()
    node.destroy_node()


def reset(client, executor, **fields):
    from bin_picking_interfaces.srv import ResetScene
    request = ResetScene.Request(object_count=-1)
    for name, value in fields.items():
        setattr(request, name, value)
    return call_service(client, executor, ResetScene, '/robot_driver/reset_scene', request)


def scene(client, executor):
    from bin_picking_interfaces.srv import SceneState
    return call_service(client, executor, SceneState, '/robot_driver/scene_state',
                        SceneState.Request())


def grasp_request(position, quaternion=(0.0, 1.0, 0.0, 0.0), width=0.068, frame='world',
                  check_only=False):
    """ExecuteGrasp request; the default quaternion is the top-down grasp (rot_y(pi))."""
    from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
    from std_msgs.msg import Header

    from bin_picking_interfaces.srv import ExecuteGrasp
    x, y, z, w = quaternion
    pose = PoseStamped(header=Header(frame_id=frame), pose=Pose(
        position=Point(x=float(position[0]), y=float(position[1]), z=float(position[2])),
        orientation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))))
    return ExecuteGrasp.Request(grasp_pose=pose, opening_width=float(width),
                                check_only=check_only)


def execute(client, executor, request):
    from bin_picking_interfaces.srv import ExecuteGrasp
    # a whole pick (planned transit, transfer and return) simulates about 17 s
    return call_service(client, executor, ExecuteGrasp, '/robot_driver/execute_grasp', request,
                        timeout=180.0)


def poses_of(state):
    return [(o.name, o.pose.position.x, o.pose.position.y, o.pose.position.z)
            for o in state.objects]


def test_reset_capture_publish_and_ground_truth(driver, ros_executor):
    from sensor_msgs.msg import CameraInfo, PointCloud2

    from bin_picking.ros_conversions import cloud_to_xyz
    from bin_picking_interfaces.srv import Capture
    node, client = driver
    received = {}
    client.create_subscription(PointCloud2, '/robot_driver/points',
                               lambda msg: received.setdefault('points', msg), 1)
    client.create_subscription(CameraInfo, '/robot_driver/camera_info',
                               lambda msg: received.setdefault('info', msg), 1)
    reply = reset(client, ros_executor, seed=7, object_count=5)
    assert reply.success, reply.message
    assert len(reply.object_names) == 5 and reply.settle_time > 0
    again = reset(client, ros_executor, seed=7, object_count=5)
    assert list(again.object_names) == list(reply.object_names)

    captured = call_service(client, ros_executor, Capture, '/robot_driver/capture',
                            Capture.Request())
    assert captured.success, captured.message
    assert captured.cloud.header.frame_id == 'world'
    assert captured.camera_pose.header.frame_id == 'world'
    points = cloud_to_xyz(captured.cloud)
    assert len(points) > 100000 and np.all(np.isfinite(points))
    assert -0.01 < np.percentile(points[:, 2], 5) < 0.02         # the table top at z = 0
    assert captured.camera_info.width == 640 and captured.camera_info.height == 480
    assert captured.camera_info.k[0] > 500 and captured.camera_info.k[8] == 1.0
    assert captured.camera_pose.pose.position.z == pytest.approx(1.0)

    while 'points' not in received or 'info' not in received:
        ros_executor.spin_once(timeout_sec=0.1)
    assert received['points'].width == captured.cloud.width
    assert received['info'].header.frame_id == 'camera_optical_frame'

    state = scene(client, ros_executor)
    assert state.success and state.objects_in_basket == 5 and not state.table_top
    assert state.basket.inner_length == pytest.approx(0.40)
    assert state.basket.header.frame_id == 'world'
    assert [o.name for o in state.objects] == list(reply.object_names)


def test_execute_grasp_picks_the_cube(driver, ros_executor):
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory
    node, client = driver
    received = {}
    client.create_subscription(JointState, '/robot_driver/joint_states',
                               lambda msg: received.__setitem__('joints', msg), 1)
    client.create_subscription(JointTrajectory, '/robot_driver/trajectory',
                               lambda msg: received.__setitem__('trajectory', msg), 1)
    assert reset(client, ros_executor, seed=0, object_count=1, object_set='cube').success
    basket = node.cell.basket.pose
    cube = basket[:3, 3] + basket[:3, 2] * 0.0251
    node.cell.set_object_pose('cube_small', np.vstack([np.column_stack(
        [basket[:3, :3], cube]), [0, 0, 0, 1]]))
    # basket yaw 90 deg: the cube's faces are along world x and y; close along world y
    checked = execute(client, ros_executor, grasp_request(cube, check_only=True))
    assert checked.success and checked.reachable and checked.outcome == 'success'
    assert scene(client, ros_executor).objects_in_basket == 1
    reply = execute(client, ros_executor, grasp_request(cube))
    assert reply.success, reply.message
    assert reply.outcome == 'success' and list(reply.held_objects) == ['cube_small']
    assert 0.0 < reply.execution_time < 120.0
    assert reply.plan_failure == '' and 0.0 < reply.plan_time < 10.0
    assert reply.transit_time > 0.5 and reply.approach_time >= 0.7
    assert reply.close_time > 0.0 and reply.lift_time > 2.0 and reply.transfer_time > 2.0
    points = reply.trajectory.points
    assert list(reply.trajectory.joint_names) == [f'lbr_iiwa_joint_{i}' for i in range(1, 8)]
    assert len(points) > 100 and len(points[0].positions) == 7
    stamps = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in points]
    assert np.all(np.diff(stamps) > 0)
    state = scene(client, ros_executor)
    assert state.objects_in_basket == 0 and state.objects_removed == 1
    while 'trajectory' not in received or 'joints' not in received:
        ros_executor.spin_once(timeout_sec=0.1)
    assert len(received['trajectory'].points) == len(points)
    assert list(received['joints'].name) == list(reply.trajectory.joint_names)
    np.testing.assert_allclose(received['joints'].position, 0.0, atol=0.01)   # parked


@pytest.mark.parametrize('field, value, message', [
    ('nan_position', None, 'not finite'),
    ('quaternion', (0.0, 0.0, 0.0, 2.0), 'not unit length'),
    ('width', 0.2, 'exceeds the pg70 stroke'),
    ('frame', 'camera', "frame"),
])
def test_bad_grasp_requests_are_refused_and_the_node_keeps_serving(driver, ros_executor, field,
                                                                   value, message):
    node, client = driver
    assert reset(client, ros_executor, seed=3).success
    before = poses_of(scene(client, ros_executor))
    kwargs = {'position': (0.6, 0.0, 0.05)}
    if field == 'nan_position':
        kwargs['position'] = (math.nan, 0.0, 0.05)
    else:
        kwargs[field] = value
    reply = execute(client, ros_executor, grasp_request(**kwargs))
    assert not reply.success and reply.outcome == 'invalid_request'
    assert message in reply.message
    assert poses_of(scene(client, ros_executor)) == before
    # still serving: a valid request right after
    ok = execute(client, ros_executor, grasp_request((0.6, 0.0, 0.3), check_only=True))
    assert ok.success and ok.reachable


@pytest.mark.parametrize('mode, direction, distance, message', [
    ('push', (math.nan, 0.0, 0.0), 0.05, 'push direction must be 3 finite numbers'),
    ('push', (0.0, 0.0, 0.0), 0.05, 'push direction is the zero vector'),
    ('push', (math.inf, 0.0, 0.0), 0.05, 'push direction must be 3 finite numbers'),
    ('push', (1.0, 0.0, 0.0), 0.0, 'push distance must be a number in (0, 0.3] m'),
    ('push', (1.0, 0.0, 0.0), math.nan, 'push distance must be a number in (0, 0.3] m'),
    ('push', (1.0, 0.0, 0.0), 0.5, 'push distance must be a number in (0, 0.3] m'),
    ('shove', (1.0, 0.0, 0.0), 0.05, "unknown execute_grasp mode 'shove'"),
])
def test_bad_push_requests_are_refused_and_the_node_keeps_serving(driver, ros_executor, mode,
                                                                  direction, distance,
                                                                  message):
    from geometry_msgs.msg import Vector3
    node, client = driver
    assert reset(client, ros_executor, seed=3).success
    before = poses_of(scene(client, ros_executor))
    request = grasp_request((0.63, 0.0, 0.05), quaternion=(0.0, 1.0, 0.0, 0.0), width=0.0)
    request.mode = mode
    request.push_direction = Vector3(x=float(direction[0]), y=float(direction[1]),
                                     z=float(direction[2]))
    request.push_distance = float(distance)
    reply = execute(client, ros_executor, request)
    assert not reply.success and reply.outcome == 'invalid_request'
    assert message in reply.message, reply.message
    assert poses_of(scene(client, ros_executor)) == before
    ok = execute(client, ros_executor, grasp_request((0.6, 0.0, 0.3), check_only=True))
    assert ok.success and ok.reachable


@pytest.mark.parametrize('fields, message', [
    (dict(object_set='/no/such/folder'), 'unknown object set'),
    (dict(camera_profile='realsense'), 'unknown camera profile'),
])
def test_bad_reset_requests_leave_the_scene_and_serve_on(driver, ros_executor, fields,
                                                         message):
    node, client = driver
    first = reset(client, ros_executor, seed=4)
    assert first.success
    before = poses_of(scene(client, ros_executor))
    reply = reset(client, ros_executor, seed=5, **fields)
    assert not reply.success and message in reply.message
    assert poses_of(scene(client, ros_executor)) == before
    assert reset(client, ros_executor, seed=5).success


def test_capture_of_an_unknown_camera_is_refused(driver, ros_executor):
    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking_interfaces.srv import Capture
    node, client = driver
    reply = call_service(client, ros_executor, Capture, '/robot_driver/capture',
                         Capture.Request(camera='left'))
    assert not reply.success and 'unknown camera' in reply.message
    future = client.create_client(Capture, '/robot_driver/capture',
                                  qos_profile=SERVICE_CLIENT_QOS).call_async(
        Capture.Request(camera='primary'))
    assert spin_until_done(ros_executor, future, 30.0).success


def test_reset_with_the_ensenso_profile_and_a_camera_pose(driver, ros_executor):
    from geometry_msgs.msg import Pose

    from bin_picking.robot_driver.camera import look_at
    from bin_picking.ros_conversions import cloud_to_xyz, matrix_to_pose
    from bin_picking_interfaces.srv import Capture
    node, client = driver
    camera: Pose = matrix_to_pose(look_at([0.6, 0.1, 0.9], [0.6, 0.0, 0.0]))
    reply = reset(client, ros_executor, seed=2, object_count=2, camera_profile='ensenso',
                  override_camera_pose=True, camera_pose=camera)
    assert reply.success, reply.message
    captured = call_service(client, ros_executor, Capture, '/robot_driver/capture',
                            Capture.Request())
    assert captured.success and 'ensenso_1' in captured.message
    assert (captured.camera_info.width, captured.camera_info.height) == (640, 512)
    assert captured.camera_pose.pose.position.y == pytest.approx(0.1)
    primary = call_service(client, ros_executor, Capture, '/robot_driver/capture',
                           Capture.Request(camera='primary'))
    assert len(cloud_to_xyz(primary.cloud)) < len(cloud_to_xyz(captured.cloud))
